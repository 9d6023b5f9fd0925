"""PNG plots of a run: trajectory with obstacles and limit circles (Fig. 5), V / mode / k1 over time (Figs. 4, 6).

matplotlib is imported here only, lazily, with the Agg backend: never in the controller process.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

MODE_LEVEL = {"IDLE": 0, "ATTRACTION": 1, "AVOIDANCE_ATTRACTIVE": 2, "AVOIDANCE_REPULSIVE": 3,
              "GOAL_REACHED": 4, "SAFE_STOP": 5, "EVADE": 6}


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def plot_trajectory(path: Path, scenario, series: Sequence[tuple[str, list[float], list[float]]],
                    switch_points: Sequence[tuple[float, float]] = (), robot_radius_m: float = 0.2,
                    epsilon_m: float = 0.15, title: str = "", t_end_s: float | None = None) -> None:
    """Fig. 5: trajectories, obstacles (filled), R_cl circles (dashed), start, target, switch points,
    and each mover's walk up to ``t_end_s`` (dotted, its disc where it was at the end)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    for o in scenario.world.obstacles:
        ax.add_patch(plt.Circle((o.x, o.y), o.radius, color="0.35"))
        ax.add_patch(plt.Circle((o.x, o.y), o.radius + robot_radius_m + epsilon_m, fill=False, ls="--", color="0.5"))
    for w in scenario.world.walls:
        ax.plot([w.x1, w.x2], [w.y1, w.y2], color="k", lw=2)
    tx, ty, tr = scenario.target
    ax.add_patch(plt.Circle((tx, ty), tr, color="tab:green", alpha=0.6))
    ax.plot(*scenario.start[:2], "ko")
    movers = getattr(scenario.world, "movers", ())
    if movers and t_end_s is not None:
        n = max(2, int(t_end_s / 0.05) + 1)
        for i, m in enumerate(movers):
            pts = [m.at(t_end_s * j / (n - 1)) for j in range(n)]
            ax.plot([p[0] for p in pts], [p[1] for p in pts], ":", color="tab:purple", lw=1.0,
                    label="movers' walks" if i == 0 else None)
            ax.add_patch(plt.Circle((pts[-1][0], pts[-1][1]), m.radius, color="tab:purple", alpha=0.45))
    for label, xs, ys in series:
        ax.plot(xs, ys, label=label, lw=1.4)
    if switch_points:
        ax.plot([p[0] for p in switch_points], [p[1] for p in switch_points], "rx", ms=7, label="switch")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title or scenario.name)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_lyapunov(path: Path, t: list[float], V: list[float], modes: list[str], k1: list[float] | None = None,
                  title: str = "", gaps: Sequence[tuple[float, float]] = (), note: str = "") -> None:
    """Figs. 4 and 6: V over time with the active controller, and k1 when given. ``gaps`` (time
    spans with no data, e.g. frames missing from a bus log) are shaded red; ``note`` goes under the title."""
    plt = _plt()
    n = 3 if k1 is not None else 2
    fig, axes = plt.subplots(n, 1, figsize=(7.5, 2.2 * n + 0.6), sharex=True)
    for ax in axes:
        for a, b in gaps:
            ax.axvspan(a, b, color="tab:red", alpha=0.25, lw=0)
    axes[0].plot(t, V, lw=1.2)
    axes[0].set_ylabel("V = θ̃²/2")
    axes[0].set_yscale("symlog", linthresh=1e-4)
    axes[0].grid(alpha=0.3)
    axes[1].step(t, [MODE_LEVEL.get(m, -1) if m else float("nan") for m in modes], where="post", lw=1.2, color="tab:orange")
    axes[1].set_yticks([1, 2, 3, 4, 6], ["attraction", "avoid (attr.)", "avoid (rep.)", "goal", "evade"])
    axes[1].set_ylabel("controller")
    axes[1].grid(alpha=0.3)
    if k1 is not None:
        axes[2].step(t, k1, where="post", lw=1.2, color="tab:red")
        axes[2].set_ylabel("k1")
        axes[2].grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    if title or note:
        axes[0].set_title(title + (f"\n{note} (shaded: no data)" if note else ""),
                          color="tab:red" if note else "black")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_run(out_dir: Path, run) -> list[Path]:
    """The plots written by ``hil.closed_loop``: trajectory.png and lyapunov.png."""
    rows = run.rows
    t = [r[0] for r in rows]
    sw = [(r[1], r[2]) for r, tel in zip(rows, run.telemetry) if tel.events & 7]
    p1, p2 = out_dir / "trajectory.png", out_dir / "lyapunov.png"
    c = run.params.controller
    plot_trajectory(p1, run.scenario, [("robot", [r[1] for r in rows], [r[2] for r in rows])], sw,
                    run.params.robot.robot_radius_m, c.epsilon_m,
                    f"{run.scenario.name}: {run.outcome} in {run.time_s:.2f} s (gain={c.gain})", run.time_s)
    plot_lyapunov(p2, t, [r[5] for r in rows], [r[4] for r in rows], [r[6] for r in rows],
                  f"{run.scenario.name}: V, controller and k1")
    return [p1, p2]
