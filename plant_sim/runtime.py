"""The simulated base's I/O shell: the loops around ``PlantNode`` on a python-can bus.

realtime: every period the base applies the latest valid command (received during the period),
integrates the physics, then publishes the new inputs; the heartbeat goes out through
``send_periodic`` (the kernel's BCM on SocketCAN) and is updated with ``modify_data``. ENCODERS and
RANGES are sent from the loop itself, not from BCM tasks: each instance must carry a new E2E
alive counter and CRC, and a BCM task would repeat the last one whenever the loop is late, which a
receiver rightly rejects as stale.
lockstep: per tick the inputs and SYNC(k), then wait for the controller's WHEEL_CMD and
CTRL_STATUS of tick k (SYNC is re-sent if they do not come), then one physics period.
"""

from __future__ import annotations

import threading
import time

import can

from plant_sim.node import STATE_ENDED, PlantNode


def _drain(bus: can.BusABC, node: PlantNode) -> None:
    while True:
        m = bus.recv(timeout=0.0)
        if m is None:
            return
        node.receive(m)


def _end(bus: can.BusABC, node: PlantNode, task) -> None:
    node.state = STATE_ENDED
    msg = node.heartbeat()
    for _ in range(3):
        try:
            bus.send(msg, timeout=0.05)
        except can.CanError:
            pass
    if task is not None:
        try:
            task.stop()
        except can.CanError:
            pass


def _start_heartbeat(bus: can.BusABC, node: PlantNode):
    period = (node.codec.message("BASE_STATUS").cycle_time or 100) / 1000.0
    try:
        return bus.send_periodic(node.heartbeat(), period)
    except (can.CanError, NotImplementedError):
        return None


def run_realtime(bus: can.BusABC, node: PlantNode, n_max: int, stop: threading.Event) -> str:
    task = _start_heartbeat(bus, node)
    last_hb = None
    outcome = "timeout"
    try:
        for f in node.frames():
            bus.send(f)
        nxt = time.monotonic() + node.period_s
        while not stop.is_set():
            _drain(bus, node)
            if node.goal_reached():
                outcome = "reached"
                break
            if node.k >= n_max:
                break
            if node.advance():
                outcome = "collision"
                break
            for f in node.frames():
                bus.send(f)
            hb = node.heartbeat()
            if task is not None and hasattr(task, "modify_data") and bytes(hb.data[:3]) != last_hb:
                task.modify_data(hb)
                last_hb = bytes(hb.data[:3])
            now = time.monotonic()
            if nxt > now:
                time.sleep(nxt - now)
                nxt += node.period_s
            else:
                nxt += node.period_s * (int((now - nxt) / node.period_s) + 1)
    finally:
        _end(bus, node, task)
    return outcome


def run_lockstep(bus: can.BusABC, node: PlantNode, n_max: int, stop: threading.Event,
                 reply_timeout_s: float = 30.0, resend_s: float = 0.5) -> str:
    task = _start_heartbeat(bus, node)
    outcome = "timeout"
    try:
        while not stop.is_set():
            k = node.k
            for f in node.frames():
                bus.send(f)
            bus.send(node.sync())
            t_sent = t0 = time.monotonic()
            while not node.has_reply(k) and not stop.is_set():
                m = bus.recv(timeout=0.05)
                if m is not None:
                    node.receive(m)
                    continue
                now = time.monotonic()
                if now - t0 > reply_timeout_s:
                    break   # the controller is gone: the command timeout stops the wheels
                if now - t_sent > resend_s:
                    bus.send(node.sync())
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
        _end(bus, node, task)
    return outcome
