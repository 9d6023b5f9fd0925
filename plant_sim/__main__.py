"""python -m plant_sim: the simulated robot base as a CAN node (realtime or lockstep).

Publishes ENCODERS and RANGES, applies WHEEL_CMD, stops the wheels when no valid command came for
--cmd-timeout periods, ends the run at the goal (as the controller reports it), a collision or the
time limit, and writes truth.csv (ground truth per tick) and summary.json to --out.
Exit 0 when the run completed (any outcome), 2 on bad input, 3 when the bus cannot be used.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
from pathlib import Path

import can
from can.cli import add_bus_arguments, create_bus_from_namespace

from can_db.codec import Codec
from can_db.link import BusLink
from can_db.report import BusRecord, switch_table
from plant_sim.node import PlantNode
from plant_sim.runtime import run_lockstep, run_realtime
from plant_sim.scenario import ScenarioError, default_time_limit_s, load_scenario

TRUTH_COLUMNS = ("t_s", "x_m", "y_m", "theta_rad")


def summary(node: PlantNode, outcome: str, v_min: float) -> dict:
    sc = node.scenario
    recs = []
    for k in range(len(node.truth)):
        v = node.views.get(k & 0xFFFF)
        if v is not None and v.status is not None and v.telem is not None:
            recs.append(BusRecord.from_frames(k, v.status, v.telem))
    x, y = node.truth[-1][1:3] if node.truth else sc.start[:2]
    return {
        "scenario": sc.name, "outcome": outcome, "time_s": round(node.k * node.period_s, 6)
        if outcome != "reached" else round((len(node.truth) - 1) * node.period_s, 6),
        "min_clearance_m": round(node.min_clearance_m, 6), "path_length_m": round(node.path_length_m, 6),
        "final_distance_m": round(math.hypot(x - sc.target[0], y - sc.target[1]), 6),
        "rate_hz": 1.0 / node.period_s, "cmd_timeouts": node.cmd_timeouts, "cmd_e2e_errors": node.cmd_e2e_errors,
        "malformed_frames": node.malformed, "switches_source": "bus (CTRL_STATUS/CTRL_TELEM)",
        "switches": switch_table(recs, v_min, node.period_s),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m plant_sim", description=__doc__.splitlines()[0],
                                epilog="Bus options not given come from python-can's configuration.")
    p.add_argument("scenario", help="scenario TOML file")
    add_bus_arguments(p)
    p.add_argument("--mode", choices=("realtime", "lockstep"), default="realtime")
    p.add_argument("--rate", type=float, default=100.0, metavar="HZ", help="plant tick rate (default 100)")
    p.add_argument("--cmd-timeout", type=int, default=3, metavar="PERIODS",
                   help="stop the wheels after this many periods without a valid command (default 3)")
    p.add_argument("--time-limit", type=float, metavar="S", help="simulated seconds before 'timeout'")
    p.add_argument("--v-max", type=float, default=0.4, help="for the default time limit only (m/s)")
    p.add_argument("--v-min", type=float, default=1e-3, help="V_min for the switch table (default 1e-3)")
    p.add_argument("--out", type=Path, default=Path("out") / "plant", help="output directory")
    a = p.parse_args(argv)
    if not (0.0 < a.rate <= 10000.0) or a.cmd_timeout < 1:
        p.error("--rate must be in (0, 10000], --cmd-timeout >= 1")
    try:
        sc = load_scenario(a.scenario)
    except ScenarioError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    period = 1.0 / a.rate
    limit = a.time_limit if a.time_limit is not None else default_time_limit_s(sc, a.v_max)
    node = PlantNode(sc, period, Codec(), a.cmd_timeout)
    def open_bus() -> can.BusABC:
        return create_bus_from_namespace(a, receive_own_messages=False)
    try:
        bus = open_bus()
    except (argparse.ArgumentError, can.CanError, OSError, ValueError) as e:
        print(f"error: cannot open the CAN bus: {e.__cause__ or e}", file=sys.stderr)
        return 3
    link = BusLink(bus, open_bus)
    link.use_kernel_filters(node.listen_ids)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print("READY", flush=True)
    rc = 0
    outcome = "aborted"
    try:
        run = run_realtime if a.mode == "realtime" else run_lockstep
        outcome = run(link, node, int(round(limit * a.rate)), stop)
    finally:
        link.shutdown()
        a.out.mkdir(parents=True, exist_ok=True)
        with (a.out / "truth.csv").open("w", encoding="utf-8") as f:
            f.write(",".join(TRUTH_COLUMNS) + "\n")
            for row in node.truth:
                f.write(",".join(repr(v) for v in row) + "\n")
        s = summary(node, outcome, a.v_min)
        s["link"] = link.stats.as_dict()
        (a.out / "summary.json").write_text(json.dumps(s, indent=2) + "\n", encoding="utf-8")
    print(f"{sc.name}: {outcome} in {s['time_s']:.2f} s, min clearance {s['min_clearance_m']:.3f} m, "
          f"cmd timeouts {node.cmd_timeouts}", file=sys.stderr)
    return rc


if __name__ == "__main__":
    sys.exit(main())
