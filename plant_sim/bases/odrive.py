"""Two emulated ODrive axes (CANSimple 0.6 as its description gives it), on the plant's wheels.

Per axis: IDLE after power-up; Set_Axis_State(CLOSED_LOOP_CONTROL) enters closed loop after a
short delay, only without an active error (with one it stays IDLE); Clear_Errors clears them;
Set_Controller_Mode sets the modes; in closed-loop velocity control the velocity set-point follows
Set_Input_Vel directly (PASSTHROUGH) or at ``vel_ramp_rate_rev_s2`` (VEL_RAMP). The watchdog (fed
by the commands it implements; a real axis's by any frame addressed to it) expires after ``watchdog_timeout_s``: error
WATCHDOG_TIMER_EXPIRED and IDLE. Heartbeat every 100 ms and Get_Encoder_Estimates every 10 ms on
the device's own cycle. Pos_Estimate is a float32 of the axis's position (motor turns), so with
``pos_offset_rev`` far from zero it is as coarse as a real one there.

Fault switches (``EmulationConfig``): an axis error at a time, a lost heartbeat, closed loop
refused, a wheel that turns against its command (motor phases swapped while the encoder reports
the true motion; a real ODrive usually ends that with SPINOUT_DETECTED).
"""

from __future__ import annotations

import math
import struct

from can_db.bases import odrive as od
from plant_sim.bases import BaseEmulation, Cycle

ENTER_CLOSED_LOOP_S = 0.02


def f32(x: float) -> float:
    """x as the float32 on the bus (round to nearest)."""
    return struct.unpack("<f", struct.pack("<f", x))[0]


class EmuAxis:
    def __init__(self, name: str, sign_cfg: int, backwards: bool, hb_offset_s: float, enc_offset_s: float):
        self.name = name
        self.sign_cfg = sign_cfg
        self.sign_drive = -sign_cfg if backwards else sign_cfg   #: motor turns -> wheel direction, really
        self.state = od.AXIS_STATE_IDLE
        self.error = 0
        self.control_mode = 3          # POSITION_CONTROL: the device's default until set
        self.input_mode = od.INPUT_MODE_PASSTHROUGH
        self.input_vel = 0.0           # motor turns/s
        self.vel_setpoint = 0.0
        self.closed_loop_at: float | None = None
        self.fed_at = -math.inf        # watchdog
        self.hb = Cycle(0.1, hb_offset_s)
        self.enc = Cycle(0.01, enc_offset_s)
        self.requests = 0
        self.vel_msg = None            #: the Set_Input_Vel frame it follows (audit)


