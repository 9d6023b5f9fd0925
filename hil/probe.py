"""python -m hil.probe: a light stimulus node for timing tests: replays sensor frames at their DBC cycle times.

Sends ENCODERS every period (counters advancing as if both wheels turned at a constant speed) and a
RANGES scan (no echo on every beam) on the RANGES cycle, with proper E2E counters, from an
absolute-deadline loop; no physics. Lighter than the plant, so the measured latency is the
controller's, not the simulator's.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import time

import can
from can.cli import add_bus_arguments, create_bus_from_namespace

from can_db import cliargs
from can_db.codec import Codec, Encoders, split_scan
from firmware_py.runtime import request_realtime


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.probe", description=__doc__.splitlines()[0])
    add_bus_arguments(p)
    p.add_argument("--rate", type=cliargs.rate_hz, default=100.0, metavar="HZ", help="ENCODERS rate (default 100)")
    p.add_argument("--duration", type=cliargs.positive, default=10.0, metavar="S")
    p.add_argument("--ticks-per-period", type=cliargs.non_negative_int, default=20, help="encoder increment per period")
    p.add_argument("--rt", action="store_true", help="SCHED_FIFO and gc.freeze()")
    p.add_argument("--priority", type=cliargs.priority, default=50, help="SCHED_FIFO priority with --rt")
    a = p.parse_args(argv)
    if not 1 <= a.priority <= 99:
        p.error(f"--priority: must be in 1..99, got {a.priority}")
    codec = Codec()
    try:
        bus = create_bus_from_namespace(a, receive_own_messages=False)
    except (argparse.ArgumentError, can.CanError, OSError) as e:
        print(f"error: cannot open the CAN bus: {e.__cause__ or e}", file=sys.stderr)
        return 3
    if a.rt:
        request_realtime(priority=a.priority)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    period = 1.0 / a.rate
    range_every = max(1, round((codec.message("RANGES_0").cycle_time or 20) / 1000.0 / period))
    n = int(round(a.duration * a.rate))
    print("READY", flush=True)
    nxt = time.monotonic()
    k = 0
    try:
        while k < n and not stop.is_set():
            ticks = k * a.ticks_per_period
            msgs = [codec.encode(Encoders(ticks, ticks))]
            if k % range_every == 0:
                msgs += [codec.encode(f) for f in split_scan((math.inf,) * 16, k // range_every)]
            for m in msgs:
                try:
                    bus.send(m, timeout=0.01)
                except can.CanError:
                    pass
            k += 1
            nxt += period
            now = time.monotonic()
            if nxt > now:
                time.sleep(nxt - now)
            else:
                nxt = now
    finally:
        bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
