"""python -m hil.probe: a light stimulus node for timing tests: replays sensor frames at their DBC cycle times.

Plays an ideal base: sends ENCODERS every period with counters that follow the latest WHEEL_CMD
exactly (so the controller's plausibility checks see a base that obeys), a
RANGES scan (no echo on every beam) on the RANGES cycle and BASE_STATUS every 100 ms, with proper
E2E counters, from an absolute-deadline loop; no physics. Lighter than the plant, so the measured latency is the
controller's, not the simulator's.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import threading
import time

import can
from can.cli import add_bus_arguments, create_bus_from_namespace

from can_db import cliargs
from can_db.codec import BaseStatus, Codec, Encoders, FrameError, split_scan
from firmware_py.runtime import request_realtime


log = logging.getLogger("lcnav.probe")   #: what the tool says on stderr (-v/-q)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.probe", description=__doc__.splitlines()[0])
    add_bus_arguments(p)
    p.add_argument("--rate", type=cliargs.rate_hz, default=100.0, metavar="HZ", help="ENCODERS rate (default 100)")
    p.add_argument("--duration", type=cliargs.positive, default=10.0, metavar="S")
    p.add_argument("--ticks-per-rev", type=cliargs.positive_int, default=4096,
                   help="encoder ticks per wheel turn of the ideal base it plays (default 4096, the controller's)")
    p.add_argument("--rt", action="store_true", help="SCHED_FIFO and gc.freeze()")
    p.add_argument("--priority", type=cliargs.priority, default=50, help="SCHED_FIFO priority with --rt")
    cliargs.add_verbosity(p)
    a = p.parse_args(argv)
    cliargs.setup_logging(a)
    if not 1 <= a.priority <= 99:
        p.error(f"--priority: must be in 1..99, got {a.priority}")
    codec = Codec()
    try:
        bus = create_bus_from_namespace(a, receive_own_messages=False)
    except (argparse.ArgumentError, can.CanError, OSError) as e:
        log.error(f"error: cannot open the CAN bus: {e.__cause__ or e}")
        return 3
    if a.rt:
        request_realtime(priority=a.priority)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    period = 1.0 / a.rate
    range_every = max(1, round((codec.message("RANGES_0").cycle_time or 20) / 1000.0 / period))
    hb_every = max(1, round((codec.message("BASE_STATUS").cycle_time or 100) / 1000.0 / period))
    n = int(round(a.duration * a.rate))
    cmd_id = codec.frame_id("WHEEL_CMD")
    per_rad = a.ticks_per_rev / (2.0 * math.pi)
    angle = [0.0, 0.0]          # an ideal base: the wheels turn exactly as commanded
    cmd = (0.0, 0.0)
    print("READY", flush=True)
    nxt = time.monotonic()
    k = 0
    try:
        while k < n and not stop.is_set():
            while True:   # the latest command (the probe's own frames and the others come back too)
                try:
                    m = bus.recv(0.0)
                except can.CanError:
                    break
                if m is None:
                    break
                if m.arbitration_id == cmd_id and len(m.data) == 8:
                    try:
                        f = codec.decode(m)
                        cmd = (f.left_rad_s, f.right_rad_s)
                    except FrameError:
                        pass
            angle = [angle[0] + cmd[0] * period, angle[1] + cmd[1] * period]
            msgs = [codec.encode(Encoders(math.floor(angle[0] * per_rad) % (1 << 32),
                                          math.floor(angle[1] * per_rad) % (1 << 32)), strict=False)]
            if k % range_every == 0:
                msgs += [codec.encode(f) for f in split_scan((math.inf,) * 16, k // range_every)]
            if k % hb_every == 0:   # the base's heartbeat: without it the controller waits for a base
                msgs.append(codec.encode(BaseStatus(0, tick=k & 0xFFFF)))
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
