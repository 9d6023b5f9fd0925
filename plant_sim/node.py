"""The simulated robot's CAN node logic: physics + range sensor + the emulated base's protocol.

No clock and no bus here (``plant_sim.runtime`` has the loops). The base's protocol (commands in,
feedback and status out, its state machine) is the emulation's (``plant_sim.bases``); this node
adds what every simulated robot has: the range sensor (RANGES frames at their cycle time), the
physics, the ground truth, and the simulation harness (SYNC in lockstep, what the controller said
about itself from CTRL_STATUS / CTRL_TELEM, to end the run and write the summary).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import can

from can_db.bases import BaseConfig, build_database
from can_db.codec import Codec, CtrlStatus, CtrlTelem, FrameError, Sync, split_scan
from can_db.e2e import ACCEPTED
from plant_sim.bases import EmulationConfig, make_emulation
from plant_sim.physics import Plant
from plant_sim.scenario import Scenario

GOAL_REACHED_MODE = 4
#: SYNC.Tick that tells a lockstep controller the run is over (firmware_py.runtime.SYNC_END)
SYNC_END = 0xFFFFFFFF
# kept for callers of the lcnav base's states
from can_db.bases.lcnav import STATE_CMD_TIMEOUT, STATE_COLLISION, STATE_ENDED, STATE_RUNNING  # noqa: E402,F401


#: how far beyond R_T the true pose may be when the controller says reached: its odometry's error
#: at the end of a run (the in-process fault campaign judges at R_T + 2 cm; real time adds timing)
REACH_TOL_M = 0.05


@dataclass
class BusView:
    """What the controller reported on the bus at one tick (quantised by the frames)."""

    tick: int
    status: CtrlStatus | None = None
    telem: CtrlTelem | None = None


class PlantNode:
    def __init__(self, scenario: Scenario, period_s: float, codec: Codec | None = None, cmd_timeout_periods: int = 3,
                 keep_views: bool = True, base: BaseConfig | None = None, emulation: EmulationConfig | None = None,
                 auth=None):
        """``keep_views``: decode CTRL_TELEM for the bus-side summary (the in-process loop needs none).
        ``base`` / ``emulation``: default the scenario's [base] / [emulation] tables."""
        self.scenario = scenario
        self.period_s = period_s
        self.base_cfg = base if base is not None else scenario.base
        self.codec = codec or Codec(build_database(self.base_cfg))
        self.cmd_timeout_periods = cmd_timeout_periods
        self.keep_views = keep_views
        self.plant = Plant(scenario.robot, scenario.world, *scenario.start)
        self.base = make_emulation(self.base_cfg, emulation if emulation is not None else scenario.emulation,
                                   scenario.robot, self.codec, period_s, auth)
        self.auth = auth   #: the key material (the shell persists its freshness state), or None
        if hasattr(self.base, "cmd_timeout_periods"):
            self.base.cmd_timeout_periods = cmd_timeout_periods
        cycle_ms = self.codec.message("RANGES_0").cycle_time or 0
        self.range_every = max(1, round(cycle_ms / 1000.0 / self.period_s)) if cycle_ms else 1
        self.k = 0
        self._scan_slot = -1
        self.late_periods = 0         #: realtime: periods integrated late (the loop caught up with the wall clock)
        self.stalled_periods = 0      #: realtime: periods lost beyond the catch-up limit (simulated time fell behind)
        self.malformed = 0
        self.rejected_status = 0      #: CTRL_STATUS frames failing E2E (ignored)
        self.truth: list[tuple[float, float, float, float]] = []
        self.views: dict[int, BusView] = {}
        self.last_status: CtrlStatus | None = None
        self.status_k = -1            #: plant tick at which the last CTRL_STATUS arrived
        self.path_length_m = 0.0
        self.min_clearance_m = self.plant.clearance()
        self.collided = False
        #: what the robot touched, when, and who was moving (``physics.Contact``), or None
        self.contact = None
        self._status_id = self.codec.frame_id("CTRL_STATUS")
        self._telem_id = self.codec.frame_id("CTRL_TELEM")
        self._goal_id = self.codec.frame_id("GOAL")
        self._base_ids = self.base.listen_ids
        self._wanted = frozenset(self._base_ids | {self._status_id, self._goal_id}
                                 | ({self._telem_id} if keep_views else set()))
        #: GOAL frames seen on the bus (t_s, x_m, y_m, R_T m): another goal than the scenario's was sent
        self.goals_seen: list[tuple[float, float, float, float]] = []
        self._known = {m.frame_id for m in self.codec.db.messages}
        #: the frames the base process consumes: its bus filter
        self.listen_ids = self._wanted

    @property
    def t(self) -> float:
        return self.k * self.period_s

    # -- out ------------------------------------------------------------------------------------
    def frames(self) -> list[can.Message]:
        """The frames of tick k: the base's (on its own cycles) and a RANGES scan on the sensor's cycle.
        Records the ground truth."""
        self.truth.append(self._truth_row())
        s = self.plant.state
        out = self.base.publish(self.t, (s.angle_left, s.angle_right), (s.w_left, s.w_right))
        slot = self.k // self.range_every
        if slot > self._scan_slot:   # a scan per sensor cycle (also when a late loop skipped its tick)
            self._scan_slot = slot   # encode_range maps every value into the signal's span
            out += [self.codec.encode(p, strict=False) for p in split_scan(self.plant.ranges(), slot)]
        return out

    def _truth_row(self) -> tuple[float, ...]:
        """(t, x, y, theta) of the robot, then (x, y) of each mover at the same instant."""
        s = self.plant.state
        row: tuple[float, ...] = (self.k * self.period_s, s.x, s.y, s.theta)
        for mx, my, _ in self.plant.world.movers_at(s.t):
            row += (mx, my)
        return row

    def sync(self) -> can.Message:
        return self.codec.encode(Sync(self.k))

    def end_frames(self, lockstep: bool = False) -> list[can.Message]:
        """When the run ends: the base's (lcnav: BASE_STATUS ENDED), and in lockstep SYNC(end)."""
        return self.base.end(self.t) + ([self.codec.encode(Sync(SYNC_END))] if lockstep else [])

    # -- in -------------------------------------------------------------------------------------
    def receive(self, msg: can.Message) -> None:
        fid = msg.arbitration_id
        if fid not in self._wanted or msg.is_extended_id:
            if msg.is_extended_id or fid not in self._known:
                self.malformed += 1
            return   # frames nobody here acts on (CTRL_POSE, our own): ignored
        need = self.base.reads.get(fid)
        if need is not None:
            dev = self.codec.as_device_reads(msg, need)
            if dev is None:
                self.malformed += 1      # too short for what the device reads: it ignores it
                return
            if dev is not msg:
                self.base.padded += 1
                msg = dev
        try:
            frame = self.codec.decode(msg)
        except FrameError:
            self.malformed += 1
            return
        if fid in self._base_ids:
            self.base.receive(frame, msg, self.t)
        elif isinstance(frame, CtrlStatus):
            if self.codec.check(msg) not in ACCEPTED:
                self.rejected_status += 1
                return
            self.last_status, self.status_k = frame, self.k
            if self.keep_views:
                self._view(frame.tick).status = frame
        elif fid == self._goal_id:
            g = frame
            self.goals_seen.append((self.t, g.x_m, g.y_m, g.radius_m))  # type: ignore[attr-defined]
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
        """Lockstep: have the command and the status of tick k arrived (this tick)?"""
        st = self.last_status
        return (st is not None and st.tick == (k & 0xFFFF) and self.status_k == self.k
                and self.base.reply_seen(k))

    def goal_reached(self) -> bool:
        """The controller says it reached its goal (the run ends): ``outcome_at_goal`` judges where."""
        return self.last_status is not None and self.last_status.mode == GOAL_REACHED_MODE

    def outcome_at_goal(self) -> str:
        """"reached" when the true pose is at the scenario's target (within R_T + REACH_TOL_M), else
        "off_target": the controller stopped at a goal that is not the scenario's (a GOAL from
        another sender, a forged one) or believes it is somewhere it is not."""
        s = self.plant.state
        tx, ty, tr = self.scenario.target
        return "reached" if math.hypot(s.x - tx, s.y - ty) <= tr + REACH_TOL_M else "off_target"

    # -- physics --------------------------------------------------------------------------------
    def advance(self) -> bool:
        """Apply what the base decided for one period; True when the robot collided."""
        self.plant.command(*self.base.setpoints(self.t))
        s = self.plant.state
        px, py = s.x, s.y
        self.plant.advance(self.period_s)
        self.path_length_m += math.hypot(self.plant.state.x - px, self.plant.state.y - py)
        clr = self.plant.clearance()
        self.min_clearance_m = min(self.min_clearance_m, clr, self.plant.min_mover_clearance_m)
        self.k += 1
        if clr < 0.0 or self.plant.mover_contact is not None:
            self.collided = True
            self.contact = self.plant.contact()
            # the contact pose ends the truth, so a trace alone shows the contact
            self.truth.append(self._truth_row())
            return True
        return False

    # -- what the summary reports ---------------------------------------------------------------
    def mover_gaps(self) -> list[dict]:
        """Each mover's nominal speed (its walk's, or |v|), radius, and the closest it came to the robot (m)."""
        out = []
        for m, g in zip(self.scenario.world.movers, self.plant.mover_min_gaps):
            out.append({"speed_m_s": round(m.speed if m.waypoints else math.hypot(m.vx, m.vy), 6),
                        "radius_m": m.radius, "closest_gap_m": round(g, 6) if math.isfinite(g) else None})
        return out

    @property
    def cmd_timeouts(self) -> int:
        return self.base.cmd_timeouts

    @property
    def cmd_e2e_errors(self) -> int:
        return self.base.rejected
