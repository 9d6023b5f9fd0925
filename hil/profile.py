"""python -m hil.profile: where a closed-loop run spends its time (figures only, nothing asserted).

``step``: replays the inputs of a scenario run through the pure ``step`` and times every call
(best of ``--repeat`` per tick), split into ticks with a fresh scan and ticks between scans: the
distribution over a real run, not one tick repeated as a benchmark does. ``loop``: the in-process
closed loop's time per tick by part (plant frames, controller receive, controller tick and the step
inside it, plant receive, physics), on the scenario or, with ``--family``, over generated worlds at
``--rate`` (what a campaign runs). ``--cprofile N`` adds the top N functions by own time.

Wall-clock figures on a shared machine: read them as the machine's, noted in the output.
"""

from __future__ import annotations

import argparse
import logging
import cProfile
import io
import json
import platform
import pstats
import sys
import time
from pathlib import Path
from typing import Any

from can_db import cliargs
from can_db.codec import Codec
from firmware_py import initial_state, step
from firmware_py.core.geometry import Circle, Pose
from firmware_py.core.step import Inputs, Target
from hil.loop import controller_params, default_time_limit
from hil.worlds import FAMILIES, world
from plant_sim import Plant, load_scenario
from plant_sim.node import PlantNode

DEFAULT_SCENARIO = Path(__file__).with_name("scenarios") / "paper.toml"


log = logging.getLogger("lcnav.profile")   #: what the tool says on stderr (-v/-q)


def machine() -> str:
    """CPU model, count and Python version (figures are this machine's)."""
    model = platform.processor() or ""
    try:
        model = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                     if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    import os
    return f"{platform.machine()} {model}, {os.cpu_count()} CPUs, Python {platform.python_version()}".replace("  ", " ")


