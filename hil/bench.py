"""python -m hil.bench: the benchmark of record for speed and for real time (figures, never asserts).

``step``: the in-process closed loop (the controller and plant nodes, no bus) over a fixed set of
worlds at each rate, run ``--repeat`` times; every tick's core step is timed and the minimum over
the repeats kept (load only adds), beside its work units (``firmware_py.core.work``) and the objects
it leaves allocated (``hil.counts``). Per world and over all: step p50 / p99 / max, work p99 / max,
objects, and the loop's real-time factor. The paper scenario is always added: its step median and
p99 are goals of their own; ``--instructions`` adds its instructions and objects created per tick
under callgrind (step and loop).

``realtime``: realtime SIL (``hil.sil``: the controller and the plant as processes on a bus) of the
same worlds at each rate, optionally with ``--load N`` spinning processes beside it (both cores
busy); per world: overruns and skipped deadlines, the core step's p50 / p99 / max as the running
controller timed it, work units, feedback rejected as implausible, garbage collections inside a
tick and in the idle part of the period, SAFE_STOP ticks by cause, and the
outcome against the same world's lockstep outcome. A SAFE_STOP between the start-up (waiting for
the base) and the end of the run has no explanation here (nothing is injected): ``--check`` exits 1
on any, and on a world lockstep reaches that real time does not.

Writes ``report.json`` and ``report.md`` to ``--out``; the machine and how the core runs (compiled
or not) are in both. Exit 0 when it ran, 1 when ``--check`` failed, 2 on bad options, 3 when no bus
can be had (realtime).
"""

from __future__ import annotations

import argparse
import logging
import gc
import json
import math
import multiprocessing
import os
import sys
import time
from pathlib import Path
from typing import Any

from can_db import cliargs
from can_db.files import CutMessage
from hil.counts import summarize_objects

PAPER = "hil/scenarios/paper.toml"
DEFAULT_WORLDS = "hard:10000-10019"
#: goals of the real-time issue, as (what, limit): compared in the report, never asserted
STEP_GOALS = {100.0: {"max_us": 2000.0, "p99_us": 1000.0}, 20.0: {"max_us": 5000.0}}
PAPER_GOALS = {"p50_us": 10.0, "p99_us": 50.0}
MOVING = ("ATTRACTION", "AVOIDANCE_ATTRACTIVE", "AVOIDANCE_REPULSIVE")


log = logging.getLogger("lcnav.bench")   #: what the tool says on stderr (-v/-q)


class BenchError(CutMessage, ValueError):
    """A bad --worlds or --rate value; names it."""


def parse_worlds(spec: str) -> list[str]:
    """``hard:10000-10019,easy:3,paper,path.toml`` -> the sources one by one (FAMILY:SEED or a file)."""
    from hil.worlds import FAMILIES
    out: list[str] = []
    for item in (s.strip() for s in spec.split(",")):
        if not item:
            continue
        if item == "paper":
            out.append(PAPER)
            continue
        fam, sep, seeds = item.partition(":")
        if sep and fam in FAMILIES:
            a, dash, b = seeds.partition("-")
            if not a.isdigit() or (dash and not b.isdigit()):
                raise BenchError(f"--worlds: {item!r}: expected FAMILY:SEED or FAMILY:FIRST-LAST")
            lo, hi = int(a), int(b) if dash else int(a)
            if hi < lo or hi - lo >= 10000:
                raise BenchError(f"--worlds: {item!r}: LAST must be >= FIRST (at most 10000 worlds)")
            out += [f"{fam}:{s}" for s in range(lo, hi + 1)]
        elif item.endswith(".toml"):
            out.append(item)
        else:
            raise BenchError(f"--worlds: {item!r}: expected FAMILY:SEED[-LAST] (families {', '.join(FAMILIES)}), "
                             "paper, or a scenario .toml")
    if not out:
        raise BenchError("--worlds: no world given")
    return out


def parse_rates(spec: str) -> list[float]:
    rates = []
    for item in spec.split(","):
        try:
            rates.append(cliargs.rate_hz(item.strip()))
        except argparse.ArgumentTypeError as e:
            raise BenchError(f"--rate: {e}") from None
    return rates


def machine() -> str:
    from hil.profile import machine as m
    return m()


def build() -> str:
    import firmware_py.core.step  # noqa: F401 - import the core so that build() sees how it runs
    from firmware_py import core
    return core.build()["summary"]


