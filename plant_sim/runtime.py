"""The simulated base's I/O shell: the loops around ``PlantNode`` on a guarded bus (``can_db.link``).

realtime: every period the base applies what its emulation decided from the commands received
during the period, integrates the physics, then publishes the frames due (the emulated device's
feedback and status on its own cycles, the range scan). Every frame, the heartbeat included, is
sent by the loop itself: each instance must carry a fresh E2E counter, and a heartbeat sent by a
timer (the kernel's BCM) would go on saying RUNNING while the loop that runs the physics is frozen.
A watchdog thread (``LoopWatchdog``) watches the loop: when it has not completed a period for
``watchdog_s``, it stops the base following its last command and says so on the bus (lcnav:
BASE_STATUS WATCHDOG), even though the loop itself is stuck.
lockstep: per tick the frames due and SYNC(k), then wait for the controller's reply of tick k
(SYNC is re-sent if it does not come; a controller silent for ``partner_timeout_s`` of wall time
ends the run as "controller_lost"), then one physics period.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Callable

from can_db.link import BusLink
from plant_sim.node import PlantNode


class LoopWatchdog:
    """Fires once when ``progress()`` has not been called for ``timeout_s`` (clock injectable)."""

    def __init__(self, timeout_s: float, on_fire: Callable[[], None], clock: Callable[[], float] = time.monotonic):
        self.timeout_s, self.on_fire, self.clock = timeout_s, on_fire, clock
        self.last = clock()
        self.fired = 0
        self._armed = True

    def progress(self) -> None:
        self.last = self.clock()
        self._armed = True

    def check(self) -> bool:
        """True when it fired now (once per stall)."""
        if self._armed and self.clock() - self.last > self.timeout_s:
            self._armed = False
            self.fired += 1
            self.on_fire()
            return True
        return False

    def run(self, stop: threading.Event, poll_s: float) -> threading.Thread:
        def loop() -> None:
            while not stop.wait(poll_s):
                self.check()
        th = threading.Thread(target=loop, name="base-watchdog", daemon=True)
        th.start()
        return th


def _publish(link: BusLink, node: PlantNode) -> None:
    for f in node.frames():
        link.send(f, timeout=0.01)   # the simulated world waits for its bus; no deadline of a real device here
    if node.auth is not None:
        node.auth.checkpoint()   # the freshness references, outside the step


def _end(link: BusLink, node: PlantNode, lockstep: bool) -> None:
    for m in node.end_frames(lockstep) * 3:
        link.send(m, timeout=0.05)


def run_realtime(link: BusLink, node: PlantNode, n_max: int, stop: threading.Event,
                 watchdog_s: float | None = None, catch_up: int = 50) -> str:
    outcome = "timeout"
    receive = node.receive
    wd_stop = threading.Event()
    wd = None
    if watchdog_s:
        def fire() -> None:
            hb = getattr(node.base, "watchdog", None)
            if hb is not None:
                hb()
                link.send(node.base.heartbeat(node.t), timeout=0.01)   # type: ignore[attr-defined]
        wd = LoopWatchdog(watchdog_s, fire)
        wd.run(wd_stop, min(0.01, watchdog_s / 4))
    try:
        _publish(link, node)
        t0 = time.monotonic()
        T = node.period_s
        while not stop.is_set():
            link.drain(receive)
            if node.goal_reached():
                outcome = node.outcome_at_goal()
                break
            # the wheels of a real base keep turning while this process waits for a CPU: the physics
            # catches up with every period that passed (at most ``catch_up`` at once; beyond that the
            # simulated time falls behind the wall clock, counted in ``node.stalled_periods``)
            n = math.floor((time.monotonic() - t0) / T + 1e-6) - node.stalled_periods - node.k
            if n > catch_up:
                node.stalled_periods += n - catch_up
                n = catch_up
            hit = False
            for _ in range(n):
                if node.k >= n_max:
                    break
                if node.advance():
                    hit = True
                    break
            if hit:
                outcome = "collision"
                break
            if node.k >= n_max:
                break
            if n > 0:
                node.late_periods += n - 1
                _publish(link, node)
                if wd is not None:
                    wd.progress()
            nxt = t0 + (node.k + node.stalled_periods + 1) * T
            now = time.monotonic()
            if nxt > now:
                time.sleep(nxt - now)
        else:
            outcome = "aborted"    # told to stop (SIGTERM, SIGINT) before the run's end
    finally:
        wd_stop.set()
        _end(link, node, lockstep=False)
    node.watchdog_fired = wd.fired if wd is not None else 0   # type: ignore[attr-defined]
    return outcome


def run_lockstep(link: BusLink, node: PlantNode, n_max: int, stop: threading.Event,
                 partner_timeout_s: float = 5.0, resend_s: float = 0.25) -> str:
    outcome = "timeout"
    try:
        while not stop.is_set():
            k = node.k
            _publish(link, node)
            link.send(node.sync())
            t_sent = t0 = time.monotonic()
            while not node.has_reply(k) and not stop.is_set():
                m = link.recv(timeout=0.02)
                if m is not None:
                    node.receive(m)
                    continue
                now = time.monotonic()
                if now - t0 > partner_timeout_s:
                    break   # the controller is gone
                if now - t_sent > resend_s:
                    link.send(node.sync())
                    t_sent = now
            if stop.is_set():
                outcome = "aborted"
                break
            if not node.has_reply(k):
                outcome = "controller_lost"
                break
            if node.goal_reached():
                outcome = node.outcome_at_goal()
                break
            if k >= n_max:
                break
            if node.advance():
                outcome = "collision"
                break
    finally:
        _end(link, node, lockstep=True)
    return outcome
