"""The controller's CAN node logic: frames in -> sampled inputs -> one core step -> frames out.

No clock and no bus here: ``receive`` takes frames as they arrive, ``tick`` runs one period. The
realtime and lockstep loops (``runtime.py``) and the in-process closed loop (``hil.loop``) all drive
this same object, so every value that crosses the bus goes through the same DBC codec whether or
not a bus is in between.

Safety reactions (defined, never a crash): a frame that does not decode (unknown ID, wrong DLC,
bad payload) is counted and ignored; a protected frame that fails its E2E check (CRC, repeated or
skipped counter) is rejected and puts the controller in SAFE_STOP for that tick; encoder or range
data older than the configured number of periods keeps it in SAFE_STOP until fresh valid data
returns. SAFE_STOP commands zero wheel speed and sets the fault bits in CTRL_STATUS.
"""

from __future__ import annotations

import dataclasses
import math

import can

from can_db.codec import (ENCODER_BITS, MAX_BEAMS, NO_ECHO_RAW_M, RANGE_FRAMES, Codec, CtrlPose, CtrlStatus,
                          CtrlTelem, Encoders, FrameError, Goal, RangePart, WheelCmd)
from can_db.e2e import E2EStatus
from firmware_py.frozen import frozen
from firmware_py.geometry import Circle, Pose
from firmware_py.params import ConfigError, Params
from firmware_py.step import ZERO, Inputs, StepResult, Target, initial_state, step
from firmware_py.telemetry import Event, Mode

FAULT_ENC_STALE, FAULT_RANGE_STALE, FAULT_ENC_E2E, FAULT_RANGE_E2E, FAULT_GOAL, FAULT_MALFORMED, FAULT_OVERRUN, \
    FAULT_NONFINITE = (1 << i for i in range(8))

RECORD_COLUMNS = ("tick", "mode", "V", "k1", "v_m_s", "omega_rad_s", "w_left_rad_s", "w_right_rad_s", "theta_tilde",
                  "active", "events", "saturated", "x_odom_m", "y_odom_m", "V_bs", "guarantee_void", "fault_bits")


@frozen
class Record:
    """The controller's own record of one tick (full precision; what SIL merges into trace.csv)."""

    tick: int
    mode: Mode
    V: float
    k1: float
    v_m_s: float
    omega_rad_s: float
    w_left_rad_s: float
    w_right_rad_s: float
    theta_tilde: float
    active_obstacle: int
    events: Event
    saturated: bool
    x_m: float
    y_m: float
    V_bs: float
    guarantee_void: bool
    fault_bits: int

    def csv(self) -> str:
        return ",".join((str(self.tick), self.mode.name, repr(self.V), repr(self.k1), repr(self.v_m_s),
                         repr(self.omega_rad_s), repr(self.w_left_rad_s), repr(self.w_right_rad_s),
                         repr(self.theta_tilde), str(self.active_obstacle), str(int(self.events)),
                         str(int(self.saturated)), repr(self.x_m), repr(self.y_m), repr(self.V_bs),
                         str(int(self.guarantee_void)), str(self.fault_bits)))

    @classmethod
    def parse(cls, line: str) -> "Record":
        f = line.rstrip("\n").split(",")
        return cls(int(f[0]), Mode[f[1]], float(f[2]), float(f[3]), float(f[4]), float(f[5]), float(f[6]),
                   float(f[7]), float(f[8]), int(f[9]), Event(int(f[10])), f[11] == "1", float(f[12]), float(f[13]),
                   float(f[14]), f[15] == "1", int(f[16]))


def bus_params(params: Params) -> Params:
    """The parameters as the controller must use them behind the DBC: 24-bit encoder counters, and
    a check that the beams, ranges and wheel speeds fit the frames."""
    r = params.robot
    if len(r.sensor_poses) > MAX_BEAMS:
        raise ConfigError(f"robot.sensor_poses: the DBC carries at most {MAX_BEAMS} beams, got {len(r.sensor_poses)}")
    if r.beam_max_range_m >= NO_ECHO_RAW_M:
        raise ConfigError(f"robot.beam_max_range_m: the RANGES frames carry < {NO_ECHO_RAW_M} m, got {r.beam_max_range_m}")
    if r.max_wheel_speed_rad_s > 32.767:
        raise ConfigError(f"robot.max_wheel_speed_rad_s: WHEEL_CMD carries at most 32.767 rad/s, got {r.max_wheel_speed_rad_s}")
    if params.controller.perception != "ranges":
        raise ConfigError("controller.perception: only 'ranges' works over CAN (the oracle has no frame)")
    return dataclasses.replace(params, robot=dataclasses.replace(r, encoder_counter_bits=ENCODER_BITS))