def _q(v: list[float], q: float) -> float | None:
    if not v:
        return None
    s = sorted(v)
    return s[min(len(s) - 1, int(q * len(s)))]


# -- step: the in-process loop ------------------------------------------------------------------

def _timed_run(source: str, rate: float) -> tuple[list[float], list[int], str, float, float, list[int], list[int]]:
    """One in-process run: (step seconds per tick, work units per tick, outcome, loop wall s, simulated
    s, pymalloc blocks and GC containers each step left allocated at its return)."""
    import firmware_py.node as node_mod
    from hil.loop import controller_params, run_closed_loop
    from hil.worlds import load_source
    sc = load_source(source)
    params = controller_params(sc)
    times: list[float] = []
    blocks: list[int] = []
    containers: list[int] = []
    real = node_mod.step
    perf = time.perf_counter
    allocated, count = sys.getallocatedblocks, gc.get_count

    def timed(*a):
        b0, g0 = allocated(), count()[0]
        t = perf()
        r = real(*a)
        times.append(perf() - t)
        blocks.append(allocated() - b0)
        containers.append(count()[0] - g0)
        return r
    node_mod.step = timed
    # the collector off while timed: this harness keeps every tick's record and trace row, which the
    # controller writes out and drops, and a full collection over them would land in some step (the
    # controller's own collections are in the realtime report's gc figures)
    gc.collect()
    gc.disable()
    try:
        t0 = perf()
        run = run_closed_loop(sc, params, rate)
        wall = perf() - t0
    finally:
        node_mod.step = real
        gc.enable()
    work = [sum(r.work) for r in run.records]
    return times, work, run.outcome, wall, len(run.records) / rate, blocks, containers


def _step_world(args: tuple[str, float, int]) -> dict[str, Any]:
    source, rate, repeat = args
    best: list[float] | None = None
    walls = []
    work: list[int] = []
    outcome, sim = "", 0.0
    blocks: list[int] = []
    containers: list[int] = []
    for _ in range(repeat):
        times, work, outcome, wall, sim, blocks, containers = _timed_run(source, rate)
        best = times if best is None else [min(a, b) for a, b in zip(best, times)]
        walls.append(wall)
    us = [t * 1e6 for t in best or []]
    return {"world": source, "rate_hz": rate, "outcome": outcome, "ticks": len(us),
            "step_us": {"p50": _round(_q(us, 0.5)), "p99": _round(_q(us, 0.99)), "max": _round(max(us, default=0.0))},
            "work": {"p99": _q(work, 0.99), "max": max(work, default=0)},
            "loop_real_time_factor": round(sim / min(walls), 1) if walls and min(walls) > 0 else None,
            "objects": summarize_objects({"blocks": blocks, "containers": containers}),
            "_us": us, "_work": work}


def _round(x: float | None) -> float | None:
    return None if x is None else round(x, 1)


def bench_step(sources: list[str], rates: list[float], repeat: int, jobs: int,
               instructions: bool = False) -> dict[str, Any]:
    tasks = [(s, r, repeat) for r in rates for s in sources] + [(PAPER, 100.0, repeat)]
    if jobs > 1:
        with multiprocessing.get_context("spawn").Pool(jobs) as pool:
            worlds = pool.map(_step_world, tasks)
    else:
        worlds = [_step_world(t) for t in tasks]
    paper = worlds.pop()
    by_rate = {}
    for r in rates:
        ws = [w for w in worlds if w["rate_hz"] == r]
        us = [u for w in ws for u in w["_us"]]
        worst = max(ws, key=lambda w: w["step_us"]["max"] or 0.0)
        work_worst = max(ws, key=lambda w: w["work"]["max"])
        by_rate[str(r)] = {"worlds": len(ws), "ticks": len(us),
                           "step_us": {"p50": _round(_q(us, 0.5)), "p99": _round(_q(us, 0.99)),
                                       "max": _round(max(us, default=0.0))},
                           "worst_world": worst["world"], "work_max": work_worst["work"]["max"],
                           "work_max_world": work_worst["world"],
                           "work_p99": _q([u for w in ws for u in w["_work"]], 0.99),
                           "objects_max": {k: max((w["objects"][k]["max"] or 0) for w in ws) for k in ("blocks", "containers")},
                           "loop_real_time_factor_median": _q([w["loop_real_time_factor"] or 0.0 for w in ws], 0.5),
                           "goals": _goals(STEP_GOALS.get(r, {}), {"max_us": max(us, default=0.0),
                                                                    "p99_us": _q(us, 0.99) or 0.0})}
    for w in worlds + [paper]:
        del w["_us"], w["_work"]
    paper_goals = _goals(PAPER_GOALS, {"p50_us": paper["step_us"]["p50"] or 0.0, "p99_us": paper["step_us"]["p99"] or 0.0})
    if instructions:
        from hil.counts import callgrind
        paper["callgrind"] = callgrind(PAPER, 100.0)
    return {"what": "step", "machine": machine(), "core": build(), "repeat": repeat, "by_rate": by_rate,
            "paper": {**paper, "goals": paper_goals}, "worlds": worlds}


