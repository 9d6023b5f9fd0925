"""AgileX UGV protocol v2 (Scout / Tracer class), controller side.

Bring-up: CTRL_MODE_CONFIG(CAN command mode), repeated until SYSTEM_STATE.Control_Mode confirms
it; no MOTION_COMMAND goes out before that. Each tick: one MOTION_COMMAND with v and omega derived
from the *limited* wheel speeds (v = r (w_l + w_r) / 2, omega = r (w_r - w_l) / b), so the base,
which does its own kinematics, drives the same curvature the core's saturation preserved; at the
control rate (100 Hz) it is far inside the base's 500 ms command timeout. Odometry: ODOMETRY's
integer millimetres per side, turned into cumulative ticks of ``robot.ticks_per_rev`` per wheel
turn. Health: SYSTEM_STATE missing for ``heartbeat_timeout_s``, a vehicle state other than normal,
an error code with a fault bit of the model's error word (warnings excepted), or CAN command mode refused: blocking, reported
with the code. On exit: a zero motion command.
"""

from __future__ import annotations

import math

from can_db.bases import agilex as agx
from firmware_py.bases import (AXIS_BASE, SRC_BASE_ERROR, SRC_BASE_LOST, SRC_MODE_REFUSED, SRC_WAITING, BaseAdapter,
                               BaseFault, Feedback)

MODE_RETRY_S = 0.5
MODE_TRIES = 4


class AgilexAdapter(BaseAdapter):
    profile = "agilex"
    counter_bits = 32

    def __init__(self, cfg, robot, codec, period_s):
        self.model = agx.MODELS[cfg.model]
        self.feedback_period_s = self.model.odometry_period_s   #: ODOMETRY's cycle
        super().__init__(cfg, robot, codec, period_s)
        self.state_id = codec.frame_id("SYSTEM_STATE")
        self.odo_id = codec.frame_id("ODOMETRY")
        self.motion_id = codec.frame_id("MOTION_STATE")
        self.listen_ids = frozenset({self.state_id, self.odo_id, self.motion_id})
        self.feedback_ids = frozenset({self.odo_id})
        self.timeout_ticks = max(1, math.ceil(cfg.heartbeat_timeout_s / period_s))
        self.retry_ticks = max(1, math.ceil(MODE_RETRY_S / period_s))
        self.state: agx.AgxSystemState | None = None
        self.state_k = -1
        self.motion: agx.AgxMotionState | None = None
        self.mode_k: int | None = None
        self.mode_tries = 0
        self.ticks_per_mm = robot.ticks_per_rev / (2.0 * math.pi * robot.wheel_radius_m * 1000.0)
        self.mask = (1 << self.counter_bits) - 1
        self._seq = 0

    def receive(self, frame, msg, k):
        if isinstance(frame, agx.AgxSystemState):
            self.state, self.state_k = frame, k
        elif isinstance(frame, agx.AgxOdometry):
            self._samples.append(Feedback(round(frame.left_mm * self.ticks_per_mm) & self.mask,
                                          round(frame.right_mm * self.ticks_per_mm) & self.mask, k, self._seq,
                                          (msg,)))
            self._seq = (self._seq + 1) & 0x0F
        elif isinstance(frame, agx.AgxMotionState):
            self.motion = frame
        return 0

    def _mode_ok(self) -> bool:
        return self.state is not None and self.state.control_mode == agx.MODE_CAN_COMMAND

    def health(self, k):
        st = self.state
        if st is None:
            return BaseFault(SRC_WAITING, AXIS_BASE, text="no SYSTEM_STATE from the base yet")
        if k - self.state_k > self.timeout_ticks:
            return BaseFault(SRC_BASE_LOST, AXIS_BASE, st.error_code, st.control_mode,
                             f"no SYSTEM_STATE for {(k - self.state_k) * self.period_s:.2f} s")
        if st.vehicle_state != agx.VEHICLE_NORMAL or self.model.fault_bits(st.error_code):
            what = {agx.VEHICLE_ESTOP: "emergency stop", agx.VEHICLE_EXCEPTION: "system exception"}.get(
                st.vehicle_state, "normal" if st.vehicle_state == 0 else f"state {st.vehicle_state}")
            return BaseFault(SRC_BASE_ERROR, AXIS_BASE, st.error_code, st.control_mode,
                             f"base: {what}, error {self.model.error_names(st.error_code)} (0x{st.error_code:04X})")
        if not self._mode_ok():
            src = SRC_WAITING if self.mode_tries <= MODE_TRIES else SRC_MODE_REFUSED
            return BaseFault(src, AXIS_BASE, 0, st.control_mode,
                             f"base in control mode {st.control_mode}, not CAN command mode"
                             + ("" if src == SRC_WAITING else f" after {self.mode_tries} requests"))
        return None

    def command(self, left_rad_s, right_rad_s, k, seq):
        if not self._mode_ok():
            if self.state is not None and (self.mode_k is None or k - self.mode_k >= self.retry_ticks):
                self.mode_k = k
                self.mode_tries += 1
                return [self.codec.encode(agx.AgxCtrlModeConfig(agx.MODE_CAN_COMMAND))]
            return []
        self.mode_tries = 0
        r, b = self.robot.wheel_radius_m, self.robot.track_width_m
        v = 0.5 * r * (left_rad_s + right_rad_s)
        w = r * (right_rad_s - left_rad_s) / b
        clamp = 32.767
        return [self.codec.encode(agx.AgxMotionCommand(max(-clamp, min(clamp, v)), max(-clamp, min(clamp, w))),
                                  strict=False)]

    def stop_frames(self, k):
        return [self.codec.encode(agx.AgxMotionCommand(0.0, 0.0))]

    def lockout_frames(self, k):
        # standby: the base ignores MOTION_COMMAND until CTRL_MODE_CONFIG asks for CAN command mode again
        return self.stop_frames(k) + [self.codec.encode(agx.AgxCtrlModeConfig(agx.MODE_STANDBY))]

    def summary(self):
        d = super().summary()
        st = self.state
        d.update(control_mode=None if st is None else st.control_mode,
                 error_code=None if st is None else st.error_code,
                 error_names=None if st is None else self.model.error_names(st.error_code),
                 model=self.model.name)
        return d
