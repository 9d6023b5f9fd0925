"""python -m plant_sim: the simulated robot base as a CAN node (realtime or lockstep).

Publishes ENCODERS and RANGES, applies WHEEL_CMD, stops the wheels when no valid command came for
--cmd-timeout periods, ends the run at the goal (as the controller reports it), a collision or the
time limit, and writes truth.csv (ground truth per tick) and summary.json to --out.
Exit 0 when the run completed (any outcome), 2 on bad input, 3 when the bus cannot be used.
"""

from __future__ import annotations

import argparse
import logging
import json
import math
import signal
import sys
import threading
from pathlib import Path

import can
from can.cli import add_bus_arguments, create_bus_from_namespace

from can_db import cliargs
from can_db.bases import BASES, ProfileError, base_from_table
from can_db.bases import build_database
from can_db.codec import Codec
from can_db.link import BusLink
from can_db.process import request_realtime
from can_db.report import BusRecord, switch_table
from can_db.config import BusConfigError, base_table, load_bus_config
from can_db.secoc import SecurityError, make_authenticator
from plant_sim.bases import EmulationError, emulation_from_table, emulation_table, parse_assignments
from plant_sim.node import PlantNode
from plant_sim.runtime import run_lockstep, run_realtime
from plant_sim.scenario import ScenarioError, default_time_limit_s, load_scenario

TRUTH_COLUMNS = ("t_s", "x_m", "y_m", "theta_rad")


log = logging.getLogger("lcnav.plant")   #: what the tool says on stderr (-v/-q)