def _quantiles(v: list[float]) -> dict[str, float | int | None]:
    if not v:
        return {"n": 0, "p50_us": None, "p99_us": None, "max_us": None}
    s = sorted(v)
    return {"n": len(s), "p50_us": round(s[len(s) // 2], 1), "p99_us": round(s[min(len(s) - 1, int(0.99 * len(s)))], 1),
            "max_us": round(s[-1], 1)}


def record_inputs(scenario_path: Path, overrides: dict[str, Any] | None = None):
    """(params, [(state, inputs)]) along a closed-loop run of the core on the plant (ranges at their cycle)."""
    sc = load_scenario(scenario_path)
    params = controller_params(sc, overrides)
    period = 1.0 / 100.0
    plant = Plant(sc.robot, sc.world, *sc.start)
    oracle = tuple(Circle(o.x, o.y, o.radius) for o in sc.world.obstacles) \
        if params.controller.perception == "oracle" else ()
    state = initial_state(params, Pose(*sc.start), Target(*sc.target))
    range_every = PlantNode(sc, period, Codec(e2e_crc=False), keep_views=False).range_every
    seq = []
    for k in range(int(default_time_limit(sc, params) * 100)):
        inp = Inputs(*plant.encoders(), plant.ranges() if k % range_every == 0 else None, oracle)
        seq.append((state, inp))
        res = step(params, state, inp, period)
        state = res.state
        if res.telemetry.mode.name == "GOAL_REACHED":
            break
        plant.command(res.command.left_rad_s, res.command.right_rad_s)
        plant.advance(period)
    return params, seq


def profile_step(scenario_path: Path, repeat: int = 3, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    params, seq = record_inputs(scenario_path, overrides)
    perf = time.perf_counter_ns
    best = [float("inf")] * len(seq)
    for _ in range(repeat):
        for i, (state, inp) in enumerate(seq):
            t = perf()
            step(params, state, inp, 0.01)
            dt = (perf() - t) / 1e3
            if dt < best[i]:
                best[i] = dt
    scan = [b for b, (_, inp) in zip(best, seq) if inp.ranges_m is not None]
    between = [b for b, (_, inp) in zip(best, seq) if inp.ranges_m is None]
    return {"what": "step", "scenario": str(scenario_path), "ticks": len(seq), "perception": params.controller.perception,
            "all": _quantiles(best), "scan_ticks": _quantiles(scan), "between_scans": _quantiles(between),
            "repeat": repeat, "machine": machine()}


def profile_loop(scenario_path: Path, overrides: dict[str, Any] | None = None, rate_hz: float = 100.0,
                 scenarios: list | None = None) -> dict[str, Any]:
    """The in-process loop of hil.loop, timed by part (same nodes, same codec settings), over one
    scenario file or over ``scenarios`` (generated worlds: what a campaign runs), at ``rate_hz``."""
    import firmware_py.node as node_mod
    from can_db.bases import build_database
    from firmware_py.node import ControllerNode
    runs = scenarios if scenarios is not None else [load_scenario(scenario_path)]
    period = 1.0 / rate_hz
    parts = dict.fromkeys(("plant_frames", "controller_receive", "controller_tick", "plant_receive", "physics"), 0.0)
    step_s = [0.0]
    real_step = node_mod.step
    perf = time.perf_counter

    def timed_step(*a):
        t = perf()
        r = real_step(*a)
        step_s[0] += perf() - t
        return r
    node_mod.step = timed_step
    n = 0
    try:
        for sc in runs:
            params = controller_params(sc, overrides)
            db = build_database(params.base)
            ctrl = ControllerNode(params, period, start=Pose(*sc.start), target=Target(*sc.target),
                                  codec=Codec(db, e2e_max_delta=params.runtime.e2e_max_delta, e2e_crc=False),
                                  telemetry=False)
            plant = PlantNode(sc, period, Codec(db, e2e_crc=False), keep_views=False, base=params.base)
            for _ in range(int(round(default_time_limit(sc, params) / period))):
                t0 = perf()
                frames = plant.frames()
                t1 = perf()
                for f in frames:
                    ctrl.receive(f)
                t2 = perf()
                out = ctrl.tick()
                t3 = perf()
                for f in out:
                    plant.receive(f)
                t4 = perf()
                done = ctrl.records[-1].mode.name == "GOAL_REACHED" or plant.advance()
                t5 = perf()
                for key, dt in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)):
                    parts[key] += dt
                n += 1
                if done:
                    break
    finally:
        node_mod.step = real_step
    total = sum(parts.values())
    per_tick = {k: round(v / n * 1e6, 1) for k, v in parts.items()}
    per_tick["step_inside_tick"] = round(step_s[0] / n * 1e6, 1)
    return {"what": "loop", "scenario": str(scenario_path) if scenarios is None else f"{len(runs)} worlds",
            "rate_hz": rate_hz, "ticks": n, "per_tick_us": per_tick, "total_per_tick_us": round(total / n * 1e6, 1),
            "real_time_factor": round(n * period / total, 1), "machine": machine()}


def top_functions(fn, n: int) -> str:
    pr = cProfile.Profile()
    pr.enable()
    fn()
    pr.disable()
    buf = io.StringIO()
    pstats.Stats(pr, stream=buf).sort_stats("tottime").print_stats(n)
    return buf.getvalue()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.profile", description=__doc__.splitlines()[0])
    p.add_argument("what", choices=("step", "loop"))
    p.add_argument("scenario", nargs="?", type=Path, default=DEFAULT_SCENARIO, help="scenario TOML (default: paper)")
    p.add_argument("--perception", choices=("ranges", "oracle"))
    p.add_argument("--repeat", type=cliargs.positive_int, default=3, help="step: runs over the inputs, best kept per tick")
    p.add_argument("--cprofile", type=cliargs.positive_int, metavar="N", help="also print the top N functions by own time")
    p.add_argument("--json", action="store_true", help="print JSON only")
    p.add_argument("--family", choices=FAMILIES, help="loop: generated worlds of this family instead of the "
                                                      "scenario (what a campaign runs)")
    p.add_argument("--first", type=cliargs.non_negative_int, default=0, metavar="SEED", help="loop: first world seed")
    p.add_argument("--count", type=cliargs.positive_int, default=10, metavar="N", help="loop: number of worlds")
    p.add_argument("--rate", type=cliargs.rate_hz, metavar="HZ", help="loop: control rate (default: 100)")
    cliargs.add_verbosity(p)
    a = p.parse_args(argv)
    cliargs.setup_logging(a)
    if a.repeat < 1:
        p.error("--repeat must be >= 1")
    if a.what != "loop" and (a.family or a.rate is not None):
        p.error("--family / --rate: only with loop (step replays the scenario at 100 Hz)")
    rate = 100.0 if a.rate is None else a.rate
    try:
        load_scenario(a.scenario)
    except Exception as e:  # noqa: BLE001 - scenario errors name the file and key
        log.error(f"error: {e}")
        return 2
    ov = {"perception": a.perception} if a.perception else None
    worlds = [world(a.family, s) for s in range(a.first, a.first + a.count)] if a.family else None

    def run() -> dict[str, Any]:
        return profile_step(a.scenario, a.repeat, ov) if a.what == "step" else \
            profile_loop(a.scenario, ov, rate, worlds)
    res = run()
    where = f"{a.family} worlds {a.first}-{a.first + a.count - 1}" if a.family else a.scenario.name
    where += f" at {rate:g} Hz" if a.what == "loop" else ""
    if a.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"{a.what} on {where}, {res['ticks']} ticks; machine {res['machine']}")
        if a.what == "step":
            for k in ("all", "scan_ticks", "between_scans"):
                q = res[k]
                print(f"  {k:14s} n={q['n']:5d}  p50 {q['p50_us']} µs  p99 {q['p99_us']} µs  max {q['max_us']} µs")
        else:
            for k, v in res["per_tick_us"].items():
                print(f"  {k:20s} {v:7.1f} µs/tick")
            print(f"  {'total':20s} {res['total_per_tick_us']:7.1f} µs/tick = {res['real_time_factor']}x real time")
    if a.cprofile:
        if a.what == "step":
            params, seq = record_inputs(a.scenario, ov)
            print(top_functions(lambda: [step(params, s, i, 0.01) for s, i in seq], a.cprofile))
        else:
            print(top_functions(run, a.cprofile))
    return 0


if __name__ == "__main__":
    sys.exit(main())