def _clamp(v: float, lo: float, hi: float) -> float:
    """Into the signal's [min, max]; NaN -> 0, so a telemetry frame never carries garbage."""
    if v != v:
        return 0.0
    return lo if v < lo else (hi if v > hi else v)


class ControllerNode:
    """Codec + core. ``receive(msg)`` as frames arrive; ``tick()`` once per period -> frames to send."""

    def __init__(self, params: Params, period_s: float, *, start: Pose = Pose(0.0, 0.0, 0.0),
                 target: Target | None = None, codec: Codec | None = None, oracle: tuple[Circle, ...] = (),
                 keep_record: bool = True, telemetry: bool = True):
        """``telemetry=False`` leaves out CTRL_TELEM/CTRL_POSE (display-only frames no node acts on):
        for the in-process loop, where nobody would decode them. CTRL_STATUS is always sent."""
        if oracle:
            self.params = dataclasses.replace(params, robot=dataclasses.replace(params.robot,
                                                                                encoder_counter_bits=ENCODER_BITS))
        else:
            self.params = bus_params(params)
        self.period_s = period_s
        self.codec = codec or Codec(e2e_max_delta=params.runtime.e2e_max_delta)
        self.state = initial_state(self.params, start, target)
        self.oracle = oracle
        self.k = 0
        self.n_beams = len(self.params.robot.sensor_poses)
        self._enc: Encoders | None = None
        self._enc_tick = -1
        self._parts: dict[int, RangePart] = {}
        self._scan_index = -1
        self._scan: tuple[float, ...] | None = None
        self._scan_new = False
        self._scan_tick = -1
        self._scan_used = 0
        self._goal: Target | None = None
        self._pending_faults = 0
        self.malformed = 0
        self.e2e_errors = 0
        self.goals_rejected = 0
        self.overruns = 0
        self.last: StepResult | None = None
        self.records: list[Record] = [] if keep_record else None  # type: ignore[assignment]
        self.telemetry = telemetry
        self._status_events = 0   # accumulated between CTRL_STATUS frames (status_every > 1)
        self._status_faults = 0
        self._input_ids = {self.codec.frame_id(n) for n in ("ENCODERS", "GOAL", "RANGES_0", "RANGES_1",
                                                            "RANGES_2", "RANGES_3")}
        self._known_ids = {m.frame_id for m in self.codec.db.messages}
        #: every frame the controller process needs (inputs, SYNC, the base's heartbeat): its bus filter
        self.listen_ids = frozenset(self._input_ids | {self.codec.frame_id("SYNC"), self.codec.frame_id("BASE_STATUS")})

    # -- inputs ---------------------------------------------------------------------------------
    def receive(self, msg: can.Message) -> None:
        if msg.arbitration_id not in self._input_ids and not msg.is_extended_id:
            if msg.arbitration_id not in self._known_ids:
                self.malformed += 1
                self._pending_faults |= FAULT_MALFORMED
            return   # our own frames, the base's heartbeat, SYNC (handled by the loop): no decoding
        try:
            frame = self.codec.decode(msg)
        except FrameError:
            self.malformed += 1
            self._pending_faults |= FAULT_MALFORMED
            return
        if not isinstance(frame, (Encoders, RangePart, Goal)):
            return   # our own frames, the base's heartbeat, SYNC (handled by the loop)
        status = self.codec.check(msg)
        if status not in (E2EStatus.OK, E2EStatus.INITIAL):
            self.e2e_errors += 1
            self._pending_faults |= (FAULT_ENC_E2E if isinstance(frame, Encoders)
                                     else FAULT_RANGE_E2E if isinstance(frame, RangePart) else FAULT_GOAL)
            if isinstance(frame, RangePart):
                self._parts.clear()   # this scan is incomplete now
            return
        if isinstance(frame, Encoders):
            self._enc, self._enc_tick = frame, self.k
        elif isinstance(frame, RangePart):
            if frame.scan_index != self._scan_index:
                self._parts.clear()
                self._scan_index = frame.scan_index
            self._parts[frame.index] = frame
            if len(self._parts) == RANGE_FRAMES:
                beams = tuple(b for i in range(RANGE_FRAMES) for b in self._parts[i].beams)
                self._scan = beams[:self.n_beams]
                self._scan_new, self._scan_tick, self._scan_used = True, self.k, frame.scan_index
                self._parts.clear()
        else:
            if (all(math.isfinite(v) for v in (frame.x_m, frame.y_m, frame.radius_m)) and frame.radius_m > 0.0):
                self._goal = Target(frame.x_m, frame.y_m, frame.radius_m)
            else:
                self.goals_rejected += 1
                self._pending_faults |= FAULT_GOAL

    # -- one period -----------------------------------------------------------------------------
    def tick(self, overrun: bool = False) -> list[can.Message]:
        rt = self.params.runtime
        faults = self._pending_faults | (FAULT_OVERRUN if overrun else 0)
        self._pending_faults = 0
        if self._enc is None or self.k - self._enc_tick > rt.stale_encoder_periods:
            faults |= FAULT_ENC_STALE
        if self.params.controller.perception == "ranges" and (
                self._scan is None or self.k - self._scan_tick > rt.stale_range_periods):
            faults |= FAULT_RANGE_STALE
        fault = bool(faults & (FAULT_ENC_STALE | FAULT_RANGE_STALE | FAULT_ENC_E2E | FAULT_RANGE_E2E))
        enc = self._enc or Encoders(0, 0)
        ranges = self._scan if self._scan_new else None
        self._scan_new = False
        res = step(self.params, self.state, Inputs(enc.ticks_left, enc.ticks_right, ranges, self.oracle,
                                                   self._goal, fault), self.period_s)
        self._goal = None
        if not (math.isfinite(res.command.left_rad_s) and math.isfinite(res.command.right_rad_s)):
            # never put a NaN/inf on the bus (it would not encode, and the loop would die): stop the
            # wheels and say so; the state keeps what the core returned, so the fault persists
            # until the core produces finite commands again
            res = dataclasses.replace(res, command=ZERO)
            faults |= FAULT_NONFINITE
        self.state, self.last = res.state, res
        t = res.telemetry
        if overrun:
            self.overruns += 1
        if self.records is not None:
            self.records.append(Record(self.k, t.mode, t.V, t.k1, t.v_m_s, t.omega_rad_s, res.command.left_rad_s,
                                       res.command.right_rad_s, t.theta_tilde, t.active_obstacle, t.events,
                                       t.saturated, t.x_m, t.y_m, t.V_bs, t.guarantee_void, faults))
        tick16 = self.k & 0xFFFF
        out = [self.codec.encode(WheelCmd(res.command.left_rad_s, res.command.right_rad_s, tick16, enc.counter))]
        if self.k % rt.status_every == 0:
            # events and faults of skipped ticks are OR-ed into the next status sent, never lost
            self._status_events |= int(t.events)
            self._status_faults |= faults
            out.append(self.codec.encode(CtrlStatus(
                int(t.mode), int(t.phase), t.a, int(t.saturated), self._status_events & 0xF, int(t.guarantee_void),
                self._status_faults, 255 if t.active_obstacle < 0 else t.active_obstacle % 255,
                min(self.overruns, 4095), self._scan_used, tick16), strict=False))
            self._status_events = self._status_faults = 0
        else:
            self._status_events |= int(t.events)
            self._status_faults |= faults
        if self.telemetry and self.k % rt.telemetry_every == 0:
            out.append(self.codec.encode(CtrlTelem(_clamp(t.theta_tilde, -3.1416, 3.1416), _clamp(t.k1, 0.0, 1310.7),
                                                   _clamp(t.V_bs, 0.0, 5.0)), strict=False))
            out.append(self.codec.encode(CtrlPose(_clamp(t.x_m, -524.287, 524.287), _clamp(t.y_m, -524.287, 524.287),
                                                  _clamp(t.theta_rad, -3.1416, 3.1416), min(t.n_obstacles, 255)),
                                         strict=False))
        self.k += 1
        return out

    def zero_command(self) -> can.Message:
        """A zero WHEEL_CMD (sent on shutdown so the base stops at once, not after its timeout)."""
        enc = self._enc or Encoders(0, 0)
        return self.codec.encode(WheelCmd(0.0, 0.0, self.k & 0xFFFF, enc.counter))