def summary(node: PlantNode, outcome: str, v_min: float) -> dict:
    sc = node.scenario
    recs = []
    for k in range(len(node.truth)):
        v = node.views.get(k & 0xFFFF)
        if v is not None and v.status is not None and v.telem is not None:
            recs.append(BusRecord.from_frames(k, v.status, v.telem))
    x, y = node.truth[-1][1:3] if node.truth else sc.start[:2]
    return {
        "scenario": sc.name, "outcome": outcome, "time_s": round(node.k * node.period_s, 6),
        "min_clearance_m": round(node.min_clearance_m, 6), "path_length_m": round(node.path_length_m, 6),
        "final_distance_m": round(math.hypot(x - sc.target[0], y - sc.target[1]), 6),
        "rate_hz": 1.0 / node.period_s, "cmd_timeouts": node.cmd_timeouts, "cmd_e2e_errors": node.cmd_e2e_errors,
        "malformed_frames": node.malformed, "switches_source": "bus (CTRL_STATUS/CTRL_TELEM)",
        "collision": node.contact.as_dict() if outcome == "collision" and node.contact is not None else None,
        "mover_gaps": node.mover_gaps(),
        "goal_frames_seen": len(node.goals_seen),
        "last_goal_seen": list(node.goals_seen[-1]) if node.goals_seen else None,
        "switches": switch_table(recs, v_min, node.period_s),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m plant_sim", description=__doc__.splitlines()[0],
                                epilog="Bus options not given come from python-can's configuration.")
    p.add_argument("scenario", help="scenario TOML file")
    add_bus_arguments(p)
    p.add_argument("--mode", choices=("realtime", "lockstep"), default="realtime")
    p.add_argument("--rate", type=cliargs.rate_hz, default=100.0, metavar="HZ", help="plant tick rate (default 100)")
    p.add_argument("--base", choices=BASES, help="the base to emulate (default: the scenario's [base], else lcnav)")
    p.add_argument("--config", type=Path, help="params TOML: its [base] and [security] tables apply here too")
    p.add_argument("--emulation", action="append", default=[], metavar="KEY=VALUE",
                   help="emulated base's behaviour / fault switch (see plant_sim.bases.EmulationConfig), repeatable")
    p.add_argument("--cmd-timeout", type=cliargs.positive_int, default=3, metavar="PERIODS",
                   help="lcnav: stop the wheels after this many periods without a valid command (default 3)")
    p.add_argument("--time-limit", type=cliargs.positive, metavar="S", help="simulated seconds before 'timeout'")
    p.add_argument("--v-max", type=cliargs.positive, default=0.4, help="for the default time limit only (m/s)")
    p.add_argument("--v-min", type=cliargs.positive, default=1e-3, help="V_min for the switch table (default 1e-3)")
    p.add_argument("--partner-timeout", type=cliargs.positive, default=5.0, metavar="S",
                   help="lockstep: end the run as controller_lost when it has not replied for S s of wall time")
    p.add_argument("--watchdog-ms", type=cliargs.non_negative, default=100.0, metavar="MS",
                   help="realtime: the base's loop watchdog (0: off); it fires when the loop stalls this long")
    p.add_argument("--rt", action="store_true", help="SCHED_FIFO and gc.freeze() (realtime; warns if not permitted)")
    p.add_argument("--priority", type=cliargs.priority, default=50,
                   help="SCHED_FIFO priority with --rt (default 50, the controller's: a slow controller tick "
                        "must not hold the simulated base's period)")
    p.add_argument("--out", type=Path, default=Path("out") / "plant", help="output directory")
    cliargs.add_verbosity(p)
    a = p.parse_args(argv)
    cliargs.setup_logging(a)
    cliargs.check_out_dir(p, a.out)
    try:
        sc = load_scenario(a.scenario)
        base, security = sc.base, None
        if a.config:
            base, security = load_bus_config(a.config)
        if a.base:
            base = base_from_table({**base_table(base), "profile": a.base})
        emu = sc.emulation
        if a.emulation:
            emu = emulation_from_table({**emulation_table(emu), **parse_assignments(a.emulation)}, "--emulation")
        auth = make_authenticator(security, "base")
    except (ScenarioError, BusConfigError, ProfileError, EmulationError, SecurityError) as e:
        log.error(f"error: {e}")
        return 2
    period = 1.0 / a.rate
    limit = a.time_limit if a.time_limit is not None else default_time_limit_s(sc, a.v_max)
    node = PlantNode(sc, period, Codec(build_database(base)), a.cmd_timeout, base=base, emulation=emu, auth=auth)

    def open_bus() -> can.BusABC:
        return create_bus_from_namespace(a, receive_own_messages=False)
    try:
        bus = open_bus()
    except (argparse.ArgumentError, can.CanError, OSError, ValueError) as e:
        log.error(f"error: cannot open the CAN bus: {e.__cause__ or e}")
        return 3
    link = BusLink(bus, open_bus)
    link.use_kernel_filters(node.listen_ids)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    if a.rt:
        request_realtime(priority=a.priority)
    print("READY", flush=True)
    outcome = "aborted"
    try:
        if a.mode == "realtime":
            outcome = run_realtime(link, node, int(round(limit * a.rate)), stop, a.watchdog_ms / 1000.0 or None)
        else:
            outcome = run_lockstep(link, node, int(round(limit * a.rate)), stop, a.partner_timeout)
    finally:
        link.shutdown()
        close_err = auth.close() if auth is not None else ""
        if close_err:
            log.error(f"error: {close_err}")
        a.out.mkdir(parents=True, exist_ok=True)
        with (a.out / "truth.csv").open("w", encoding="utf-8") as f:
            f.write(",".join(TRUTH_COLUMNS + tuple(f"mover{i}_{c}_m" for i in range(len(sc.world.movers))
                                                   for c in ("x", "y"))) + "\n")
            for row in node.truth:
                f.write(",".join(repr(v) for v in row) + "\n")
        s = summary(node, outcome, a.v_min)
        s["link"] = link.stats.as_dict()
        s["base"] = node.base.summary()
        if auth is not None and auth.store is not None:
            s["freshness"] = {"writes": auth.store.writes, "write_failures": auth.store.failures,
                              "refused_above_ceiling": auth.verifier.rejected_ceiling,
                              "error": close_err or auth.store.error}
        s["watchdog_fired"] = getattr(node, "watchdog_fired", 0)
        s["late_periods"], s["stalled_periods"] = node.late_periods, node.stalled_periods
        (a.out / "summary.json").write_text(json.dumps(s, indent=2) + "\n", encoding="utf-8")
    log.info(f"{sc.name}: {outcome} in {s['time_s']:.2f} s, min clearance {s['min_clearance_m']:.3f} m, "
             f"cmd timeouts {node.cmd_timeouts}, base {node.base.state_name() or node.base_cfg.profile}")
    if close_err or (auth is not None and auth.store is not None and auth.store.failures):
        log.error(f"error: the freshness state could not be kept ({close_err or auth.store.error or 'written later'}; "
                  f"{auth.store.failures} writes failed, {auth.verifier.rejected_ceiling} commands refused above "
                  f"the ceiling on disk): exit 4")
        return 4
    return 0


if __name__ == "__main__":
    sys.exit(main())
