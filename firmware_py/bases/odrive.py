"""Two ODrive axes over CANSimple, controller side.

Bring-up, per axis: Clear_Errors, Set_Controller_Mode (velocity control, passthrough input: the
controller limits acceleration itself), then
Set_Axis_State(CLOSED_LOOP_CONTROL); the wheels are commanded only once both heartbeats show
CLOSED_LOOP_CONTROL with no error. Each tick: Set_Input_Vel per axis, wheel speed [rad/s] ->
motor turns/s through ``gear_ratio`` and the side's ``*_sign``. A missing heartbeat, an axis
error or a state that is not closed loop is a blocking fault (SAFE_STOP) reported with the axis,
its Axis_Error and Axis_State. With ``rearm = "watchdog"`` an axis whose only error is its
watchdog's (what an outage of this controller's commands causes) is cleared and re-armed once its
heartbeat is back; any other error needs a person. On exit: zero velocity, then IDLE.

Odometry from Get_Encoder_Estimates: ``Pos_Estimate`` is float32 motor turns, so far from zero its
resolution is coarse (2^20 turns: 1/8 turn). The reported value is the true one rounded to float32,
so the true position lies within half a float32 ulp of it; the adapter integrates Vel_Estimate
between samples and clamps the result into that interval. Near zero that is the reading itself;
far from zero the position keeps sub-ulp resolution from the velocity and can never drift more than
half an ulp from the readings (tested on a long run far from zero). The clamped position is turned
into cumulative ticks of ``robot.ticks_per_rev`` per wheel turn (32-bit, wrapping), what the core's
odometry reads.

The ODrive's watchdog is fed by *any* frame addressed to the axis: a monitoring tool polling the
axis (RTR requests, odrivetool over CAN) keeps it fed even when this controller has died, and the
axis then holds its last velocity. Nothing but the controller should address the axes while it
drives (the README says so).
"""

from __future__ import annotations

import math

from can_db.bases import odrive as od
from firmware_py.bases import (AXIS_LEFT, AXIS_RIGHT, SRC_AXIS_ERROR, SRC_AXIS_STATE, SRC_BASE_LOST,
                               SRC_MODE_REFUSED, SRC_WAITING, BaseAdapter, BaseFault, Feedback)

ARM_RETRY_S = 1.0      #: resend the bring-up frames when the axes are not in closed loop by then
ARM_TRIES = 3          #: after that many, report the refusal (and keep retrying at that pace)
AXIS_CODE = {"Left": AXIS_LEFT, "Right": AXIS_RIGHT}


def float32_half_ulp(x: float) -> float:
    """Half the spacing of float32 values at |x|: the largest rounding error of a float32 reading."""
    ax = abs(x)
    if ax < 2.0 ** -126:
        return 2.0 ** -150
    _, e = math.frexp(ax)
    return 2.0 ** (e - 25)


class Axis:
    """What the controller knows about one axis."""

    def __init__(self, name: str):
        self.name = name
        self.hb: od.OdHeartbeat | None = None
        self.hb_k = -1
        self.x_rev: float | None = None    #: fused position estimate, motor turns
        self.est_k = -1
        self.new = False
        self.msg = None        #: the estimates frame the position came from (audit)
        self.last_error = 0
        self.disarm_reason = 0
        self.arm_k: int | None = None   #: tick of the last bring-up request to this axis
        self.arm_tries = 0

    def estimate(self, e: od.OdEncoderEstimates, k: int, period_s: float) -> None:
        p = float(e.pos_rev)
        if self.x_rev is None or not math.isfinite(self.x_rev):
            x = p
        else:
            x = self.x_rev + float(e.vel_rev_s) * (k - self.est_k) * period_s
            h = float32_half_ulp(p)
            x = min(max(x, p - h), p + h)
        self.x_rev, self.est_k, self.new = x, k, True


