"""The campaign's pictures: a failed world's map, and ``--report DIR``: report.html beside its PNGs.

The HTML is self-contained (the PNGs are embedded as data URIs; the files beside it are the same
images for other uses). Worst worlds are re-run from their seeds (deterministic) to draw their paths.
"""

from __future__ import annotations

import base64
import html
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

from hil.campaign.points import params_for, point_label
from hil.campaign.stats import OUTCOMES, sweep_table, wilson

COLORS = {"reached": "tab:green", "collision": "tab:red", "timeout": "tab:orange", "error": "tab:purple"}


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def plot_failure(path: Path, family: str, seed: int, point: Mapping[str, Any]) -> None:
    """One world's run drawn: the path, the obstacles with their R_cl, the last 300 switches."""
    from firmware_py.core.telemetry import Event
    from hil.loop import run_closed_loop
    from hil.plots import plot_trajectory
    from hil.worlds import world
    sc, params, rate = params_for(world(family, seed), point)
    run = run_closed_loop(sc, params, rate)
    xs, ys = [r[1] for r in run.rows], [r[2] for r in run.rows]
    mask = int(Event.CONTROLLER_SWITCH | Event.OBSTACLE_SWITCH | Event.PHASE_SWITCH)
    sw = [(r.x_m, r.y_m) for r in run.records if int(r.events) & mask]
    plot_trajectory(path, sc, [("robot (truth)", xs, ys)], sw[-300:], params.robot.robot_radius_m,
                    params.controller.epsilon_m,
                    title=f"{sc.name}: {run.outcome} at {run.time_s:.1f} s, {', '.join(sc.tags[1:]) or sc.tags[0]}, "
                          f"min clearance {run.min_clearance_m:.3f} m")


def _features_png(path: Path, rows: list[dict[str, Any]]) -> None:
    plt = _plt()
    fig = _features_fig(rows)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _features_fig(rows: list[dict[str, Any]]):
    plt = _plt()
    tags = sorted({t for r in rows for t in r["tags"]})
    fig, ax = plt.subplots(figsize=(7.5, 0.45 * len(tags) + 1.4))
    for i, t in enumerate(tags):
        sub = [r for r in rows if t in r["tags"]]
        left = 0.0
        for o in OUTCOMES:
            share = sum(r["outcome"] == o for r in sub) / len(sub)
            ax.barh(i, 100 * share, left=left, color=COLORS[o], label=o if i == 0 else None)
            left += 100 * share
        k = sum(r["outcome"] == "reached" for r in sub)
        lo, hi = wilson(k, len(sub))
        ax.errorbar(100 * k / len(sub), i, xerr=[[100 * (k / len(sub) - lo)], [100 * (hi - k / len(sub))]],
                    color="k", capsize=3, lw=1)
        ax.text(101, i, f"{100 * k / len(sub):.1f} % of {len(sub)}", va="center", fontsize=8)
    ax.set_yticks(range(len(tags)), tags)
    ax.set_xlim(0, 118)
    ax.set_xlabel("share of worlds [%] (bar: 95 % interval of the reached rate)")
    # the legend in one row between the axes and the title (two rows ran into the title)
    ax.set_title("outcome by world feature", pad=24)
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=len(OUTCOMES), fontsize=8, frameon=False,
              borderaxespad=0.2)
    fig.tight_layout()
    return fig


