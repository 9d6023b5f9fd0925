"""The simulated base's CAN node logic: physics state -> frames, frames -> wheel commands.

No clock and no bus here (``plant_sim.runtime`` has the loops). Behaves like a real base: it
publishes ENCODERS every tick and a RANGES scan at the DBC's cycle time, applies WHEEL_CMD frames
that pass their E2E check, and stops the wheels when no valid command arrived for
``cmd_timeout_periods`` periods. It also keeps the ground truth and what the controller said about
itself (CTRL_STATUS / CTRL_TELEM from the bus), to end the run and write the summary.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import can

from can_db.codec import (BaseStatus, Codec, CtrlStatus, CtrlTelem, Encoders, FrameError, Sync, WheelCmd,
                          split_scan)
from can_db.e2e import E2EStatus
from plant_sim.physics import Plant
from plant_sim.scenario import Scenario

GOAL_REACHED_MODE = 4
STATE_RUNNING, STATE_CMD_TIMEOUT, STATE_COLLISION, STATE_ENDED = range(4)


@dataclass
class BusView:
    """What the controller reported on the bus at one tick (quantised by the frames)."""

    tick: int
    status: CtrlStatus | None = None
    telem: CtrlTelem | None = None


@dataclass
class PlantNode:
    scenario: Scenario
    period_s: float
    codec: Codec = field(default_factory=Codec)
    cmd_timeout_periods: int = 3
    keep_views: bool = True   #: decode CTRL_TELEM for the bus-side summary (the in-process loop needs none)

    def __post_init__(self) -> None:
        self.plant = Plant(self.scenario.robot, self.scenario.world, *self.scenario.start)
        cycle_ms = self.codec.message("RANGES_0").cycle_time or 0
        self.range_every = max(1, round(cycle_ms / 1000.0 / self.period_s)) if cycle_ms else 1
        hb_ms = self.codec.message("BASE_STATUS").cycle_time or 100
        self.heartbeat_every = max(1, round(hb_ms / 1000.0 / self.period_s))
        self.k = 0
        self.cmd: tuple[float, float] | None = None
        self.cmd_tick = -1
        self.cmd_tick16 = -1        #: the Tick field of the last valid WHEEL_CMD
        self.cmd_timeouts = 0
        self.cmd_e2e_errors = 0
        self.malformed = 0
        self.state = STATE_RUNNING
        self.truth: list[tuple[float, float, float, float]] = []
        self.views: dict[int, BusView] = {}
        self.last_status: CtrlStatus | None = None
        self.path_length_m = 0.0
        self.min_clearance_m = self.plant.clearance()
        self._timed_out = False
        names = ("WHEEL_CMD", "CTRL_STATUS") + (("CTRL_TELEM",) if self.keep_views else ())
        self._wanted = frozenset(self.codec.frame_id(n) for n in names)
        #: the frames the base process consumes: its bus filter
        self.listen_ids = self._wanted

    # -- out ------------------------------------------------------------------------------------
    def frames(self) -> list[can.Message]:
        """The inputs of tick k: ENCODERS, and a RANGES scan on the range sensor's cycle. Records the truth."""
        s = self.plant.state
        self.truth.append((self.k * self.period_s, s.x, s.y, s.theta))
        el, er = self.plant.encoders()
        out = [self.codec.encode(Encoders(el, er), strict=False)]   # counters are masked to 24 bits
        if self.k % self.range_every == 0:   # encode_range maps every value into the signal's span
            out += [self.codec.encode(p, strict=False) for p in split_scan(self.plant.ranges(), self.k // self.range_every)]
        return out

    def sync(self) -> can.Message:
        return self.codec.encode(Sync(self.k))

    def heartbeat_due(self) -> bool:
        """BASE_STATUS goes out every ``heartbeat_every`` ticks (its DBC cycle), from the loop."""
        return self.k % self.heartbeat_every == 0

    def heartbeat(self) -> can.Message:
        return self.codec.encode(BaseStatus(self.state, min(self.cmd_timeouts, 65535),
                                            min(self.cmd_e2e_errors, 65535), self.k & 0xFFFFFF))

    # -- in -------------------------------------------------------------------------------------
    def receive(self, msg: can.Message) -> None:
        fid = msg.arbitration_id
        if fid not in self._wanted:
            return   # CTRL_POSE, our own frames: nothing the base acts on
        try:
            frame = self.codec.decode(msg)
        except FrameError:
            self.malformed += 1
            return
        if isinstance(frame, WheelCmd):
            if self.codec.check(msg) in (E2EStatus.OK, E2EStatus.INITIAL):
                self.cmd, self.cmd_tick = (frame.left_rad_s, frame.right_rad_s), self.k
                self.cmd_tick16 = frame.tick
            else:
                self.cmd_e2e_errors += 1
        elif isinstance(frame, CtrlStatus):
            self.last_status = frame
            self._view(frame.tick).status = frame
        elif isinstance(frame, CtrlTelem):
            # CTRL_TELEM follows CTRL_STATUS of the same tick
            if self.last_status is not None:
                self._view(self.last_status.tick).telem = frame

    def _view(self, tick16: int) -> BusView:
        v = self.views.get(tick16)
        if v is None:
            v = self.views[tick16] = BusView(tick16)
        return v

    def has_reply(self, k: int) -> bool:
        """Lockstep: have the command and the status of tick k arrived?"""
        st = self.last_status
        return (self.cmd_tick == self.k and self.cmd_tick16 == (k & 0xFFFF)
                and st is not None and st.tick == (k & 0xFFFF))

    def goal_reached(self) -> bool:
        return self.last_status is not None and self.last_status.mode == GOAL_REACHED_MODE

    # -- physics --------------------------------------------------------------------------------
    def advance(self) -> bool:
        """Apply the command (or stop on timeout) for one period; True when the robot collided."""
        if self.cmd is None or self.k - self.cmd_tick > self.cmd_timeout_periods:
            if not self._timed_out and self.cmd is not None:
                self.cmd_timeouts += 1
            self._timed_out = self.cmd is not None or self._timed_out
            self.plant.command(0.0, 0.0)
            if self.cmd is not None:
                self.state = STATE_CMD_TIMEOUT
        else:
            self._timed_out = False
            self.state = STATE_RUNNING
            self.plant.command(*self.cmd)
        s = self.plant.state
        px, py = s.x, s.y
        self.plant.advance(self.period_s)
        self.path_length_m += math.hypot(self.plant.state.x - px, self.plant.state.y - py)
        clr = self.plant.clearance()
        self.min_clearance_m = min(self.min_clearance_m, clr)
        self.k += 1
        if clr < 0.0:
            self.state = STATE_COLLISION
            return True
        return False
