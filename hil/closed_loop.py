"""python -m hil.closed_loop: controller core + plant model in one process at a fixed period.

Writes summary.json, trace.csv, world.json (for hil.replay), trajectory.png and lyapunov.png to --out. Exit 0 when the run
completed, whatever its outcome; 2 on bad input (scenario, parameters, options).
"""

from __future__ import annotations

import argparse
import logging
import json
import sys
from pathlib import Path

import dataclasses

from can_db import cliargs
from can_db.files import safe_name
from can_db.bases import BASES
from firmware_py.params import ConfigError, load_params, params_from_tables
from hil.loop import controller_params, run_closed_loop, trace_csv
from hil.worlds import load_source
from plant_sim import ScenarioError
from plant_sim.bases import EmulationError, emulation_from_table, emulation_table, parse_assignments


log = logging.getLogger("lcnav.closed_loop")   #: what the tool says on stderr (-v/-q)


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """Options shared by the harnesses that run one scenario."""
    p.add_argument("scenario", help="scenario TOML file (see README: Scenario format), or a generated world "
                                    "FAMILY:SEED (e.g. hard:10001; families easy, hard, crowd, crossing)")
    p.add_argument("--gain", choices=("constant", "paper", "discrete"), help="k1 adaptation (default: discrete)")
    p.add_argument("--velocity-law", choices=("bounded", "paper"), help="linear velocity law (default: bounded)")
    p.add_argument("--perception", choices=("ranges", "oracle"), help="obstacles from range beams or true circles")
    p.add_argument("--config", type=Path, help="controller params TOML ([robot], [controller], [runtime], [base], "
                                               "[security]) applied last")
    p.add_argument("--base", choices=BASES, help="base profile, both sides (default: the scenario's [base], else lcnav)")
    p.add_argument("--emulation", action="append", default=[], metavar="KEY=VALUE",
                   help="emulated base's behaviour / fault switch (plant_sim.bases.EmulationConfig), repeatable")
    p.add_argument("--rate", type=cliargs.rate_hz, default=100.0, metavar="HZ", help="control rate (default: 100)")
    p.add_argument("--time-limit", type=cliargs.positive, metavar="S", help="simulated seconds before 'timeout'")
    p.add_argument("--faults", metavar="SPEC", help="fault injection between controller and base (hil.faults; "
                   "e.g. 'drop:p=0.2;seed=3', 'forge:msg=GOAL,at=2,x=9,y=9,r=0.1'; see python -m hil.faults --help)")


def run_setup(args: argparse.Namespace):
    """(scenario, params) for the run options, with --config, --base and --emulation applied; raises
    ScenarioError / ConfigError / EmulationError for bad input."""
    scenario = load_source(args.scenario)
    params = controller_params(scenario, overrides(args))
    if args.config:
        params = load_params(args.config, params)
    if getattr(args, "base", None):
        params = params_from_tables(base=params, base_table={"profile": args.base})
    emu = scenario.emulation
    if getattr(args, "emulation", None):
        emu = emulation_from_table({**emulation_table(emu), **parse_assignments(args.emulation)}, "--emulation")
    scenario = dataclasses.replace(scenario, base=params.base, emulation=emu)
    return scenario, params


def overrides(args: argparse.Namespace) -> dict:
    o = {}
    if args.gain:
        o["gain"] = args.gain
    if args.velocity_law:
        o["velocity_law"] = args.velocity_law
    if args.perception:
        o["perception"] = args.perception
    return o


def write_outputs(out: Path, run, plots: bool = True) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    summary = run.summary()
    if run.faults is not None:
        summary["faults"] = {**run.faults, "acted_on_bad_ticks": run.acted_on_bad_ticks,
                             "base_obeyed_bad_ticks": run.base_obeyed_bad_ticks,
                             "zero_after_onset_s": run.zero_after_onset_s,
                             "safe_stop_share": round(sum(1 for r in run.records if r.mode.name == "SAFE_STOP")
                                                      / max(1, len(run.records)), 4)}
    (out / "trace.csv").write_text(trace_csv(run.rows), encoding="utf-8")
    from hil.replay import world_doc
    (out / "world.json").write_text(json.dumps(world_doc(run.scenario, run.params), indent=1) + "\n", encoding="utf-8")
    if run.interrupted:
        summary["interrupted"] = run.interrupted
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    if plots:
        from hil.plots import plot_run
        plot_run(out, run)
    return summary


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.closed_loop", description=__doc__.splitlines()[0])
    add_run_arguments(p)
    p.add_argument("--out", type=Path, default=None, help="output directory (default: out/closed_loop/NAME)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    cliargs.add_verbosity(p)
    args = p.parse_args(argv)
    cliargs.setup_logging(args)
    cliargs.check_out_dir(p, args.out)
    try:
        scenario, params = run_setup(args)
    except (ScenarioError, ConfigError, EmulationError) as e:
        log.error(f"error: {e}")
        return 2
    out = args.out or Path("out") / "closed_loop" / safe_name(scenario.name)
    cliargs.check_out_dir(p, out)
    if args.faults:
        from hil.faults import SpecError, parse_spec
        from can_db.bases import build_database
        from can_db.codec import Codec
        try:
            parse_spec(args.faults, Codec(build_database(params.base)))
        except SpecError as e:
            log.error(f"error: {e}")
            return 2
    interrupted = cliargs.Interrupted()
    interrupted.install()
    log.info(f"closed_loop: running {scenario.name} at {args.rate:g} Hz (SIGTERM or Ctrl-C stop it with its summary)")
    try:
        run = run_closed_loop(scenario, params, args.rate, args.time_limit, faults=args.faults, stop=interrupted)
    except ConfigError as e:   # e.g. the scenario's target outside the configured goal limits
        log.error(f"error: {e}")
        return 2
    if interrupted.is_set():
        run.interrupted = interrupted.signal_name
    try:
        s = write_outputs(out, run, plots=not args.no_plots)
    except OSError as e:    # the disk filled or failed during the run: said, with what was lost
        log.error(f"error: cannot write the outputs to {out}: {e.strerror or e} (the run's outcome was "
                  f"{run.outcome} at {run.time_s:.2f} s; what is in {out} may be incomplete)")
        return cliargs.EXIT_OUTPUT
    print(f"{scenario.name}: {s['outcome']} in {s['time_s']:.2f} s, min clearance {s['min_clearance_m']:.3f} m, "
          f"path {s['path_length_m']:.2f} m, {len(s['switches'])} switches -> {out}")
    if interrupted.is_set():
        print(f"{scenario.name}: interrupted by {interrupted.signal_name}: stopped early; the summary and trace hold "
              f"what ran -> {out}")
        return 128 + interrupted.signum
    return 0


if __name__ == "__main__":
    sys.exit(main())
