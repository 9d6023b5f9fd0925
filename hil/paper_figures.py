"""python -m hil.paper_figures: the paper's section IV on the shipped three-obstacle scenario.

Fig. 5: trajectory with obstacles, limit circles (R_cl) and switch points; Fig. 4: V and the active
controller over time with constant k1 = 1; Fig. 6: V and k1 with adaptation (our discrete-time
variant, and the paper's eq. 16-17 as printed); and a table of the recovery time of every switch for
constant vs adaptive gain, with the paper's claim T_max2 < T_max1 checked, not assumed.
"""

from __future__ import annotations

import argparse
import logging
import json
import sys
from pathlib import Path
from typing import Any

from can_db import cliargs
from hil.loop import Run, controller_params, run_closed_loop
from plant_sim import ScenarioError, load_scenario

DEFAULT_SCENARIO = Path(__file__).with_name("scenarios") / "paper.toml"
CASES = (
    ("constant", {"gain": "constant", "k1_nominal": 1.0}),
    ("paper", {"gain": "paper", "dynamic_gain": False}),
    ("discrete", {"gain": "discrete"}),
)


log = logging.getLogger("lcnav.paper_figures")   #: what the tool says on stderr (-v/-q)


def t_max(run: Run) -> tuple[float | None, int, int]:
    """(largest recovery time among switches that raised V, how many of those, how many never recovered)."""
    jumps = [sw for sw in run.switches() if sw["recovered_in_s"] != 0.0]
    rec = [sw["recovered_in_s"] for sw in jumps if sw["recovered_in_s"] is not None]
    return (max(rec) if rec else None), len(jumps), sum(1 for sw in jumps if sw["recovered_in_s"] is None)


def _fmt(v: Any) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def recovery_table(runs: dict[str, Run]) -> str:
    """Markdown: one row per switch of each run, then the T_max comparison."""
    lines = ["| gain | # | t_s [s] | kind | to mode | V(t_bs) | V(t_s) | k1 | recovered in [s] | saturated | superseded |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, run in runs.items():
        for i, sw in enumerate(run.switches()):
            lines.append(f"| {name} | {i + 1} | {sw['t_s']:.2f} | {sw['kind']} | {sw['to_mode']} | {_fmt(sw['V_bs'])} | "
                         f"{_fmt(sw['V_s'])} | {sw['k1']:.3g} | {_fmt(sw['recovered_in_s'])} | "
                         f"{'yes' if sw['saturated'] else 'no'} | {'yes' if sw['superseded'] else 'no'} |")
    return "\n".join(lines)


def claim(runs: dict[str, Run]) -> str:
    t1, n1, u1 = t_max(runs["constant"])
    out = [f"t_min = epsilon / v_max = {runs['constant'].params.t_min_s:.3f} s.",
           f"T_max1 (constant k1 = 1): {_fmt(t1)} s over {n1} switches that raised V, {u1} not recovered before "
           f"the next switch or the end."]
    for name in ("paper", "discrete"):
        t2, n2, u2 = t_max(runs[name])
        out.append(f"T_max2 ({name}): {_fmt(t2)} s over {n2} switches that raised V, {u2} not recovered before "
                   f"the next switch or the end.")
        if t1 is not None and t2 is not None:
            holds = t2 < t1
            out.append(f"  T_max2 < T_max1 {'holds' if holds else 'does NOT hold'} for {name} "
                       f"({t2:.3f} s vs {t1:.3f} s)." + ("" if holds else
                       " The adapted k1 saturates the wheels, so theta_tilde decays linearly at omega_max, not "
                       "exponentially (see the 'saturated' column)."))
        if u2:
            out.append(f"  {u2} switch(es) under {name} were superseded by the next switch before V came back: "
                       "that switch inherits the pending target (firmware_py.core.step), so the guarantee is carried on, "
                       "not dropped.")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.paper_figures", description=__doc__.splitlines()[0])
    p.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO, help="default: the shipped paper.toml")
    p.add_argument("--rate", type=cliargs.rate_hz, default=100.0, metavar="HZ")
    p.add_argument("--perception", choices=("ranges", "oracle"), default="ranges")
    p.add_argument("--out", type=Path, default=Path("out") / "paper_figures")
    cliargs.add_verbosity(p)
    a = p.parse_args(argv)
    cliargs.setup_logging(a)
    cliargs.check_out_dir(p, a.out)
    try:
        sc = load_scenario(a.scenario)
        runs = {name: run_closed_loop(sc, controller_params(sc, dict(ov, perception=a.perception)), a.rate)
                for name, ov in CASES}
    except ScenarioError as e:
        log.error(f"error: {e}")
        return 2
    from hil.plots import plot_lyapunov, plot_trajectory
    a.out.mkdir(parents=True, exist_ok=True)
    base = runs["discrete"]
    sw_points = [(r[1], r[2]) for r, t in zip(base.rows, base.telemetry) if t.events & 7]
    plot_trajectory(a.out / "fig5_trajectory.png", sc,
                    [(f"{n} ({r.outcome}, {r.time_s:.1f} s)", [x[1] for x in r.rows], [x[2] for x in r.rows])
                     for n, r in runs.items()], sw_points, base.params.robot.robot_radius_m,
                    base.params.controller.epsilon_m, "Fig. 5: trajectory, R_cl circles, switch points (discrete)")
    for fname, name, title, with_k1 in (("fig4_constant.png", "constant", "Fig. 4: V and active controller, k1 = 1", False),
                                        ("fig6_discrete.png", "discrete", "Fig. 6: V and k1, discrete-time adaptation", True),
                                        ("fig6_paper.png", "paper", "Fig. 6: V and k1, eqs. 16-17 as printed", True)):
        r = runs[name]
        plot_lyapunov(a.out / fname, [x[0] for x in r.rows], [x[5] for x in r.rows], [x[4] for x in r.rows],
                      [x[6] for x in r.rows] if with_k1 else None, title)
    table, verdict = recovery_table(runs), claim(runs)
    (a.out / "recovery_table.md").write_text(f"# Recovery time per switch ({sc.name})\n\n{table}\n\n{verdict}\n")
    (a.out / "summary.json").write_text(json.dumps({n: r.summary() for n, r in runs.items()}, indent=2) + "\n")
    print(table)
    print()
    print(verdict)
    print(f"\nfigures -> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
