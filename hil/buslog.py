"""Read a bus log (candump .log, or any format can.LogReader knows) back into controller telemetry."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import can

from can_db.codec import Codec, CtrlPose, CtrlStatus, CtrlTelem, FrameError
from can_db.report import MODE_NAMES


@dataclass
class BusTrace:
    t: list[float] = field(default_factory=list)        #: CTRL_STATUS receive time, s from the first frame
    tick: list[int] = field(default_factory=list)       #: controller tick k (CTRL_STATUS.Tick, unwrapped)
    mode: list[str] = field(default_factory=list)
    V: list[float] = field(default_factory=list)
    k1: list[float] = field(default_factory=list)
    x: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)
    frames: int = 0
    undecodable: int = 0
    by_id: dict[int, int] = field(default_factory=dict)
    first_ts: float | None = None
    last_ts: float | None = None


def read_bus_log(path: Path) -> BusTrace:
    codec = Codec(strict=False)
    bt = BusTrace()
    pending: CtrlStatus | None = None
    t_status = 0.0
    wraps, last16 = 0, -1
    for msg in can.LogReader(str(path)):
        bt.frames += 1
        bt.by_id[msg.arbitration_id] = bt.by_id.get(msg.arbitration_id, 0) + 1
        if bt.first_ts is None:
            bt.first_ts = msg.timestamp
        bt.last_ts = msg.timestamp
        try:
            f = codec.decode(msg)
        except FrameError:
            bt.undecodable += 1
            continue
        if isinstance(f, CtrlStatus):
            pending, t_status = f, msg.timestamp - bt.first_ts
        elif isinstance(f, CtrlTelem) and pending is not None:
            if pending.tick < last16:
                wraps += 1
            last16 = pending.tick
            bt.t.append(t_status)
            bt.tick.append(wraps * 65536 + pending.tick)
            bt.mode.append(MODE_NAMES[pending.mode] if pending.mode < len(MODE_NAMES) else "?")
            bt.V.append(0.5 * f.theta_tilde ** 2)
            bt.k1.append(f.k1)
        elif isinstance(f, CtrlPose):
            bt.x.append(f.x_m)
            bt.y.append(f.y_m)
    return bt
