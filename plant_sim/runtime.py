"""The simulated base's I/O shell: the loops around ``PlantNode`` on a guarded bus (``can_db.link``).

realtime: every period the base applies the latest valid command (received during the period),
integrates the physics, then publishes the new inputs and, on its cycle, the heartbeat. Every
frame, the heartbeat included, is sent by the loop itself: each instance must carry a new E2E
alive counter, and a heartbeat sent by a timer (the kernel's BCM) would go on saying RUNNING while
the loop that runs the physics is frozen. BASE_STATUS.Tick is the loop's own counter, so a
receiver sees a stalled base as a heartbeat that stops or a Tick that stops advancing.
lockstep: per tick the inputs and SYNC(k), then wait for the controller's WHEEL_CMD and
CTRL_STATUS of tick k (SYNC is re-sent if they do not come), then one physics period.
"""

from __future__ import annotations

import threading
import time

from can_db.link import BusLink
from plant_sim.node import STATE_ENDED, PlantNode


def _publish(link: BusLink, node: PlantNode) -> None:
    for f in node.frames():
        link.send(f)
    if node.heartbeat_due():
        link.send(node.heartbeat())


def _end(link: BusLink, node: PlantNode) -> None:
    node.state = STATE_ENDED
    msg = node.heartbeat()
    for _ in range(3):
        link.send(msg, timeout=0.05)


def run_realtime(link: BusLink, node: PlantNode, n_max: int, stop: threading.Event) -> str:
    outcome = "timeout"
    receive = node.receive
    try:
        _publish(link, node)
        nxt = time.monotonic() + node.period_s
        while not stop.is_set():
            link.drain(receive)
            if node.goal_reached():
                outcome = "reached"
                break
            if node.k >= n_max:
                break
            if node.advance():
                outcome = "collision"
                break
            _publish(link, node)
            now = time.monotonic()
            if nxt > now:
                time.sleep(nxt - now)
                nxt += node.period_s
            else:
                nxt += node.period_s * (int((now - nxt) / node.period_s) + 1)
    finally:
        _end(link, node)
    return outcome


def run_lockstep(link: BusLink, node: PlantNode, n_max: int, stop: threading.Event,
                 reply_timeout_s: float = 30.0, resend_s: float = 0.5) -> str:
    outcome = "timeout"
    try:
        while not stop.is_set():
            k = node.k
            _publish(link, node)
            link.send(node.sync())
            t_sent = t0 = time.monotonic()
            while not node.has_reply(k) and not stop.is_set():
                m = link.recv(timeout=0.05)
                if m is not None:
                    node.receive(m)
                    continue
                now = time.monotonic()
                if now - t0 > reply_timeout_s:
                    break   # the controller is gone: the command timeout stops the wheels
                if now - t_sent > resend_s:
                    link.send(node.sync())
                    t_sent = now
            if node.goal_reached():
                outcome = "reached"
                break
            if k >= n_max:
                break
            if not node.has_reply(k) and node.k - node.cmd_tick > 10 * node.cmd_timeout_periods:
                outcome = "controller_lost"
                break
            if node.advance():
                outcome = "collision"
                break
    finally:
        _end(link, node)
    return outcome