def _goals(goals: dict[str, float], measured: dict[str, float]) -> dict[str, Any]:
    return {k: {"goal": v, "measured": round(measured[k], 1), "met": measured[k] <= v} for k, v in goals.items()}


# -- realtime: SIL ------------------------------------------------------------------------------

def classify_stops(records, end_tick: int | None = None) -> dict[str, Any]:
    """SAFE_STOP ticks of a run: before the robot first moved (start-up: waiting for the base), after
    it reached the goal or the plant ended the run (``end_tick``: a contact, after which the
    simulated base stops: the run is over), and between, by the cause CTRL_FAULT named (none of
    those has an explanation in a run with nothing injected)."""
    from firmware_py.bases import SOURCE_NAMES
    modes = [r.mode.name for r in records]
    first = next((i for i, m in enumerate(modes) if m in MOVING), len(modes))
    # the run is over at the goal; a run that did not get there ends when the records do (a robot
    # that stopped for good before is stopped during the run)
    last = next((i for i, m in enumerate(modes) if m == "GOAL_REACHED"), len(modes) - 1)
    if end_tick is not None:
        last = min(last, next((i for i, r in enumerate(records) if r.tick >= end_tick), len(records)) - 1)
    during: dict[str, int] = {}
    for r in records[first:last + 1]:
        if r.mode.name == "SAFE_STOP":
            name = SOURCE_NAMES[r.fault_source] if 0 <= r.fault_source < len(SOURCE_NAMES) else str(r.fault_source)
            during[name] = during.get(name, 0) + 1
    start = sum(1 for m in modes[:first] if m == "SAFE_STOP")
    end = sum(1 for m in modes[last + 1:] if m == "SAFE_STOP")
    return {"start_up": start, "after_the_run": end, "during": during, "unexplained": sum(during.values())}


def run_end_tick(summary: dict[str, Any], rate: float) -> int | None:
    """The controller tick at which the plant ended the run, when it did before the goal: a contact
    (the simulated base stops at it) or the time limit (the plant's run ends, the base stops and
    says so: "the base's run ended"). None for a run that reached its goal (GOAL_REACHED ends it)."""
    if summary.get("collision"):
        return math.floor(summary["collision"]["t_s"] * rate)
    if summary.get("outcome") == "timeout" and summary.get("time_s") is not None:
        return math.floor(summary["time_s"] * rate)
    return None


def _realtime_world(source: str, rate: float, iface: str, channel: str, out: Path, rt: bool,
                    time_limit_s: float | None, base: str = "lcnav") -> dict[str, Any]:
    import dataclasses

    from firmware_py.node import Record
    from firmware_py.params import params_from_tables
    from hil.loop import controller_params, run_closed_loop
    from hil.sil import run_sil
    from hil.worlds import load_source
    sc = load_source(source)
    params = params_from_tables(base=controller_params(sc), base_table={"profile": base})
    lockstep = run_closed_loop(dataclasses.replace(sc, base=params.base), params, rate, time_limit_s).outcome
    d = out / f"{source.replace('/', '_').replace(':', '_')}@{rate:g}-{base}"
    s = run_sil(Path(source), params, iface, channel, "realtime", rate, d, time_limit_s, rt=rt)
    si = s["sil"]
    cs = si.get("controller_stats") or {}
    recs = [Record.parse(line) for line in (d / "controller.csv").read_text().splitlines()[1:] if line]
    step = (cs.get("phases") or {}).get("step") or {}
    return {"world": source, "rate_hz": rate, "base": base, "outcome": s["outcome"], "lockstep_outcome": lockstep,
            "overruns": cs.get("overruns"), "skipped": cs.get("skipped"),
            "step_us": {"p50": step.get("p50_us"), "p99": step.get("p99_us"), "max": step.get("max_us")},
            "work": {k: (s.get("work_units") or {}).get(k) for k in ("p99", "max")},
            "feedback_implausible": cs.get("feedback_implausible"),
            "safe_stop": classify_stops(recs, end_tick=run_end_tick(s, rate)),
            "plant_late_periods": si.get("plant_late_periods"), "plant_stalled_periods": si.get("plant_stalled_periods"),
            "command_gap_ms": command_gap_ms(d / "bus.log", params),
            "bus_log_complete": (si.get("bus_log") or {}).get("complete"), "rt": si.get("rt"),
            "gc": cs.get("gc"), "controller_core": cs.get("core"), "out": str(d)}


