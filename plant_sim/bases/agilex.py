"""An emulated AgileX base (UGV protocol v2, Scout / Tracer class), on the plant's wheels.

It starts in standby (remote-control mode) and ignores MOTION_COMMAND until CTRL_MODE_CONFIG asks
for CAN command mode (SYSTEM_STATE.Control_Mode then says 1); it does its own kinematics (v, omega
-> wheel speeds with its true track width), stops when no motion command came for 500 ms, and
publishes SYSTEM_STATE, MOTION_STATE and ODOMETRY (integer millimetres per side) on the cycles of
its model (``[base] model``: Scout 2.0's SYSTEM_STATE every 100 ms, Tracer's every 20 ms), and
reads its error word as that model does (a fault bit stops it, a warning does not). Fault switches: an error code from a time on (the base then stops, as it does for a
fault), the system state lost, command mode refused, a wheel that turns against its command.
"""

from __future__ import annotations

import math

from can_db.bases import agilex as agx
from plant_sim.bases import BaseEmulation, Cycle


def _int32(x: int) -> int:
    """The odometer as an int32 register: it wraps after 2^31 mm (2147 km)."""
    return ((x + (1 << 31)) % (1 << 32)) - (1 << 31)


class AgilexEmulation(BaseEmulation):
    profile = "agilex"

    def __init__(self, cfg, emu, robot, codec, period_s):
        super().__init__(cfg, emu, robot, codec, period_s)
        self.listen_ids = frozenset(codec.frame_id(n) for n in ("MOTION_COMMAND", "CTRL_MODE_CONFIG", "STATE_RESET"))
        # the Scout and Tracer manuals give CTRL_MODE_CONFIG and STATE_RESET as one byte (421#01);
        # ugv_sdk sends all eight: both are read (a motion command needs its eight bytes)
        self.reads = {codec.frame_id("CTRL_MODE_CONFIG"): 1, codec.frame_id("STATE_RESET"): 1}
        self.mode = agx.MODE_STANDBY
        self.cmd: tuple[float, float] | None = None
        self.cmd_t = -math.inf
        o = emu.clock_offset_s
        self.model = m = agx.MODELS[cfg.model]
        self.state_cycle = Cycle(m.system_state_period_s, o)
        self.motion_cycle = Cycle(m.motion_state_period_s, o + 0.0004)
        self.odo_cycle = Cycle(m.odometry_period_s, o + 0.0008)
        self.count = 0
        self.mode_requests = 0
        self.ignored = 0            #: motion commands outside CAN command mode
        self._timed_out = False
        self._error = 0
        self.cmd_msg = None

    def _error_now(self, t: float) -> int:
        e = self.emu
        return e.error_code if e.error_code_at_s >= 0 and t + 1e-9 >= e.error_code_at_s else 0

    def receive(self, frame, msg, t):
        if isinstance(frame, agx.AgxCtrlModeConfig):
            self.mode_requests += 1
            if frame.mode == agx.MODE_CAN_COMMAND and not self.emu.mode_refused:
                self.mode = agx.MODE_CAN_COMMAND
            elif frame.mode == agx.MODE_STANDBY:
                self.mode = agx.MODE_STANDBY
        elif isinstance(frame, agx.AgxMotionCommand):
            if self.mode != agx.MODE_CAN_COMMAND:
                self.ignored += 1
                return
            if math.isfinite(frame.linear_m_s) and math.isfinite(frame.angular_rad_s):
                self.cmd, self.cmd_t, self.cmd_msg = (frame.linear_m_s, frame.angular_rad_s), t, msg

    def setpoints(self, t):
        if self.model.fault_bits(self._error_now(t)):
            return 0.0, 0.0     # a fault: the base stops by itself
        if self.cmd is None or t - self.cmd_t > agx.COMMAND_TIMEOUT_S + 1e-9:
            if self.cmd is not None and not self._timed_out:
                self.cmd_timeouts += 1
                self._timed_out = True
            return 0.0, 0.0
        self._timed_out = False
        v, w = self.cmd
        r, b = self.robot.wheel_radius_m, self.robot.track_width_m
        l, rr = (v - 0.5 * b * w) / r, (v + 0.5 * b * w) / r
        if self.emu.wheel_backwards == "left":
            l = -l
        elif self.emu.wheel_backwards == "right":
            rr = -rr
        return l, rr

    def publish(self, t, wheel_angles_rad, wheel_speeds_rad_s):
        out = []
        e = self.emu
        r, b = self.robot.wheel_radius_m, self.robot.track_width_m
        if self.state_cycle.due(t) and (e.heartbeat_lost_at_s < 0 or t < e.heartbeat_lost_at_s - 1e-9):
            err = self._error_now(t)
            self.count = (self.count + 1) & 0xFF
            out.append(self.codec.encode(agx.AgxSystemState(agx.VEHICLE_NORMAL if not self.model.fault_bits(err)
                                                            else agx.VEHICLE_EXCEPTION, self.mode, 25.2, err,
                                                            self.count)))
        feedback = e.feedback_lost_at_s < 0 or t < e.feedback_lost_at_s - 1e-9
        if self.motion_cycle.due(t) and feedback:
            wl, wr = wheel_speeds_rad_s
            v, w = 0.5 * r * (wl + wr), r * (wr - wl) / b
            clamp = 32.767
            out.append(self.codec.encode(agx.AgxMotionState(max(-clamp, min(clamp, v)), max(-clamp, min(clamp, w))),
                                         strict=False))
        if self.odo_cycle.due(t) and feedback:
            to_mm = r * 1000.0
            out.append(self.codec.encode(agx.AgxOdometry(_int32(round(wheel_angles_rad[0] * to_mm)),
                                                         _int32(round(wheel_angles_rad[1] * to_mm)))))
        return out

    def applied_msgs(self):
        return [self.cmd_msg] if self.cmd is not None and not self._timed_out and self.cmd_msg is not None else []

    def state_name(self):
        return {0: "standby", 1: "CAN command mode"}.get(self.mode, str(self.mode))

    def summary(self):
        d = super().summary()
        d.update(model=self.model.name, mode=self.mode, mode_requests=self.mode_requests, ignored_commands=self.ignored)
        return d