class ODriveEmulation(BaseEmulation):
    profile = "odrive"

    def __init__(self, cfg, emu, robot, codec, period_s):
        super().__init__(cfg, emu, robot, codec, period_s)
        o = emu.clock_offset_s
        self.axes = {
            "Left": EmuAxis("Left", cfg.left_sign, emu.wheel_backwards == "left", o, o + 0.0003),
            "Right": EmuAxis("Right", cfg.right_sign, emu.wheel_backwards == "right", o + 0.0005, o + 0.0008)}
        self.ids = {}
        for n in od.AXES:
            for cmd in ("Set_Axis_State", "Set_Controller_Mode", "Set_Input_Vel", "Clear_Errors"):
                self.ids[codec.frame_id(f"{n}_{cmd}")] = n
        self.listen_ids = frozenset(self.ids)
        # ODrive's published CANSimple firmware checks no length: each command reads its signals'
        # bytes from the frame's buffer (Set_Axis_State with DLC 4 or 8, Clear_Errors with DLC 0 or 1
        # or as a remote frame, as ODrive's DBC, its examples and ros_odrive send them)
        self.reads = {fid: 0 for fid in self.ids}
        self.node_of = {codec.frame_id(f"{n}_Heartbeat") >> 5: n for n in od.AXES}
        self.fault_fired = False
        self.watchdog_trips = 0
        self._t = 0.0

    def receive(self, frame, msg, t):
        ax = self.axes.get(getattr(frame, "axis", ""))
        if ax is None:
            return
        ax.fed_at = t            # every command it takes feeds its watchdog (a real axis: any frame to it)
        if isinstance(frame, od.OdSetAxisState):
            ax.requests += 1
            if frame.requested_state == od.AXIS_STATE_CLOSED_LOOP:
                if ax.error == 0 and not self.emu.mode_refused and ax.state != od.AXIS_STATE_CLOSED_LOOP:
                    ax.closed_loop_at = t + ENTER_CLOSED_LOOP_S
            elif frame.requested_state == od.AXIS_STATE_IDLE:
                ax.state, ax.closed_loop_at, ax.vel_setpoint = od.AXIS_STATE_IDLE, None, 0.0
        elif isinstance(frame, od.OdClearErrors):
            ax.error = 0
        elif isinstance(frame, od.OdSetControllerMode):
            ax.control_mode, ax.input_mode = frame.control_mode, frame.input_mode
        elif isinstance(frame, od.OdSetInputVel):
            if math.isfinite(frame.vel_rev_s):
                ax.input_vel, ax.vel_msg = frame.vel_rev_s, msg

    def _advance(self, t: float) -> None:
        dt = max(0.0, t - self._t)
        self._t = t
        emu = self.emu
        if emu.axis_error_at_s >= 0 and t + 1e-9 >= emu.axis_error_at_s and not self.fault_fired:
            ax = self.axes[emu.fault_axis.capitalize()]
            ax.error |= emu.axis_error_code
            ax.state, ax.closed_loop_at = od.AXIS_STATE_IDLE, None
            self.fault_fired = True
        for ax in self.axes.values():
            if ax.closed_loop_at is not None and t + 1e-9 >= ax.closed_loop_at:
                ax.closed_loop_at = None
                if ax.error == 0:
                    ax.state = od.AXIS_STATE_CLOSED_LOOP
                    ax.vel_setpoint = 0.0
            if ax.state == od.AXIS_STATE_CLOSED_LOOP:
                if emu.watchdog_timeout_s > 0 and t - ax.fed_at > emu.watchdog_timeout_s + 1e-9:
                    ax.error |= od.ERROR_WATCHDOG_TIMER_EXPIRED
                    ax.state = od.AXIS_STATE_IDLE
                    self.watchdog_trips += 1
                elif ax.control_mode == od.CONTROL_MODE_VELOCITY:
                    if ax.input_mode == od.INPUT_MODE_VEL_RAMP:
                        step = emu.vel_ramp_rate_rev_s2 * dt
                        ax.vel_setpoint += max(-step, min(step, ax.input_vel - ax.vel_setpoint))
                    else:
                        ax.vel_setpoint = ax.input_vel
            if ax.state != od.AXIS_STATE_CLOSED_LOOP:
                ax.vel_setpoint = 0.0

    def setpoints(self, t):
        self._advance(t)
        g = self.cfg.gear_ratio
        out = []
        for n in od.AXES:
            ax = self.axes[n]
            out.append(ax.sign_drive * ax.vel_setpoint * 2.0 * math.pi / g
                       if ax.state == od.AXIS_STATE_CLOSED_LOOP and ax.control_mode == od.CONTROL_MODE_VELOCITY else 0.0)
        return out[0], out[1]

    def publish(self, t, wheel_angles_rad, wheel_speeds_rad_s):
        self._advance(t)
        g, emu = self.cfg.gear_ratio, self.emu
        out = []
        feedback = emu.feedback_lost_at_s < 0 or t < emu.feedback_lost_at_s - 1e-9
        for i, n in enumerate(od.AXES):
            ax = self.axes[n]
            if ax.enc.due(t) and feedback:
                # the encoder reports the wheel's true motion in the configured convention
                pos = emu.pos_offset_rev + ax.sign_cfg * g * wheel_angles_rad[i] / (2.0 * math.pi)
                vel = ax.sign_cfg * g * wheel_speeds_rad_s[i] / (2.0 * math.pi)
                out.append(self.codec.encode(od.OdEncoderEstimates(n, f32(pos), f32(vel))))
        for n in od.AXES:
            ax = self.axes[n]
            lost = emu.heartbeat_lost_at_s >= 0 and t + 1e-9 >= emu.heartbeat_lost_at_s and \
                n == emu.fault_axis.capitalize()
            if ax.hb.due(t) and not lost:
                out.append(self.codec.encode(od.OdHeartbeat(n, ax.error, ax.state)))
        return out

    def applied_msgs(self):
        return [a.vel_msg for a in self.axes.values()
                if a.state == od.AXIS_STATE_CLOSED_LOOP and a.vel_msg is not None and a.input_vel != 0.0]

    def state_name(self):
        return ", ".join(f"{n}: {od.STATE_NAMES.get(a.state, a.state)}"
                         + (f" ({od.error_names(a.error)})" if a.error else "") for n, a in self.axes.items())

    def summary(self):
        d = super().summary()
        d.update(watchdog_trips=self.watchdog_trips,
                 axes={n: {"state": a.state, "error": a.error, "error_names": od.error_names(a.error),
                           "requests": a.requests} for n, a in self.axes.items()})
        return d
