"""python -m hil.campaign: many seeded random worlds in-process; outcome rates and switch statistics.

Every world comes from its family and seed alone (``hil.worlds``: ``easy``, or ``hard`` rooms with
walls, gaps, targets near obstacles), so a campaign is reproducible and a failing seed can be rerun
on its own with ``--first SEED --count 1``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from can_db import cliargs
from hil.loop import controller_params, run_closed_loop
from hil.worlds import FAMILIES, world


def run_seed(args: tuple) -> dict[str, Any]:
    seed, overrides, rate_hz = args[:3]
    family = args[3] if len(args) > 3 else "easy"
    sc = world(family, seed)
    params = controller_params(sc, overrides)
    run = run_closed_loop(sc, params, rate_hz)
    s = run.summary()
    s["seed"] = seed
    s["family"] = family
    s["tags"] = list(sc.tags)
    s["n_obstacles"] = len(sc.world.obstacles)
    s["n_walls"] = len(sc.world.walls)
    return s


def run_campaign(first: int = 0, count: int = 200, overrides: dict[str, Any] | None = None, rate_hz: float = 100.0,
                 jobs: int = 1, family: str = "easy") -> dict[str, Any]:
    tasks = [(s, dict(overrides or {}), rate_hz, family) for s in range(first, first + count)]
    if jobs > 1:
        with ProcessPoolExecutor(jobs) as ex:
            results = list(ex.map(run_seed, tasks, chunksize=4))
    else:
        results = [run_seed(t) for t in tasks]
    return report(results, first, count, overrides, rate_hz, family)


def report(results: list[dict[str, Any]], first: int, count: int, overrides: dict[str, Any] | None,
           rate_hz: float, family: str) -> dict[str, Any]:
    """The campaign's statistics from its runs' summaries (also from a campaign.json's results)."""
    outcomes = Counter(r["outcome"] for r in results)
    t_min = results[0]["t_min_s"] if results else math.nan
    period = 1.0 / rate_hz
    # a switch the run ended (time limit) less than t_min + T after, unrecovered: not measurable
    switches, unmeasured = [], 0
    for r in results:
        for sw in r["switches"]:
            if sw["recovered_in_s"] is None and sw["t_s"] + t_min + period > r["time_s"] + 1e-9:
                unmeasured += 1
            else:
                switches.append(sw)
    # Switches whose V jumped above its target, were never cut by saturation, kept their set-point
    # and ran their course: the ones eq. 12 promises a recovery within t_min for.
    jumps = [sw for sw in switches if sw["recovered_in_s"] != 0.0]
    unsat = [sw for sw in jumps if not sw["saturated"] and not sw["superseded"] and not sw.get("setpoint_moved")]
    by_tag: dict[str, Counter] = {}
    for r in results:
        for tag in r["tags"]:
            by_tag.setdefault(tag, Counter())[r["outcome"]] += 1
    return {
        "count": count,
        "family": family,
        "by_feature": {k: dict(v) for k, v in sorted(by_tag.items())},
        "first_seed": first,
        "overrides": overrides or {},
        "outcomes": dict(outcomes),
        "reached_ratio": outcomes["reached"] / count if count else math.nan,
        "collisions": outcomes["collision"],
        "min_clearance_m": min(r["min_clearance_m"] for r in results),
        "mean_time_s": sum(r["time_s"] for r in results if r["outcome"] == "reached") / max(1, outcomes["reached"]),
        "switches": len(switches),
        "switches_unmeasured": unmeasured,
        "switches_saturated": sum(1 for sw in switches if sw["saturated"]),
        "jumps": len(jumps),
        "jumps_superseded": sum(1 for sw in jumps if sw["superseded"]),
        "jumps_setpoint_moved": sum(1 for sw in jumps if sw.get("setpoint_moved") and not sw["superseded"]),
        "unsaturated_jumps": len(unsat),
        "unsaturated_jumps_recovered_within_t_min": sum(
            1 for sw in unsat if sw["recovered_in_s"] is not None and sw["recovered_in_s"] <= t_min + period + 1e-9),
        "worst_recovery_s": max((sw["recovered_in_s"] for sw in unsat if sw["recovered_in_s"] is not None), default=None),
        "t_min_s": t_min,
        "failed_seeds": [(r["seed"], r["outcome"]) for r in results if r["outcome"] != "reached"],
        "results": results,
    }


def format_report(rep: dict[str, Any]) -> str:
    o = rep["outcomes"]
    lines = [
        f"campaign: {rep['count']} {rep.get('family', 'easy')} worlds from seed {rep['first_seed']}, "
        f"overrides {rep['overrides'] or 'none'}",
        f"  reached {o.get('reached', 0)} ({100 * rep['reached_ratio']:.1f} %), collisions {o.get('collision', 0)}, "
        f"timeouts {o.get('timeout', 0)}",
        f"  min clearance {rep['min_clearance_m']:.3f} m, mean time to target {rep['mean_time_s']:.1f} s",
        f"  switches {rep['switches']} (saturated {rep['switches_saturated']}; "
        f"{rep.get('switches_unmeasured', 0)} more too near the run's end to measure); V jumps {rep['jumps']}, of which "
        f"superseded {rep['jumps_superseded']}, set-point moved {rep['jumps_setpoint_moved']}",
        f"  unsaturated, not superseded, set-point-stable jumps {rep['unsaturated_jumps']}: recovered within "
        f"t_min + T {rep['unsaturated_jumps_recovered_within_t_min']} (worst {rep['worst_recovery_s']} s, "
        f"t_min {rep['t_min_s']:.3f} s)",
    ]
    if rep.get("family") == "hard":
        for tag, c in rep["by_feature"].items():
            n = sum(c.values())
            lines.append(f"  {tag:12s} {n:5d} worlds: reached {c.get('reached', 0)} ({100 * c.get('reached', 0) / n:.1f} %), "
                         f"collisions {c.get('collision', 0)}, timeouts {c.get('timeout', 0)}")
    if rep["failed_seeds"]:
        lines.append(f"  failed seeds: {rep['failed_seeds']}")
    return "\n".join(lines)


def plot_failure(path: Path, family: str, seed: int, overrides: dict[str, Any], rate_hz: float) -> None:
    """One world's run drawn: the path, the obstacles with their R_cl, the last 300 switches."""
    from firmware_py.telemetry import Event
    from hil.plots import plot_trajectory
    sc = world(family, seed)
    params = controller_params(sc, overrides)
    run = run_closed_loop(sc, params, rate_hz)
    xs, ys = [r[1] for r in run.rows], [r[2] for r in run.rows]
    mask = int(Event.CONTROLLER_SWITCH | Event.OBSTACLE_SWITCH | Event.PHASE_SWITCH)
    sw = [(r.x_m, r.y_m) for r in run.records if int(r.events) & mask]
    plot_trajectory(path, sc, [("robot (truth)", xs, ys)], sw[-300:], params.robot.robot_radius_m,
                    params.controller.epsilon_m, title=f"{sc.name}: {run.outcome} at {run.time_s:.1f} s, "
                                                        f"{', '.join(sc.tags[1:])}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.campaign", description=__doc__.splitlines()[0])
    p.add_argument("--family", choices=FAMILIES, default="easy", help="world family (default easy)")
    p.add_argument("--first", type=cliargs.non_negative_int, default=0, help="first seed (default 0)")
    p.add_argument("--count", type=cliargs.positive_int, default=200, help="number of worlds (default 200)")
    p.add_argument("--gain", choices=("constant", "paper", "discrete"))
    p.add_argument("--perception", choices=("ranges", "oracle"))
    p.add_argument("--velocity-law", choices=("bounded", "paper"))
    p.add_argument("--rate", type=cliargs.rate_hz, default=100.0, metavar="HZ")
    p.add_argument("--jobs", type=cliargs.positive_int, default=1, help="worker processes")
    p.add_argument("--out", type=Path, help="write campaign.json here")
    p.add_argument("--plot-failures", type=cliargs.non_negative_int, default=0, metavar="N",
                   help="with --out: re-run the first N failed worlds (deterministic) and draw each, failure_SEED.png")
    a = p.parse_args(argv)
    cliargs.check_out_dir(p, a.out)
    if a.plot_failures and a.out is None:
        p.error("--plot-failures needs --out")
    ov = {k: v for k, v in (("gain", a.gain), ("perception", a.perception), ("velocity_law", a.velocity_law)) if v}
    rep = run_campaign(a.first, a.count, ov, a.rate, a.jobs, a.family)
    print(format_report(rep))
    if a.out:
        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / "campaign.json").write_text(json.dumps(rep, indent=1) + "\n")
        for seed, outcome in rep["failed_seeds"][:a.plot_failures]:
            plot_failure(a.out / f"failure_{seed}.png", a.family, seed, ov, a.rate)
    return 0


if __name__ == "__main__":
    sys.exit(main())