def _clearance_png(path: Path, rows: list[dict[str, Any]]) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 3.4))
    rows = [r for r in rows if math.isfinite(r["min_clearance_m"])]   # a run that raised has none
    c = [1000 * r["min_clearance_m"] for r in rows]
    hi = max(c) if c else 1.0
    bins = [min(0.0, min(c, default=0.0))] + [hi * i / 40 for i in range(1, 41)]
    for o in OUTCOMES:
        ax.hist([1000 * r["min_clearance_m"] for r in rows if r["outcome"] == o], bins=sorted(set(bins)),
                color=COLORS[o], alpha=0.75, label=o, stacked=False)
    ax.axvline(0.0, color="k", lw=1)
    ax.set_xlabel("closest approach of the robot's disc to any obstacle or wall [mm]")
    ax.set_ylabel("runs")
    ax.set_title(f"minimum clearance per run (lowest {min(c, default=math.nan):.1f} mm)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _recovery_png(path: Path, rows: list[dict[str, Any]], t_min: float, period: float) -> int:
    plt = _plt()
    rec = [s["recovered_in_s"] for r in rows for s in r["switches"]
           if s["recovered_in_s"] is not None and s["recovered_in_s"] > 0 and not s["saturated"]
           and not s["superseded"] and not s.get("setpoint_moved")]
    fig, ax = plt.subplots(figsize=(7.5, 3.4))
    if rec:
        ax.hist(rec, bins=40, color="tab:blue")
    ax.axvline(t_min, color="k", ls="--", label=f"t_min = {t_min:.3f} s")
    ax.axvline(t_min + period, color="tab:red", ls=":", label=f"t_min + T = {t_min + period:.3f} s")
    ax.set_xlabel("time for V to get back under max(V(t_bs), V_min) after a switch [s]")
    ax.set_ylabel("switches")
    late = sum(1 for x in rec if x > t_min + period + 1e-9)
    ax.set_title(f"recovery of {len(rec)} unsaturated, not superseded, set-point-stable switches ({late} late)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return late


def _worst(rows: list[dict[str, Any]], n: int) -> list[dict[str, Any]]:
    """Failures first (collisions, then timeouts), then the lowest clearances."""
    rank = {"collision": 0, "timeout": 1, "reached": 2}
    rows = [r for r in rows if r["outcome"] != "error"]   # nothing to draw: the report lists them
    return sorted(rows, key=lambda r: (rank.get(r["outcome"], 3), r["min_clearance_m"], r["seed"]))[:n]


def _html_table(markdown: str) -> str:
    """The sweep table (markdown, as printed) as an HTML table."""
    lines = [ln for ln in markdown.splitlines() if not ln.startswith("|-")]
    cells = [[html.escape(c.strip()) for c in ln.strip("|").split("|")] for ln in lines]
    head = "".join(f"<th>{c}</th>" for c in cells[0])
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>" for row in cells[1:])
    return f"<table><tr>{head}</tr>{body}</table>"


def _img(path: Path, alt: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode()
    return f'<figure><img alt="{html.escape(alt)}" src="data:image/png;base64,{data}"><figcaption>' \
           f'{html.escape(alt)} ({path.name})</figcaption></figure>'


def write_report(out: Path, spec, reports: Sequence[tuple[Mapping[str, Any], dict[str, Any]]],
                 worst: int = 4) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    parts = [f"<h1>Campaign: {spec.total} runs of the {html.escape(spec.family)} family</h1>",
             f"<p>seeds {spec.first}–{spec.first + spec.count - 1}, {len(reports)} grid point(s). Every world "
             f"comes from its family and seed alone: <code>python -m hil.campaign --family {spec.family} --first "
             f"SEED --count 1</code> re-runs one.</p>"]
    if len(reports) > 1:
        parts.append("<h2>Grid</h2>" + _html_table(sweep_table(list(reports), list(spec.axes))))
    for i, (point, rep) in enumerate(reports):
        rows = rep["results"]
        tag = f"p{i}"
        label = point_label(point)
        o = rep["outcomes"]
        lo, hi = rep["reached_ci95"]
        parts.append(f"<h2>{html.escape(label)}</h2><table>"
                     f"<tr><th>runs</th><td>{rep['count']}</td></tr>"
                     f"<tr><th>reached</th><td>{o.get('reached', 0)} ({100 * rep['reached_ratio']:.1f} %, 95 % "
                     f"interval {100 * lo:.1f}–{100 * hi:.1f} %)</td></tr>"
                     f"<tr><th>collisions</th><td>{o.get('collision', 0)}</td></tr>"
                     f"<tr><th>timeouts</th><td>{o.get('timeout', 0)}</td></tr>"
                     f"<tr><th>errors (runs that raised)</th><td>{o.get('error', 0)} "
                     f"{html.escape('; '.join(rep.get('error_messages', [])))}</td></tr>"
                     f"<tr><th>min clearance</th><td>{rep['min_clearance_m']:.3f} m</td></tr>"
                     f"<tr><th>switches recovered within t_min + T</th><td>"
                     f"{rep['unsaturated_jumps_recovered_within_t_min']} of {rep['unsaturated_jumps']} "
                     f"(worst {rep['worst_recovery_s']} s)</td></tr></table>")
        m = rep.get("movers")
        if m:
            contacts = ", ".join(f"{k.replace('_', ' ')}: {v}" for k, v in sorted(m["contacts"].items())) or "none"
            parts.append("<h3>People in the room</h3><table>"
                         f"<tr><th>worlds with movers</th><td>{m['worlds']}</td></tr>"
                         f"<tr><th>contacts by cause</th><td>{html.escape(contacts)}</td></tr>"
                         f"<tr><th>contacts with the robot moving</th><td>{m['contacts_robot_moving']}</td></tr>"
                         f"<tr><th>worlds without any contact</th><td>{m['worlds_without_contact']}</td></tr>"
                         f"<tr><th>slow worlds (every mover &le; 0.3 m/s)</th><td>{m['slow_worlds']}: "
                         f"{m['slow_worlds_without_contact']} without contact, {m['slow_worlds_reached']} reached"
                         f"</td></tr><tr><th>time held by the supervisor</th><td>mean {m['held_s_mean']} s a run, "
                         f"most {m['held_s_max']} s; cornered {m['cornered_events']} times</td></tr></table>"
                         "<table><tr><th>mover speed [m/s]</th><th>movers</th><th>least gap [m]</th>"
                         "<th>10 % under [m]</th><th>median gap [m]</th></tr>" +
                         "".join(f"<tr><td>{html.escape(k)}</td><td>{b['movers']}</td><td>{b['min']}</td>"
                                 f"<td>{b['p10']}</td><td>{b['median']}</td></tr>"
                                 for k, b in m["closest_gap_m_by_speed"].items()) + "</table>")
        if not rows:
            continue
        f1, f2, f3 = out / f"{tag}_features.png", out / f"{tag}_clearance.png", out / f"{tag}_recovery.png"
        _features_png(f1, rows)
        _clearance_png(f2, rows)
        _recovery_png(f3, rows, rep["t_min_s"], 1.0 / float(point.get("rate", 100.0)))
        parts += [_img(f1, "outcome rates by feature"), _img(f2, "minimum clearance per run"),
                  _img(f3, "recovery time after a switch, against t_min")]
        if worst:
            parts.append("<h3>Worst worlds</h3>")
        for r in _worst(rows, worst):
            fp = out / f"{tag}_world_{r['seed']}.png"
            plot_failure(fp, spec.family, r["seed"], point)
            parts.append(_img(fp, f"seed {r['seed']}: {r['outcome']}, min clearance {r['min_clearance_m']:.3f} m, "
                                  f"{', '.join(r['tags'])}"))
    page = ("<!doctype html><html><head><meta charset='utf-8'><title>lcnav campaign report</title><style>"
            "body{font-family:sans-serif;max-width:980px;margin:2em auto;color:#222}"
            "table{border-collapse:collapse}th,td{border:1px solid #bbb;padding:3px 8px;text-align:left}"
            "figure{margin:1em 0}img{max-width:100%}figcaption{color:#555;font-size:90%}"
            "pre{background:#f4f4f4;padding:8px;overflow-x:auto}</style></head><body>"
            + "\n".join(parts) + "</body></html>\n")
    path = out / "report.html"
    path.write_text(page, encoding="utf-8")
    return path