#: the controller's command frames per base profile: the base stops (lcnav, AgileX) or its watchdog
#: fires (ODrive, 0.2 s as commissioned) when they stop coming
COMMAND_FRAMES = {"lcnav": ("WHEEL_CMD",), "odrive": ("Left_Set_Input_Vel", "Right_Set_Input_Vel"),
                  "agilex": ("MOTION_COMMAND",)}


def command_gap_ms(log: Path, params) -> float | None:
    """The longest interval between two of the controller's command frames on the bus (each ID), from
    the recorder's log: how long the base went without a command (the ODrive watchdog's measure)."""
    import can

    from can_db.bases import build_database
    from can_db.codec import Codec
    codec = Codec(build_database(params.base))
    ids = {codec.frame_id(n) for n in COMMAND_FRAMES[params.base.profile]}
    last: dict[int, float] = {}
    worst = 0.0
    try:
        for m in can.LogReader(str(log)):
            if m.arbitration_id in ids:
                t0 = last.get(m.arbitration_id)
                if t0 is not None:
                    worst = max(worst, m.timestamp - t0)
                last[m.arbitration_id] = m.timestamp
    except (OSError, ValueError):
        return None
    return round(worst * 1e3, 1) if last else None


def _spinners(n: int) -> list[multiprocessing.Process]:
    procs = [multiprocessing.get_context("spawn").Process(target=_spin, daemon=True) for _ in range(n)]
    for p in procs:
        p.start()
    return procs


def _spin() -> None:
    while True:
        pass


def bench_realtime(sources: list[str], rates: list[float], iface: str, channel: str, out: Path, load: int,
                   rt: bool, time_limit_s: float | None, echo=print, base: str = "lcnav") -> dict[str, Any]:
    spin = _spinners(load)
    worlds = []
    try:
        for r in rates:
            for src in sources:
                w = _realtime_world(src, r, iface, channel, out, rt, time_limit_s, base)
                worlds.append(w)
                echo(_line(w))
    finally:
        for p in spin:
            p.terminate()
    bad = [w for w in worlds if w["safe_stop"]["unexplained"] or
           (w["lockstep_outcome"] == "reached" and w["outcome"] != "reached")]
    return {"what": "realtime", "machine": machine(), "core": build(), "bus": f"{iface}:{channel}", "base": base,
            "load": load,
            "rt": rt, "worlds": worlds,
            "totals": {"runs": len(worlds), "overruns": sum(w["overruns"] or 0 for w in worlds),
                       "unexplained_safe_stop_ticks": sum(w["safe_stop"]["unexplained"] for w in worlds),
                       "feedback_implausible": sum(w["feedback_implausible"] or 0 for w in worlds),
                       "collections_in_tick": sum(((w.get("gc") or {}).get("collections_in_tick") or 0) for w in worlds),
                       "idle_collections": sum(sum((w.get("gc") or {}).get("idle_collections_by_generation") or [])
                                               for w in worlds),
                       "reached": sum(w["outcome"] == "reached" for w in worlds),
                       "lockstep_reached": sum(w["lockstep_outcome"] == "reached" for w in worlds),
                       "failed": [f"{w['world']}@{w['rate_hz']:g}" for w in bad]}}