class ODriveAdapter(BaseAdapter):
    profile = "odrive"
    counter_bits = 32
    feedback_period_s = 0.01   #: Get_Encoder_Estimates' default cycle (encoder_msg_rate_ms = 10)

    def __init__(self, cfg, robot, codec, period_s):
        super().__init__(cfg, robot, codec, period_s)
        self.axes = {n: Axis(n) for n in od.AXES}
        self.sign = {"Left": cfg.left_sign, "Right": cfg.right_sign}
        ids = {}
        for n in od.AXES:
            for cmd in ("Heartbeat", "Get_Encoder_Estimates", "Get_Error"):
                ids[codec.frame_id(f"{n}_{cmd}")] = n
        self.listen_ids = frozenset(ids)
        self.feedback_ids = frozenset(codec.frame_id(f"{n}_Get_Encoder_Estimates") for n in od.AXES)
        self.timeout_ticks = max(1, math.ceil(cfg.heartbeat_timeout_s / period_s))
        self.retry_ticks = max(1, math.ceil(ARM_RETRY_S / period_s))
        self.ready = False
        self.rearms = 0
        self.ticks_per_turn = robot.ticks_per_rev / cfg.gear_ratio   #: encoder ticks per motor turn
        self.mask = (1 << self.counter_bits) - 1
        self._seq = 0

    # -- in -------------------------------------------------------------------------------------
    def receive(self, frame, msg, k):
        ax = self.axes.get(getattr(frame, "axis", ""))
        if ax is None:
            return 0
        if isinstance(frame, od.OdHeartbeat):
            ax.hb, ax.hb_k = frame, k
            if frame.axis_error:
                ax.last_error = frame.axis_error
        elif isinstance(frame, od.OdEncoderEstimates):
            if not (math.isfinite(frame.pos_rev) and math.isfinite(frame.vel_rev_s)):
                self.rejected += 1
                return 0
            ax.estimate(frame, k, self.period_s)
            ax.msg = msg
            if all(a.new for a in self.axes.values()):
                l, r = self.axes["Left"], self.axes["Right"]
                self._samples.append(Feedback(self._ticks(l), self._ticks(r), k, self._seq, (l.msg, r.msg)))
                self._seq = (self._seq + 1) & 0x0F
                l.new = r.new = False
        elif isinstance(frame, od.OdError):
            ax.last_error, ax.disarm_reason = frame.active_errors or ax.last_error, frame.disarm_reason
        return 0

    def feedback_axis(self, k):
        oldest = min(self.axes.values(), key=lambda a: a.est_k)
        return AXIS_CODE[oldest.name]

    def _ticks(self, ax: Axis) -> int:
        return round(self.sign[ax.name] * ax.x_rev * self.ticks_per_turn) & self.mask  # type: ignore[operator]

    # -- health ---------------------------------------------------------------------------------
    def _axis_fault(self, ax: Axis, k: int) -> BaseFault | None:
        code = AXIS_CODE[ax.name]
        if ax.hb is None:
            return BaseFault(SRC_WAITING, code, text=f"{ax.name} axis: no heartbeat yet")
        if k - ax.hb_k > self.timeout_ticks:
            return BaseFault(SRC_BASE_LOST, code, state=ax.hb.axis_state,
                             text=f"{ax.name} axis: no heartbeat for {(k - ax.hb_k) * self.period_s:.2f} s")
        if ax.hb.axis_error:
            return BaseFault(SRC_AXIS_ERROR, code, ax.hb.axis_error, ax.hb.axis_state,
                             f"{ax.name} axis: error {od.error_names(ax.hb.axis_error)} (0x{ax.hb.axis_error:X}) in "
                             f"state {od.STATE_NAMES.get(ax.hb.axis_state, ax.hb.axis_state)}")
        if ax.hb.axis_state != od.AXIS_STATE_CLOSED_LOOP:
            return BaseFault(SRC_AXIS_STATE, code, 0, ax.hb.axis_state,
                             f"{ax.name} axis: in {od.STATE_NAMES.get(ax.hb.axis_state, ax.hb.axis_state)}, "
                             "not CLOSED_LOOP_CONTROL")
        return None

    def health(self, k):
        faults = [f for f in (self._axis_fault(a, k) for a in self.axes.values()) if f is not None]
        if not faults:
            self.ready = True
            return None
        self.ready = False
        order = {SRC_BASE_LOST: 0, SRC_AXIS_ERROR: 1, SRC_AXIS_STATE: 2, SRC_WAITING: 3}
        f = min(faults, key=lambda x: order.get(x.source, 9))
        tries = self.axes[od.AXES[f.axis]].arm_tries if f.axis in (AXIS_LEFT, AXIS_RIGHT) else 0
        if f.source == SRC_AXIS_STATE and tries <= ARM_TRIES:
            return BaseFault(SRC_WAITING, f.axis, 0, f.state, f"bring-up: {f.text}")
        if f.source == SRC_AXIS_STATE:
            return BaseFault(SRC_MODE_REFUSED, f.axis, 0, f.state, f"{f.text} after {tries} requests for closed loop")
        return f

    # -- out ------------------------------------------------------------------------------------
    def _arm_frames(self, names) -> list:
        out = []
        for n in names:
            out.append(self.codec.encode(od.OdClearErrors(n)))
            # passthrough: the controller limits acceleration itself (robot.max_wheel_accel_rad_s2)
            out.append(self.codec.encode(od.OdSetControllerMode(n, od.CONTROL_MODE_VELOCITY, od.INPUT_MODE_PASSTHROUGH)))
            out.append(self.codec.encode(od.OdSetAxisState(n, od.AXIS_STATE_CLOSED_LOOP)))
        return out

    def _needs_arming(self, ax: Axis, k: int) -> bool:
        hb = ax.hb
        if hb is None or k - ax.hb_k > self.timeout_ticks:
            return False                       # nobody to talk to: wait for its heartbeat
        if hb.axis_error:
            only_watchdog = (hb.axis_error & ~od.ERROR_WATCHDOG_TIMER_EXPIRED & ~od.ERROR_MISSING_INPUT) == 0
            return self.cfg.rearm == "watchdog" and only_watchdog and bool(hb.axis_error & od.ERROR_WATCHDOG_TIMER_EXPIRED)
        return hb.axis_state != od.AXIS_STATE_CLOSED_LOOP

    def command(self, left_rad_s, right_rad_s, k, seq):
        out = []
        arming = False
        for n, a in self.axes.items():
            if not self._needs_arming(a, k):
                a.arm_tries = 0 if a.hb is not None and a.hb.axis_state == od.AXIS_STATE_CLOSED_LOOP else a.arm_tries
                continue
            arming = True
            if a.arm_k is None or k - a.arm_k >= self.retry_ticks:
                if a.hb is not None and a.hb.axis_error:
                    self.rearms += 1
                out += self._arm_frames([n])
                a.arm_k = k
                a.arm_tries += 1
        ready = self.ready and not arming
        for n, w in (("Left", left_rad_s), ("Right", right_rad_s)):
            vel = self.sign[n] * self.cfg.gear_ratio * (w if ready else 0.0) / (2.0 * math.pi)
            out.append(self.codec.encode(od.OdSetInputVel(n, vel), strict=False))
        return out

    def stop_frames(self, k):
        return ([self.codec.encode(od.OdSetInputVel(n, 0.0)) for n in od.AXES]
                + [self.codec.encode(od.OdSetAxisState(n, od.AXIS_STATE_IDLE)) for n in od.AXES])

    def summary(self):
        d = super().summary()
        d.update(rearms=self.rearms, axes={n: {"error": a.last_error, "error_names": od.error_names(a.last_error),
                                               "state": None if a.hb is None else a.hb.axis_state,
                                               "disarm_reason": a.disarm_reason} for n, a in self.axes.items()})
        return d