def _line(w: dict[str, Any]) -> str:
    st = w["safe_stop"]
    return (f"{w['world']} @ {w['rate_hz']:g} Hz: {w['outcome']} (lockstep {w['lockstep_outcome']}), overruns "
            f"{w['overruns']}, skipped {w['skipped']}, step p50/p99/max {w['step_us']['p50']}/{w['step_us']['p99']}/"
            f"{w['step_us']['max']} us, work max {w['work']['max']}, longest command gap {w['command_gap_ms']} ms, "
            f"implausible {w['feedback_implausible']}, "
            f"SAFE_STOP during the run {st['unexplained']} {st['during'] or ''}")


# -- reports ------------------------------------------------------------------------------------

def markdown(rep: dict[str, Any]) -> str:
    lines = [f"# hil.bench {rep['what']}", "", f"Machine: {rep['machine']}; core: {rep['core']}.", ""]
    if rep["what"] == "step":
        lines += [f"Each tick's core step timed in the in-process loop, the minimum of {rep['repeat']} runs "
                  "(the garbage collector off while timed: the harness keeps every tick's record).", "",
                  "| rate | worlds | ticks | step p50 µs | p99 µs | max µs (world) | work max (world) | loop × real time (median) | goals |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for r, b in rep["by_rate"].items():
            goals = "; ".join(f"{k} ≤ {g['goal']:g}: {g['measured']:g} {'met' if g['met'] else 'NOT met'}"
                              for k, g in b["goals"].items()) or "-"
            lines.append(f"| {float(r):g} Hz | {b['worlds']} | {b['ticks']} | {b['step_us']['p50']} | {b['step_us']['p99']} | "
                         f"{b['step_us']['max']} ({b['worst_world']}) | {b['work_max']} ({b['work_max_world']}) | "
                         f"{b['loop_real_time_factor_median']} | {goals} |")
        p = rep["paper"]
        goals = "; ".join(f"{k} ≤ {g['goal']:g}: {g['measured']:g} {'met' if g['met'] else 'NOT met'}"
                          for k, g in p["goals"].items())
        ob = p["objects"]
        lines += ["", f"Paper scenario at 100 Hz: step p50 {p['step_us']['p50']} µs, p99 {p['step_us']['p99']} µs, "
                      f"max {p['step_us']['max']} µs; loop {p['loop_real_time_factor']}× real time; {goals}. "
                      f"Objects a step leaves allocated at its return (pymalloc blocks / GC containers): p50 "
                      f"{ob['blocks']['p50']} / {ob['containers']['p50']}, max {ob['blocks']['max']} / "
                      f"{ob['containers']['max']}."]
        cg = p.get("callgrind")
        if cg:
            if not cg.get("available"):
                lines += ["", f"Instructions: not counted ({cg['why']})."]
            else:
                for part in ("step", "loop"):
                    c = cg[part]
                    lines += ["", f"Callgrind, paper at 100 Hz, {part} (mean of {c.get('ticks')} ticks): " + (
                        c["why"] if "why" in c else
                        f"{c['instructions']:,} instructions, {c['objects_created']} objects created, "
                        f"{c['gc_containers']} GC containers" +
                        (f", {c['floats_boxed']} floats boxed" if c.get("floats_boxed") is not None else "") + " a tick.")]
        lines += ["",
                  "| world | rate | outcome | ticks | step p50 | p99 | max µs | work p99 | work max |", "|---|---|---|---|---|---|---|---|---|"]
        for w in rep["worlds"]:
            lines.append(f"| {w['world']} | {w['rate_hz']:g} | {w['outcome']} | {w['ticks']} | {w['step_us']['p50']} | "
                         f"{w['step_us']['p99']} | {w['step_us']['max']} | {w['work']['p99']} | {w['work']['max']} |")
    else:
        t = rep["totals"]
        lines += [f"Realtime SIL on {rep['bus']} (base {rep.get('base', 'lcnav')}), {rep['load']} spinning process(es) "
                  "beside it, SCHED_FIFO "
                  f"{'on' if rep['rt'] else 'off'}. Runs {t['runs']}: reached {t['reached']} (lockstep "
                  f"{t['lockstep_reached']}), overruns {t['overruns']}, feedback rejected as implausible "
                  f"{t['feedback_implausible']}, garbage collections inside a tick {t['collections_in_tick']} "
                  f"(in the idle part of the period {t['idle_collections']}), "
                  f"SAFE_STOP ticks with no explanation {t['unexplained_safe_stop_ticks']}; "
                  f"failed: {', '.join(t['failed']) or 'none'}.", "",
                  "| world | rate | outcome (lockstep) | overruns | skipped | step p50 / p99 / max µs | work max | longest command gap ms | implausible | SAFE_STOP start / during (causes) / after |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for w in rep["worlds"]:
            st = w["safe_stop"]
            lines.append(f"| {w['world']} | {w['rate_hz']:g} | {w['outcome']} ({w['lockstep_outcome']}) | {w['overruns']} | "
                         f"{w['skipped']} | {w['step_us']['p50']} / {w['step_us']['p99']} / {w['step_us']['max']} | "
                         f"{w['work']['max']} | {w['command_gap_ms']} | {w['feedback_implausible']} | {st['start_up']} / {st['unexplained']} "
                         f"{st['during'] or ''} / {st['after_the_run']} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(prog="python -m hil.bench", description=__doc__.splitlines()[0])
    p.add_argument("what", choices=("step", "realtime"))
    p.add_argument("--worlds", default=DEFAULT_WORLDS,
                   help=f"FAMILY:FIRST-LAST, FAMILY:SEED, paper or scenario files, comma-separated (default {DEFAULT_WORLDS})")
    p.add_argument("--rate", default="20,100", metavar="HZ[,HZ...]", help="control rates (default 20,100)")
    p.add_argument("--repeat", type=cliargs.positive_int, default=3, help="step: runs per world, the minimum kept per tick")
    p.add_argument("--jobs", type=cliargs.positive_int, default=1, help="step: worlds in parallel (1: the timing's "
                                                                        "own CPU; more runs faster but times are noisier)")
    p.add_argument("--instructions", action="store_true",
                   help="step: also the paper run's instructions and objects created per tick under valgrind's "
                        "callgrind (exact; about a minute; says so where valgrind is not installed)")
    p.add_argument("--bus", default="auto", help="realtime: as hil.sil --bus (default auto)")
    p.add_argument("--load", type=cliargs.non_negative_int, default=0, metavar="N",
                   help="realtime: N spinning processes beside each run (2: both cores of this machine busy)")
    p.add_argument("--rt", choices=("auto", "on", "off"), default="auto", help="realtime: as hil.sil --rt")
    p.add_argument("--base", choices=("lcnav", "odrive", "agilex"), default="lcnav", help="realtime: the base profile")
    p.add_argument("--time-limit", type=cliargs.positive, metavar="S", help="simulated seconds per run (default: the world's)")
    p.add_argument("--check", action="store_true", help="realtime: exit 1 on a SAFE_STOP with no explanation, or a "
                                                        "world lockstep reaches and real time does not")
    p.add_argument("--out", type=Path, default=None, help="report directory (default out/bench/WHAT)")
    cliargs.add_verbosity(p)
    a = p.parse_args(argv)
    cliargs.setup_logging(a)
    cliargs.check_out_dir(p, a.out)
    try:
        sources = parse_worlds(a.worlds)
        rates = parse_rates(a.rate)
        from hil.worlds import load_source
        for s in dict.fromkeys(sources):
            load_source(s)
    except (BenchError, ValueError) as e:
        log.error(f"error: {e}")
        return 2
    out = a.out or Path("out") / "bench" / a.what
    if a.what == "step":
        rep = bench_step(sources, rates, a.repeat, a.jobs, a.instructions)
    else:
        from can_db.process import realtime_helps
        from hil.sil import VCAN_HELP, in_private_netns, reexec_in_netns, resolve_bus
        bus = resolve_bus(a.bus)
        if bus is None:
            if in_private_netns():
                log.error(f"error: {VCAN_HELP}")
                return 3
            rc = reexec_in_netns(argv, module="hil.bench")
            if rc is None:
                log.error(f"error: {VCAN_HELP}")
                return 3
            return rc
        rt = a.rt == "on" or (a.rt == "auto" and realtime_helps())
        rep = bench_realtime(sources, rates, bus[0], bus[1], out, a.load, rt, a.time_limit, base=a.base)
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps(rep, indent=1) + "\n", encoding="utf-8")
    md = markdown(rep)
    (out / "report.md").write_text(md, encoding="utf-8")
    print(md)
    print(f"-> {out / 'report.md'}")
    if a.check and a.what == "realtime" and rep["totals"]["failed"]:
        log.error(f"check FAILED: {', '.join(rep['totals']['failed'])}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
