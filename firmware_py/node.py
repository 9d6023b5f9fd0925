"""The controller's CAN node logic: frames in -> sampled inputs -> one core step -> frames out.

No clock and no bus here: ``receive`` takes frames as they arrive, ``tick`` runs one period. The
realtime and lockstep loops (``runtime.py``) and the in-process closed loop (``hil.loop``) all drive
this same object, so every value that crosses the bus goes through the same DBC codec whether or
not a bus is in between. The base's protocol is the adapter's (``firmware_py.bases``); what is the
same for every base is here.

Safety reactions (defined, never a crash; bits in ``firmware_py.fault_bits``):

- a frame that does not decode (unknown ID, wrong DLC, bad payload) is counted and ignored;
- a protected frame failing its E2E check, its authenticator or the plausibility checks is
  rejected and counted; a counter jump within ``e2e_max_delta`` is "some data lost": the frame is
  used. One bad frame is not a reason to stop: SAFE_STOP (zero command) follows from *staleness*
  (base feedback or range data older than the configured limit) or from a base that is not ready
  or reports a fault, and lasts until fresh valid data returns;
- wheel feedback is plausible only if each wheel moved, since the last accepted sample, within what
  the commands sent allow (the envelope of the commands over ``feedback_lag_s``, plus
  ``feedback_tolerance_rad_s`` for at most ``feedback_lag_s``, plus the sensor's resolution and one
  period of arrival jitter; towards zero also one stop of the base for lost commands). A stream that jumps (a base reboot, a replay of old frames, a pushed
  robot) or moves while the wheels are commanded to stand still is not odometry: it is rejected,
  and while it stays rejected the feedback goes stale: SAFE_STOP;
- a RANGES scan with a part missing is used with the beams it has, once its parts stop coming (a
  newer scan starts, or a period passed): the missing beams are *unknown*, never free space.
  Perception only ever uses echoes (a beam without one adds nothing), so an unknown beam adds no
  hit and removes none; holding the scan instead would throw away the beams that did arrive;
- a goal must be finite, inside ``goal_workspace_m``, within ``goal_max_distance_m`` of the robot,
  with R_T in ``goal_radius_range_m``, and authenticated when a key is configured; otherwise it is
  rejected (the first one too) and reported in CTRL_STATUS and CTRL_FAULT.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import os
from array import array

import can

from can_db.bases import build_database
from can_db import errframe
from can_db.codec import (MAX_BEAMS, NO_ECHO_RAW_M, RANGE_FRAMES, Auth, Codec, CtrlFault, CtrlMovers, CtrlPose,
                          CtrlProgress,
                          CtrlStatus, CtrlTelem, FrameError, Challenge, Goal, RangePart)
from can_db.e2e import ACCEPTED, E2EStatus
from can_db.secoc import Authenticator
from firmware_py.bases import (AXIS_BASE, AXIS_NONE, SRC_AUTH_FAILED, SRC_BUS_ERROR, SRC_FEEDBACK_IMPLAUSIBLE,
                               SRC_BUS_OFF, SRC_BUS_PASSIVE, SRC_FOREIGN_SENDER, SRC_FRESHNESS,
                               SRC_FEEDBACK_LOST, SRC_GOAL_REJECTED, SRC_NONE, SRC_OVERLOAD, SRC_RANGES_LOST,
                               BaseFault, Feedback, make_adapter)
from firmware_py.fault_bits import (FAULT_BASE, FAULT_BUS, FAULT_ENC_E2E, FAULT_ENC_REJECTED, FAULT_ENC_STALE,
                                    FAULT_BUS_STATE, FAULT_FOREIGN, FAULT_FRESHNESS,
                                    FAULT_GOAL, FAULT_LOST, FAULT_MALFORMED, FAULT_NONFINITE, FAULT_OVERLOAD, FAULT_OVERRUN,
                                    FAULT_RANGE_E2E, FAULT_RANGE_REJECTED, FAULT_RANGE_STALE, STOPPING)
from firmware_py.core.frozen import frozen
from firmware_py.core.geometry import Circle, Pose
from firmware_py.params import ConfigError, Params
from firmware_py.core.step import ZERO, Inputs, StepResult, Target, initial_state, step
from firmware_py.core.telemetry import Event, Hold, Mode
from firmware_py.core.work import PARTS as WORK_PARTS

__all__ = ["ControllerNode", "Record", "RECORD_COLUMNS", "bus_params", "FAULT_ENC_STALE", "FAULT_RANGE_STALE",
           "FAULT_ENC_E2E", "FAULT_RANGE_E2E", "FAULT_ENC_REJECTED", "FAULT_RANGE_REJECTED", "FAULT_GOAL",
           "FAULT_MALFORMED", "FAULT_OVERRUN", "FAULT_NONFINITE", "FAULT_BASE", "FAULT_BUS", "FAULT_LOST",
           "GOAL_NOT_FINITE", "GOAL_RADIUS", "GOAL_OUTSIDE", "GOAL_TOO_FAR", "GOAL_NOT_AUTHENTIC"]

RECORD_COLUMNS = ("tick", "mode", "V", "k1", "v_m_s", "omega_rad_s", "w_left_rad_s", "w_right_rad_s", "theta_tilde",
                  "active", "events", "saturated", "x_odom_m", "y_odom_m", "V_bs", "guarantee_void", "fault_bits",
                  "fault_source", "setpoint_moved") + tuple(f"work_{p}" for p in WORK_PARTS) + (
                  "supervisor", "ttc_s", "movers", "still_s", "hold")
#: still this long with a goal and no tick of it excused (yielding, SAFE_STOP): a stall (issue 31;
#: hil.failures counts the same from the trace)
STALL_S = 5.0
#: CTRL_PROGRESS is sent while the robot has been still this long (and once when that ends), this often
PROGRESS_AFTER_S = 1.0
PROGRESS_EVERY_S = 1.0

#: CTRL_FAULT.Code of a rejected goal
GOAL_NOT_FINITE, GOAL_RADIUS, GOAL_OUTSIDE, GOAL_TOO_FAR, GOAL_NOT_AUTHENTIC = range(1, 6)
FAULT_HOLD_S = 1.0          #: a transient fault (a rejected frame) stays in CTRL_FAULT this long
FAULT_EVERY_S = 0.1         #: CTRL_FAULT cycle
_RING = 1 << 16             #: ticks of command history kept for the plausibility check
WAITING_NOTICE_S = (5.0, 60.0)   #: "no feedback from the base": first after 5 s without any, then every 60 s
FOREIGN_HOLD_S = 1.0        #: the foreign-sender stop holds this long after the last foreign frame
ECHO_WINDOW_S = 1.0         #: a frame of ours that comes back (udp_multicast) within this is our own
from firmware_py.core.supervisor import CORNERED as SUP_CORNERED  # noqa: E402

GOAL_REQUESTS = 4   #: goal challenge requests answered per period (a flood of requests costs at most these MACs)
REPORT_FRAMES = ("CTRL_STATUS", "CTRL_POSE", "CTRL_FAULT", "CTRL_TELEM", "CTRL_MOVERS", "CTRL_PROGRESS")   #: the controller's own reports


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
    fault_source: int = 0
    setpoint_moved: bool = False
    work: tuple[int, ...] = ()    #: the step's work units by part (``firmware_py.core.work.PARTS``)
    supervisor: int = 0           #: the supervisor's decision (``firmware_py.core.supervisor``: go, yield, evade, cornered)
    ttc_s: float = math.inf       #: the predicted time to contact with a mover of the command the control law gave
    n_movers: int = 0             #: the movers the perception follows
    still_s: float = 0.0          #: time within 5 cm of one place with a goal (the step's liveness report)
    hold: int = 0                 #: why it does not move (``firmware_py.core.telemetry.Hold``)

    def csv(self) -> str:
        return ",".join((str(self.tick), self.mode.name, repr(self.V), repr(self.k1), repr(self.v_m_s),
                         repr(self.omega_rad_s), repr(self.w_left_rad_s), repr(self.w_right_rad_s),
                         repr(self.theta_tilde), str(self.active_obstacle), str(int(self.events)),
                         str(int(self.saturated)), repr(self.x_m), repr(self.y_m), repr(self.V_bs),
                         str(int(self.guarantee_void)), str(self.fault_bits), str(self.fault_source),
                         str(int(self.setpoint_moved)), *(str(w) for w in (self.work or (0,) * len(WORK_PARTS))),
                         str(self.supervisor), repr(self.ttc_s), str(self.n_movers), repr(self.still_s),
                         str(self.hold)))

    @classmethod
    def parse(cls, line: str) -> "Record":
        f = line.rstrip("\n").split(",")
        return cls(int(f[0]), Mode[f[1]], float(f[2]), float(f[3]), float(f[4]), float(f[5]), float(f[6]),
                   float(f[7]), float(f[8]), int(f[9]), Event(int(f[10])), f[11] == "1", float(f[12]), float(f[13]),
                   float(f[14]), f[15] == "1", int(f[16]), int(f[17]) if len(f) > 17 else 0,
                   len(f) > 18 and f[18] == "1", tuple(int(v) for v in f[19:19 + len(WORK_PARTS)]),
                   *((int(f[n]), float(f[n + 1]), int(f[n + 2])) if len(f) > (n := 19 + len(WORK_PARTS)) + 2
                     else (0, math.inf, 0)),
                   *((float(f[n + 3]), int(f[n + 4])) if len(f) > n + 4 else (0.0, 0)))


def _core_build() -> str:
    """How this process runs the core (compiled or pure Python: firmware_py.core.build)."""
    from firmware_py import core
    return core.build()["summary"]


def bus_params(params: Params, counter_bits: int | None = None) -> Params:
    """The parameters as the controller must use them behind the DBC: the adapter's encoder counter
    width (lcnav's ENCODERS carry 24 bits), and a check that beams, ranges and speeds fit the frames."""
    r = params.robot
    if len(r.sensor_poses) > MAX_BEAMS:
        raise ConfigError(f"robot.sensor_poses: the DBC carries at most {MAX_BEAMS} beams, got {len(r.sensor_poses)}")
    if r.beam_max_range_m >= NO_ECHO_RAW_M:
        raise ConfigError(f"robot.beam_max_range_m: the RANGES frames carry < {NO_ECHO_RAW_M} m, got {r.beam_max_range_m}")
    if params.base.profile == "lcnav" and r.max_wheel_speed_rad_s > 32.767:
        raise ConfigError(f"robot.max_wheel_speed_rad_s: WHEEL_CMD carries at most 32.767 rad/s, got {r.max_wheel_speed_rad_s}")
    if params.controller.perception != "ranges":
        raise ConfigError("controller.perception: only 'ranges' works over CAN (the oracle has no frame)")
    bits = counter_bits if counter_bits is not None else (24 if params.base.profile == "lcnav" else 32)
    return dataclasses.replace(params, robot=dataclasses.replace(r, encoder_counter_bits=bits))


def _clamp(v: float, lo: float, hi: float) -> float:
    """Into the signal's [min, max]; NaN -> 0, so a telemetry frame never carries garbage."""
    if v != v:
        return 0.0
    return lo if v < lo else (hi if v > hi else v)


class ControllerNode:
    """Codec + adapter + core. ``receive(msg)`` as frames arrive; ``tick()`` once per period -> frames to send."""

    def __init__(self, params: Params, period_s: float, *, start: Pose = Pose(0.0, 0.0, 0.0),
                 target: Target | None = None, codec: Codec | None = None, oracle: tuple[Circle, ...] = (),
                 keep_record: bool = True, telemetry: bool = True, auth: Authenticator | None = None):
        """``telemetry=False`` leaves out CTRL_TELEM/CTRL_POSE (display-only frames no node acts on):
        for the in-process loop, where nobody would decode them. CTRL_STATUS is always sent.
        ``auth``: the key material when ``params.security`` names a key (the shell loads it)."""
        self.period_s = period_s
        self.codec = codec or Codec(build_database(params.base), e2e_max_delta=params.runtime.e2e_max_delta)
        self.auth = auth
        adapter = make_adapter(params.base, params.robot, self.codec, period_s, auth)
        if oracle:
            self.params = dataclasses.replace(params, robot=dataclasses.replace(
                params.robot, encoder_counter_bits=adapter.counter_bits))
        else:
            self.params = bus_params(params, adapter.counter_bits)
        adapter.robot = self.params.robot
        self.base = adapter
        self.state = initial_state(self.params, start, None)
        self.oracle = oracle
        self.k = 0
        rt = self.params.runtime
        self.n_beams = len(self.params.robot.sensor_poses)
        # a base that sends feedback slower than the control rate: at least 3 of its own periods
        fb_period = adapter.feedback_period_s
        self.stale_enc_ticks = rt.stale_encoder_periods if fb_period is None else \
            max(rt.stale_encoder_periods, math.ceil(3.0 * fb_period / period_s - 1e-9))
        self._fb: Feedback | None = None           #: the last accepted feedback sample
        self._fb_cum = (0.0, 0.0, 0.0, 0.0)      #: the command envelope's cumulative sums at ``_fb``
        #: accepted samples with their cumulative sums (the baseline check's references)
        self._fb_history: list[tuple[Feedback, tuple[float, float, float, float]]] = []
        self._parts: dict[int, RangePart] = {}
        self._scan_index = -1
        self._scan_first_k = -1
        self._scan_last_k = -1          #: the period the current scan's latest part arrived in
        self._scan: tuple[float, ...] | None = None
        self._scan_new = False
        self._scan_tick = -1
        self._scan_used = 0
        self._goal: Target | None = None
        self._pending_faults = 0
        self.malformed = 0
        self.e2e_errors = 0
        self.lost_frames = 0
        self.partial_scans = 0
        self.goals_rejected = 0
        self.last_goal_rejection = ""    #: why the last goal was rejected (the stats)
        self.goals_accepted = 0          #: GOAL frames from the bus the controller took as its target
        self.last_goal: tuple[float, float, float, float] | None = None   #: (t s, x m, y m, R_T m) of the last
        self.implausible = 0
        self.recovered = 0               #: rejected streams taken back (``_plausible_again``)
        self.rejection_texts = ["", ""]  #: why the first and the latest rejected sample were
        self._chain = None               #: (first, its sums, last, its sums) of the run since a rejection
        self.auth_failures = 0
        self.overruns = 0
        self.missed = 0                  #: deadlines that got no tick (``begin``)
        self.overload_ticks = 0          #: ticks in SAFE_STOP for overload
        #: the supervisor for movers: ticks it held the robot (yield, evade, cornered), times cornered
        self.held_ticks = 0
        self.cornered_events = 0
        self._sup_prev = 0
        self._cornered_k = -(1 << 30)
        self._movers_said = False
        #: liveness: stalls (still >= STALL_S with a goal, no tick of it excused), the longest, and
        #: whether the episode under way was excused (a fault, yielding) or counted already
        self.stalls = 0
        self.longest_stall_s = 0.0
        self._still_excused = False
        self._still_counted = False
        self._progress_said = False
        self.foreign_ticks = 0           #: ticks in SAFE_STOP for a foreign sender
        self._tick_ks: collections.deque[int] = collections.deque()
        self._overload_window = max(1, round(self.params.runtime.overload_window_s / period_s))
        self._overload = False
        self.last: StepResult | None = None
        #: the realtime loop's timing of the core step alone (a clock and a histogram it injects;
        #: None: not timed, as in lockstep and the in-process loop)
        self.clock = None
        self.step_hist = None
        self.records: list[Record] = [] if keep_record else None  # type: ignore[assignment]
        self.telemetry = telemetry
        self._status_events = 0   # accumulated between CTRL_STATUS frames (status_every > 1)
        self._status_faults = 0
        c = self.codec
        self._range_ids = {c.frame_id(f"RANGES_{i}") for i in range(RANGE_FRAMES)}
        self._goal_id = c.frame_id("GOAL")
        self._goal_auth_id = c.frame_id("GOAL_AUTH")
        self.auth_goal = auth is not None and "GOAL" in auth.frames
        self._pending_goals: dict[bytes, Goal] = {}
        self._pending_goal_k: dict[bytes, int] = {}   #: tick each held GOAL arrived
        self._goal_req_id = c.frame_id("GOAL_CHALLENGE_REQ")
        self._goal_fv_id = c.frame_id("GOAL_CHALLENGE")
        #: where the controller's goal challenges come from: unpredictable by design (os.urandom), like
        #: the bases' request nonces, the one draw no seed sets (tests set their own)
        self.challenge_nonce = lambda: int.from_bytes(os.urandom(4), "big")
        #: a keyed GOAL covers a challenge of this start (docs/safety.md): the requests waiting for
        #: their answer in the next tick (at most GOAL_REQUESTS; more in a period are dropped, counted)
        self._goal_requests: list[int] = []
        self._goal_auth_failed_k = -1    #: the last tick a GOAL_AUTH was refused
        self.goal_requests_dropped = 0
        if self.auth_goal:
            auth.verifier.challenged.add(self._goal_id)   # type: ignore[union-attr]
        self._input_ids = self._range_ids | {self._goal_id} | (
            {self._goal_auth_id, self._goal_req_id} if self.auth_goal else set())
        self._base_ids = adapter.listen_ids
        self._known_ids = {m.frame_id for m in c.db.messages}
        # a second sender: frames on the IDs this controller sends that it did not send (a bus that
        # echoes ours, udp_multicast, gives them back: matched against what it sent in the last
        # ECHO_WINDOW_S). On a command ID the base is told to stop, unless a key authenticates it
        self._own_tx_ids = frozenset(m.frame_id for m in c.db.messages if "Controller" in m.senders)
        # a forged GOAL_CHALLENGE answer fails its MAC at the source: it commands nothing, so it is reported, not stopped for
        reports = {c.frame_id(n) for n in REPORT_FRAMES} | {self._goal_fv_id}
        authed = {c.frame_id(n) for n in (auth.frames if auth else ()) if n in ("WHEEL_CMD",)}
        authed |= {c.frame_id("WHEEL_CMD_AUTH")} if authed else set()
        self._stop_on_foreign = frozenset(self._own_tx_ids - reports - authed)
        #: per frame (ID, bytes) sent and not seen back: the sequence numbers of its sends, oldest first;
        #: and every send in order (period, seq, frame) to forget those no echo came for. Expired by
        #: sequence number, so an old send that was echoed never takes a newer identical one's place
        self._sent_recent: dict[tuple[int, bytes], collections.deque[int]] = {}
        self._sent_log: collections.deque[tuple[int, int, tuple[int, bytes]]] = collections.deque()
        self._sent_seq = 0
        self._echo_window = max(20, math.ceil(ECHO_WINDOW_S / period_s))
        self._foreign_hold = max(1, round(FOREIGN_HOLD_S / period_s))
        self.foreign_frames = 0          #: frames on our IDs we did not send
        self.foreign_by_id: dict[int, int] = {}
        self._foreign_k = -(1 << 62)     #: the period the last foreign frame on a command ID arrived in
        self._foreign_report_k = -(1 << 62)
        self._foreign_id = 0
        self._foreign_active = False
        #: lines for the shell's log (the node does no I/O): what it found that an operator must know
        self.notices: collections.deque[str] = collections.deque(maxlen=64)
        #: frames whose handling raised, by 'ExceptionType on 0xID' (``receive``: supervised)
        self.receive_errors: dict[str, int] = {}
        #: the CAN controller's state from its error frames, and the frames by kind
        self.bus_state = errframe.ACTIVE
        self.error_frames: dict[str, int] = {}
        self.bus_off_events = 0
        self.bus_passive_events = 0
        self.bus_state_ticks = 0         #: ticks stopped for the bus state
        self.freshness_ticks = 0         #: ticks stopped because the freshness state could not be written
        self.freshness_error = ""        #: the first such failure's text
        self._bus_last_bad = SRC_BUS_OFF  #: the source the last bad state was (CTRL_FAULT while waiting after it)
        self._bus_back_k = -1            #: the period the bus came back in, until fresh feedback (-1: none pending)
        self._waiting_first_k = self._waiting_next_k = max(1, round(WAITING_NOTICE_S[0] / period_s))
        self._waiting_said_ok = False
        #: every frame the controller process needs (inputs, the base's, SYNC, and its own IDs to see a
        #: second sender on them): its bus filter
        self.listen_ids = frozenset(self._input_ids | self._base_ids | {c.frame_id("SYNC")} | self._own_tx_ids)
        #: frames whose arrival completes a base feedback sample (the feedback-triggered tick)
        self.feedback_ids = adapter.feedback_ids
        # plausibility: command history as cumulative per-tick envelopes (rad of wheel travel)
        #: (lo, hi) wheel speeds of each period over the lag window [rad/s]
        self._cmd_l: list[tuple[float, float]] = []
        self._cmd_r: list[tuple[float, float]] = []
        self._peak = array("d", [0.0]) * _RING   #: each period's largest commanded wheel speed (lag window)
        self._lag_ticks = max(1, math.ceil(rt.feedback_lag_s / period_s - 1e-9))
        self._baseline = max(20, math.ceil(0.2 / period_s), math.ceil(3.0 * (fb_period or 0.0) / period_s))
        self._cum = [array("d", [0.0]) * _RING for _ in range(4)]   # lo_l, hi_l, lo_r, hi_r
        self._cum_k = 0                  #: periods accounted (0 .. _cum_k - 1)
        self._held = (0.0, 0.0)          #: the last command sent: what the base holds until the next
        self.stale_samples = 0           #: feedback samples too old to judge when their tick came
        self._ticks_per_rad = self.params.robot.ticks_per_rev / (2.0 * math.pi)
        # reporting: the fault in CTRL_FAULT
        self._fault: BaseFault | None = None
        self._fault_until = -1
        self._fault_sent: tuple | None = None
        self._fault_count = 0
        self.fault_every = max(1, round(FAULT_EVERY_S / period_s))
        self.progress_every = max(1, round(PROGRESS_EVERY_S / period_s))
        self._hold_ticks = max(1, round(FAULT_HOLD_S / period_s))
        self.last_fault_text = ""
        #: audit mode (fault campaigns): the frames each tick's inputs came from, appended at the tick
        #: they are used (feedback accepted, scan used, goal applied); None: off (no cost)
        self.audit: list[can.Message] | None = None
        self._scan_contrib: list[can.Message] = []
        self._scan_msgs: list[can.Message] = []
        if target is not None:
            target = target if isinstance(target, Target) else Target(*target)
            reason = self._goal_problem(target, start)
            if reason:
                raise ConfigError(f"goal ({target.x_m:g}, {target.y_m:g}, {target.radius_m:g}): rejected: {reason}")
            self.state = initial_state(self.params, start, target)

    # -- goals ----------------------------------------------------------------------------------
    def _goal_problem(self, g: Target, pose: Pose) -> str:
        rt = self.params.runtime
        if not all(math.isfinite(v) for v in (g.x_m, g.y_m, g.radius_m)):
            return "not finite"
        lo, hi = rt.goal_radius_range_m
        if not lo <= g.radius_m <= hi:
            return f"R_T {g.radius_m} outside runtime.goal_radius_range_m [{lo}, {hi}]"
        x0, y0, x1, y1 = rt.goal_workspace_m
        if not (x0 <= g.x_m <= x1 and y0 <= g.y_m <= y1):
            return f"outside runtime.goal_workspace_m {list(rt.goal_workspace_m)}"
        d = math.hypot(g.x_m - pose.x, g.y_m - pose.y)
        if d > rt.goal_max_distance_m:
            return f"{d:.2f} m away, farther than runtime.goal_max_distance_m = {rt.goal_max_distance_m}"
        return ""

    def _offer_goal(self, frame: Goal) -> None:
        g = Target(frame.x_m, frame.y_m, frame.radius_m)
        why = self._goal_problem(g, self.state.odometry.pose)
        if why:
            code = (GOAL_NOT_FINITE if why == "not finite" else GOAL_RADIUS if why.startswith("R_T") else
                    GOAL_OUTSIDE if why.startswith("outside") else GOAL_TOO_FAR)
            self._reject_goal(code, f"goal ({g.x_m:.3f}, {g.y_m:.3f}, {g.radius_m:.3f}) rejected: {why}")
            return
        self._goal = g
        self.goals_accepted += 1
        self.last_goal = (round(self.k * self.period_s, 6), g.x_m, g.y_m, g.radius_m)
        if self.audit is not None:
            self.audit.extend(getattr(self, "_goal_msgs", ()))

    def _reject_goal(self, code: int, text: str) -> None:
        self.goals_rejected += 1
        self.last_goal_rejection = text
        self._pending_faults |= FAULT_GOAL
        self._raise(BaseFault(SRC_GOAL_REJECTED, AXIS_NONE, code, text=text, blocking=False))

    def _raise(self, f: BaseFault) -> None:
        """A transient fault for CTRL_FAULT (held FAULT_HOLD_S unless something more important is active)."""
        self._fault = f
        self._fault_until = self.k + self._hold_ticks

    # -- the period clock ---------------------------------------------------------------------------
    def begin(self, k: int) -> None:
        """The next tick is period ``k`` of the node's clock (realtime: the scheduler's deadline index,
        so deadlines that got no tick still count as time that passed). Without a call, ticks are
        periods 0, 1, 2, ... (lockstep, the in-process loop). Call before the tick's frames are received."""
        if k < self.k:
            raise ValueError(f"the period clock cannot go back: period {k} after {self.k}")
        self.missed += k - self.k
        self.k = k

    def _overloaded(self, k: int) -> bool:
        """Most deadlines of the last window got no tick: the commands are held for several periods,
        for which neither the gain design (k1 T < 1) nor the speed caps' reaction time hold."""
        ticks = self._tick_ks
        ticks.append(k)
        while ticks[0] <= k - self._overload_window:
            ticks.popleft()
        missed = 1.0 - len(ticks) / min(self._overload_window, k + 1)
        ratio = self.params.runtime.overload_missed_ratio
        if ratio >= 1.0:
            return False
        self._overload = missed > (0.5 * ratio if self._overload else ratio)
        return self._overload

    # -- inputs ---------------------------------------------------------------------------------
    def receive(self, msg: can.Message, k: int | None = None) -> None:
        """A frame arrived; ``k``: the period it arrived in (realtime: from its receive timestamp, so a
        frame that waited in the socket while this process was not scheduled keeps its true age);
        default the coming tick's.

        Supervised: no exception in decoding or handling one frame ends the loop. It is counted by
        kind (``receive_errors``), the frame dropped and reported as malformed (``FaultBits``), the
        reason logged once per kind; the frame's data is never half-used (the handlers only change
        state after a frame decoded and checked)."""
        try:
            self._receive(msg, k)
        except Exception as e:  # noqa: BLE001 - any bug or bad value in one frame's handling
            kind = f"{type(e).__name__} on 0x{msg.arbitration_id:03X}"
            n = self.receive_errors.get(kind, 0)
            self.receive_errors[kind] = n + 1
            self.malformed += 1
            self._pending_faults |= FAULT_MALFORMED
            if n == 0:
                self.notices.append(f"a frame could not be handled ({kind}: {e!r}); dropped and counted "
                                    f"(receive_errors in the stats), said once per kind")

    def _receive(self, msg: can.Message, k: int | None) -> None:
        k = self.k if k is None else k
        if msg.is_error_frame:
            self._bus_error_frame(msg, k)
            return
        fid = msg.arbitration_id
        if fid in self._own_tx_ids and not msg.is_extended_id:
            self._own_id_frame(fid, msg, k)
            return
        if msg.is_extended_id or (fid not in self._input_ids and fid not in self._base_ids):
            if msg.is_extended_id or fid not in self._known_ids:
                self.malformed += 1
                self._pending_faults |= FAULT_MALFORMED
            return   # SYNC (the loop's): no decoding
        try:
            frame = self.codec.decode(msg)
        except FrameError:
            self.malformed += 1
            self._pending_faults |= FAULT_MALFORMED
            return
        if fid in self._base_ids:
            bits = self.base.receive(frame, msg, k)
            if bits & FAULT_ENC_REJECTED:
                self.e2e_errors += 1
            if bits & FAULT_LOST:
                self.lost_frames += 1
            self._pending_faults |= bits
            return
        if fid == self._goal_req_id:   # a goal source asks for a challenge (keyed goals only)
            if len(self._goal_requests) < GOAL_REQUESTS:
                self._goal_requests.append(frame.nonce)   # type: ignore[attr-defined]
            else:
                self.goal_requests_dropped += 1
            return
        if isinstance(frame, Auth):   # GOAL_AUTH
            v = self.auth.verifier   # type: ignore[union-attr]
            unchallenged = v.unchallenged
            payload = v.verify(self._goal_id, frame.freshness, frame.mac)
            goal = self._pending_goals.pop(payload, None) if payload is not None else None
            if payload is not None:
                self._pending_goal_k.pop(payload, None)
            if self.audit is not None and goal is not None:
                self._goal_msgs = [msg]
            if goal is None:
                self.auth_failures += 1
                self._goal_auth_failed_k = k   # the GOAL it came for is not reported again when it expires
                self._reject_goal(GOAL_NOT_AUTHENTIC, "a GOAL came with no open challenge (a replay, or a source "
                                  "that did not ask with GOAL_CHALLENGE_REQ first)" if v.unchallenged > unchallenged else
                                  "a GOAL failed its authenticator (bad MAC)")
                return
            self._offer_goal(goal)   # its challenge made it one-shot: the alive counter says nothing more
            return
        if fid == self._goal_id and self.auth_goal:
            # CRC now; the counter once it is authentic (a forged frame must not take its value)
            if not self.codec.check_crc(msg):
                self.e2e_errors += 1
                self._reject_goal(0, "a GOAL failed its E2E CRC")
                return
            self.auth.verifier.hold(self._goal_id, msg.data)  # type: ignore[union-attr]
            self._pending_goals[bytes(msg.data)] = frame    # type: ignore[assignment]
            self._pending_goal_k[bytes(msg.data)] = k
            if len(self._pending_goals) > 8:
                self._pending_goals.pop(next(iter(self._pending_goals)))
            return
        if fid == self._goal_id:
            # an event frame from sources that may send one goal and exit (each starts its alive counter
            # anew): the CRC protects it; the counter of a stream has nothing to say
            if not self.codec.check_crc(msg):
                self.e2e_errors += 1
                self._reject_goal(0, "a GOAL failed its E2E CRC")
                return
            if self.audit is not None:
                self._goal_msgs = [msg]
            self._offer_goal(frame)   # type: ignore[arg-type]
            return
        status = self.codec.check(msg)
        if status not in ACCEPTED:
            self.e2e_errors += 1
            self._pending_faults |= FAULT_RANGE_REJECTED
            return
        if status is E2EStatus.OK_SOME_LOST:
            self.lost_frames += 1
            self._pending_faults |= FAULT_LOST
        if isinstance(frame, RangePart):
            if frame.scan_index != self._scan_index:
                if self._parts:
                    self._complete_scan(partial=True)
                self._scan_index = frame.scan_index
                self._scan_first_k = k
            self._parts[frame.index] = frame
            self._scan_last_k = k
            if self.audit is not None:
                self._scan_contrib.append(msg)
            if len(self._parts) == RANGE_FRAMES:
                self._complete_scan(partial=False)

    def _complete_scan(self, partial: bool) -> None:
        parts = self._parts
        nan = math.nan
        beams: list[float] = []
        for i in range(RANGE_FRAMES):
            p = parts.get(i)
            beams.extend(p.beams if p is not None else (nan, nan, nan, nan))
        self._scan = tuple(beams[:self.n_beams])
        self._scan_new, self._scan_tick, self._scan_used = True, self._scan_last_k, self._scan_index
        if partial:
            self.partial_scans += 1
            self._pending_faults |= FAULT_LOST
        self._parts = {}
        if self.audit is not None:
            self._scan_msgs, self._scan_contrib = self._scan_contrib, []

    # -- plausibility of the base's feedback -----------------------------------------------------
    # Time here is the period clock (``begin``): the commands are accounted per period, the periods a
    # late tick skipped included (the base held the last command through them), and a sample is
    # stamped with the period it arrived in. A tick that comes late therefore never makes the wheels
    # look faster than their commands: what is compared is travel and commands over the same time.
    def _fill_periods(self, k: int) -> None:
        """Account the held command for the periods before ``k`` that got no tick."""
        gap = k - self._cum_k
        if gap <= 0:
            return
        left, right = self._held
        if gap > _RING:
            # a long pause (the process was stopped): by now the envelope is the held one; only the
            # last _RING periods need entries
            c, i = self._cum, self._cum_k % _RING
            skip = (gap - _RING) * self.period_s
            base = (c[0][i] + min(0.0, left) * skip, c[1][i] + max(0.0, left) * skip,
                    c[2][i] + min(0.0, right) * skip, c[3][i] + max(0.0, right) * skip)
            self._cum_k += gap - _RING
            i = self._cum_k % _RING
            for n in range(4):
                c[n][i] = base[n]
            gap = _RING
        for _ in range(gap):
            self._record_command(left, right, fresh=False)

    def _record_command(self, left: float, right: float, fresh: bool = True) -> None:
        """Account period ``_cum_k``: its command envelope (over the lag window) into the cumulative
        sums. A period without a fresh command (its tick was skipped) holds the last one, or nothing:
        the base may have stopped itself for want of a command (its timeout), so zero is in its range."""
        ls, rs = self._cmd_l, self._cmd_r
        if fresh:
            ls.append((left, left))
            rs.append((right, right))
        else:
            ls.append((min(0.0, left), max(0.0, left)))
            rs.append((min(0.0, right), max(0.0, right)))
        if len(ls) > self._lag_ticks + 1:
            del ls[0], rs[0]
        lo_l, hi_l = min(x[0] for x in ls), max(x[1] for x in ls)
        lo_r, hi_r = min(x[0] for x in rs), max(x[1] for x in rs)
        #: the largest wheel speed commanded over the lag window (the jitter allowance's scale)
        self._peak[self._cum_k % _RING] = max(-lo_l, hi_l, -lo_r, hi_r)
        T = self.period_s
        i, j = self._cum_k % _RING, (self._cum_k + 1) % _RING
        c = self._cum
        c[0][j] = c[0][i] + lo_l * T
        c[1][j] = c[1][i] + hi_l * T
        c[2][j] = c[2][i] + lo_r * T
        c[3][j] = c[3][i] + hi_r * T
        self._cum_k += 1
        if fresh:
            self._held = (left, right)

    def _cum_at(self, k: int) -> tuple[float, float, float, float] | None:
        """The cumulative envelope at the start of period ``k`` (None: older than the ring keeps)."""
        if k > self._cum_k or k <= self._cum_k - _RING:
            return None
        i = k % _RING
        c = self._cum
        return (c[0][i], c[1][i], c[2][i], c[3][i])

    def _plausible(self, s: Feedback, cum: tuple[float, float, float, float]) -> str:
        """'' when the sample fits what the commands allow, else why not: against the last accepted
        sample (a jump), and against the newest accepted one at least ``_baseline`` periods older (a
        wheel that keeps running against its command: over one period that hides in the jitter
        allowance). Each reference carries its own cumulative sums, so it never gets too old to
        compare with (a base silent for minutes is judged on the commands of those minutes: zero)."""
        ref = self._fb
        if ref is None:
            return ""
        why = self._consistent(ref, self._fb_cum, s, cum)
        if why:
            return why
        for h, hc in reversed(self._fb_history):
            if h.k <= s.k - self._baseline:
                return self._consistent(h, hc, s, cum) if h is not ref else ""
        return ""

    def _plausible_again(self, s: Feedback, cum: tuple[float, float, float, float]) -> bool:
        """A rejected sample: does it end a run of samples that have followed the commands among
        themselves for the baseline (0.2 s), whose jump from the last accepted one a transport delay
        of up to ``feedback_delay_max_s`` explains? Then the feedback is plausible again and taken
        back (a base's frames held up in a starved forwarder and sent in a burst were rejected, and
        before this the controller never drove again). A larger jump (a base that rebooted, frames
        replayed from long ago) is never taken back."""
        delay = self.params.runtime.feedback_delay_max_s
        ch = self._chain
        if ch is None or self._consistent(ch[2], ch[3], s, cum):
            self._chain = ch = (s, cum, s, cum)       # a new run starts here
        else:
            self._chain = ch = (ch[0], ch[1], s, cum)
        if delay <= 0.0 or self._fb is None or s.k - ch[0].k < self._baseline:
            return False
        # the jump to the run's first sample, against the last accepted one and against the baseline's
        # reference before it (a wheel running against its command shows there, not between two
        # samples), each widened by what its sample's stamp may lag its measurement
        refs = [(self._fb, self._fb_cum)]
        for h, hc in reversed(self._fb_history):
            if h.k <= ch[0].k - self._baseline:
                if h is not self._fb:
                    refs.append((h, hc))
                break
        return all(self._delay_explains(ref, rc, ch[0], ch[1], delay) for ref, rc in refs)

    def _delay_explains(self, ref: Feedback, ref_cum: tuple[float, float, float, float], s: Feedback,
                        cum: tuple[float, float, float, float], delay: float) -> bool:
        """Is ``s`` consistent with ``ref`` if ``ref`` was measured up to ``delay`` before its stamp? The
        wheels then also travelled under the commands of that time, in their direction only: a wheel
        that runs against its command is never explained by a delay."""
        before = self._cum_at(ref.k - max(1, math.ceil(delay / self.period_s - 1e-9)))
        if before is None:
            return False
        c = ref_cum
        widen = (min(0.0, c[0] - before[0]), max(0.0, c[1] - before[1]), min(0.0, c[2] - before[2]),
                 max(0.0, c[3] - before[3]))
        return not self._consistent(ref, ref_cum, s, cum, widen)

    def _consistent(self, ref: Feedback, ref_cum: tuple[float, float, float, float], s: Feedback,
                    cum: tuple[float, float, float, float],
                    widen: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)) -> str:
        a, b = ref.k, s.k   # the commands of periods a .. b-1 moved the wheels between the two samples
        if b < a:
            return "older than the last accepted sample"
        m = 1 << self.params.robot.encoder_counter_bits
        half = m >> 1
        tpr = self._ticks_per_rad
        elapsed = (b - a) * self.period_s
        rt = self.params.runtime
        # the base may run off its command by the tolerance while it follows (the lag), the sample
        # may have arrived one period late or early (jitter), and the sensor quantises
        # the largest wheel speed commanded while the wheels moved between the two samples (the
        # scale of the jitter and of a stop for lost commands): over the whole interval, not the
        # latest lag window (after a stop that one is 0, and a sample compared with one from 1 s
        # before, while driving, was rejected for running short by a few centimetres)
        # (from the period before ``a``: a sample may be one period late, and two samples that
        # arrived in the same, latest period have no command between them yet)
        peak = self._peak
        w_peak = 0.0
        for j in range(max(a - 1, 0, self._cum_k - _RING + 1, b - 4096), min(b + 1, self._cum_k)):
            if peak[j % _RING] > w_peak:
                w_peak = peak[j % _RING]
        slack = (rt.feedback_tolerance_rad_s * min(elapsed + self.period_s, rt.feedback_lag_s)
                 + 2.0 * self.period_s * w_peak + 3.0 / tpr)
        # a base that lost its commands stops itself and follows again at the next one: it runs
        # short of its commands, towards zero, by up to one stop and one lag (measured at 20 % loss:
        # 8-10 samples per run rejected without this, each a SAFE_STOP); never beyond zero, never above
        short = w_peak * min(elapsed, (self._lag_ticks + 1) * self.period_s)
        for side, (lo_i, hi_i), now, then in (("left", (0, 1), s.ticks_left, ref.ticks_left),
                                              ("right", (2, 3), s.ticks_right, ref.ticks_right)):
            d = (now - then) % m
            if d >= half:
                d -= m
            travel = d / tpr
            lo = cum[lo_i] - ref_cum[lo_i] - slack + widen[lo_i]
            hi = cum[hi_i] - ref_cum[hi_i] + slack + widen[hi_i]
            if lo > 0.0:
                lo = max(0.0, lo - short)
            if hi < 0.0:
                hi = min(0.0, hi + short)
            if not lo <= travel <= hi:
                return (f"{side} wheel moved {travel:+.3f} rad in {elapsed:.3f} s; the commands allow "
                        f"[{lo:+.3f}, {hi:+.3f}] rad")
        return ""

    def _accept_feedback(self, k: int) -> int:
        faults = 0
        for s in self.base.take_samples(k):
            cum = self._cum_at(s.k)
            if cum is None:
                self.stale_samples += 1     # it waited longer than the command record reaches: too old to use
                continue
            why = self._plausible(s, cum)
            if why and not self._plausible_again(s, cum):
                self.implausible += 1
                self.rejection_texts[0 if self.implausible == 1 else 1] = f"period {s.k}: {why}"
                faults |= FAULT_ENC_REJECTED
                self._raise(BaseFault(SRC_FEEDBACK_IMPLAUSIBLE, AXIS_BASE, text=f"feedback rejected: {why}",
                                      blocking=False))
                continue
            if why:
                self.recovered += 1
                self._fb_history.clear()      # the references before the jump are of the old stream
                self._raise(BaseFault(SRC_FEEDBACK_IMPLAUSIBLE, AXIS_BASE, code=1, blocking=False,
                                      text="feedback plausible again: it has followed the commands for "
                                           f"{(s.k - self._chain[0].k) * self.period_s:.2f} s since it was rejected"))
            self._chain = None
            self._fb, self._fb_cum = s, cum
            h = self._fb_history
            h.append((s, cum))
            if len(h) > 64:
                del h[:32]
            if self.audit is not None:
                self.audit.extend(s.sources)
        return faults

    # -- a second sender -------------------------------------------------------------------------
    def _own_id_frame(self, fid: int, msg: can.Message, k: int) -> None:
        key = (fid, bytes(msg.data))
        q = self._sent_recent.get(key)
        if q:                                # ours, echoed back by the bus: its oldest send
            q.popleft()
            if not q:
                del self._sent_recent[key]
            return
        self.foreign_frames += 1
        self.foreign_by_id[fid] = self.foreign_by_id.get(fid, 0) + 1
        self._foreign_id = fid
        if fid in self._stop_on_foreign:
            self._foreign_k = max(self._foreign_k, k)
        else:
            self._foreign_report_k = max(self._foreign_report_k, k)

    def note_sent(self, msgs: list[can.Message]) -> None:
        """Frames this node put on the bus (the tick's, and any the shell sends again): their echo
        is not a second sender."""
        own, recent, log, k = self._own_tx_ids, self._sent_recent, self._sent_log, self.k
        for m in msgs:
            if m.arbitration_id in own:
                key = (m.arbitration_id, bytes(m.data))
                self._sent_seq += 1
                q = recent.get(key)
                if q is None:
                    q = recent[key] = collections.deque()
                q.append(self._sent_seq)
                log.append((k, self._sent_seq, key))

    def _expire_sent(self, k: int) -> None:
        log, recent, old = self._sent_log, self._sent_recent, k - self._echo_window
        while log and log[0][0] <= old:
            _, seq, key = log.popleft()
            q = recent.get(key)
            if q and q[0] == seq:            # no echo came for it
                q.popleft()
                if not q:
                    del recent[key]

    def _foreign_fault(self, k: int) -> BaseFault | None:
        """The foreign-sender fault of this tick: blocking while frames on a command ID keep coming
        (and FOREIGN_HOLD_S after), a report only on the report IDs or an authenticated command."""
        active = k - self._foreign_k <= self._foreign_hold
        if active != self._foreign_active:
            self._foreign_active = active
            self.notices.append(
                f"period {k}: another node is sending on the controller's command ID 0x{self._foreign_id:03X} "
                f"({self.foreign_frames} foreign frames so far): stopping the base and sending no motion"
                if active else f"period {k}: no foreign frame for {FOREIGN_HOLD_S:g} s: driving again")
        fid, n = self._foreign_id, min(255, self.foreign_frames)
        if active:
            return BaseFault(SRC_FOREIGN_SENDER, AXIS_NONE, fid, n,
                             f"foreign sender on 0x{fid:03X}: {self.foreign_frames} frames this controller did not send")
        if k - self._foreign_report_k <= self._foreign_hold:
            return BaseFault(SRC_FOREIGN_SENDER, AXIS_NONE, fid, n, blocking=False,
                             text=f"foreign sender on 0x{fid:03X} (a report ID or an authenticated command): "
                                  f"{self.foreign_frames} frames this controller did not send")
        return None

    def _expire_unauthenticated(self, k: int) -> None:
        """A GOAL whose authenticator did not follow by the next tick is rejected (its sender had no key)."""
        for payload, k0 in list(self._pending_goal_k.items()):
            if k0 < k:
                del self._pending_goal_k[payload]
                if self._pending_goals.pop(payload, None) is not None and self._goal_auth_failed_k < k0:
                    self.auth_failures += 1
                    self._reject_goal(GOAL_NOT_AUTHENTIC, "a GOAL came without a valid authenticator")

    def _bus_error_frame(self, msg: can.Message, k: int) -> None:
        """What the CAN controller says about the bus (SocketCAN error frames, ``can_db.errframe``):
        counted by kind; bus-off and error-passive stop the robot (``FAULT_BUS_STATE``) until the
        controller reports error-active again (or restarted), and then until fresh base feedback has
        arrived: commands resume only as fresh ones."""
        e = errframe.decode(msg)
        self.error_frames[e.kind] = self.error_frames.get(e.kind, 0) + 1
        state = e.state
        if state is None or state == self.bus_state:
            return
        before, self.bus_state = self.bus_state, state
        if state == errframe.BUS_OFF:
            self.bus_off_events += 1
        elif state == errframe.PASSIVE:
            self.bus_passive_events += 1
        if state in (errframe.BUS_OFF, errframe.PASSIVE):
            self._bus_last_bad = SRC_BUS_OFF if state == errframe.BUS_OFF else SRC_BUS_PASSIVE
            self._bus_back_k = -1
        elif before in (errframe.BUS_OFF, errframe.PASSIVE):
            self._bus_back_k = k     # back: fresh feedback from a later period is asked for
        self.notices.append(f"period {k}: the CAN controller is {state} (was {before}): {e.describe()}"
                            + ("; the robot stops" if state in (errframe.BUS_OFF, errframe.PASSIVE) else
                               "; commands resume with fresh feedback" if self._bus_back_k == k else ""))

    def _bus_state_fault(self, fb) -> BaseFault | None:
        """The stop the bus state asks for, or None."""
        if self.bus_state == errframe.BUS_OFF:
            return BaseFault(SRC_BUS_OFF, AXIS_NONE, code=self.bus_off_events & 0xFF,
                             text="the CAN controller is bus-off (restart-ms, or ip link set can0 down/up)")
        if self.bus_state == errframe.PASSIVE:
            return BaseFault(SRC_BUS_PASSIVE, AXIS_NONE, code=self.bus_passive_events & 0xFF,
                             text="the CAN controller is error-passive (wiring, termination, bitrate)")
        if self._bus_back_k >= 0:
            if fb is not None and fb.k > self._bus_back_k:
                self._bus_back_k = -1
                return None
            return BaseFault(self._bus_last_bad, AXIS_NONE, state=1,
                             text="the bus is back; waiting for fresh feedback from the base")
        return None

    # -- one period -----------------------------------------------------------------------------
    def tick(self, overrun: bool = False, bus_error: bool = False, emit=None) -> list[can.Message]:
        """One period; the frames to send (with ``emit``, the command frames go to ``emit`` as soon as
        they are encoded and the rest is returned)."""
        rt = self.params.runtime
        k = self.k
        if self.auth is not None:
            self.auth.verifier.new_period()
        if self._pending_goal_k:
            self._expire_unauthenticated(k)
        faults = self._pending_faults | (FAULT_OVERRUN if overrun else 0) | (FAULT_BUS if bus_error else 0)
        self._pending_faults = 0
        if bus_error:
            self._raise(BaseFault(SRC_BUS_ERROR, AXIS_NONE, text="the bus is down or refusing frames", blocking=False))
        self._fill_periods(k)
        faults |= self._accept_feedback(k)
        health = self.base.health(k)
        if health is not None:
            faults |= FAULT_BASE if health.blocking else 0
        fb = self._fb
        if fb is None and k >= self._waiting_next_k:
            first, every = WAITING_NOTICE_S
            self.notices.append(f"period {k}: no feedback from the base for {k * self.period_s:.0f} s (profile "
                                f"{self.params.base.profile}, frames 0x"
                                + ", 0x".join(f"{i:03X}" for i in sorted(self.base.feedback_ids or self._base_ids))
                                + "): is the base (or plant_sim) running on this bus, at this bitrate?")
            self._waiting_next_k = k + max(1, round(every / self.period_s))
        elif fb is not None and self._waiting_next_k != self._waiting_first_k and not self._waiting_said_ok:
            self._waiting_said_ok = True
            self.notices.append(f"period {k}: feedback from the base arrived")
        stale: BaseFault | None = None     #: why the inputs are too old (CTRL_FAULT, when the base is fine)
        if fb is None or k - fb.k > self.stale_enc_ticks:
            faults |= FAULT_ENC_STALE
            if fb is not None:
                stale = BaseFault(SRC_FEEDBACK_LOST, self.base.feedback_axis(k),
                                  text=f"no valid base feedback for {(k - fb.k) * self.period_s:.2f} s")
        if self._parts and k > self._scan_first_k:
            self._complete_scan(partial=True)    # its other parts did not come within a period
        if self.params.controller.perception == "ranges" and (
                self._scan is None or k - self._scan_tick > rt.stale_range_periods):
            faults |= FAULT_RANGE_STALE
            if stale is None and self._scan is not None:
                stale = BaseFault(SRC_RANGES_LOST, AXIS_NONE,
                                  text=f"no range scan for {(k - self._scan_tick) * self.period_s:.2f} s")
        if self._overloaded(k):
            faults |= FAULT_OVERLOAD
            self.overload_ticks += 1
            n = self._overload_window - len(self._tick_ks)
            stale = BaseFault(SRC_OVERLOAD, AXIS_NONE, code=min(255, n),
                              text=f"overload: {n} of the last {self._overload_window} deadlines got no tick")
        if self._sent_log:
            self._expire_sent(k)
        foreign = self._foreign_fault(k) if self.foreign_frames else None
        if foreign is not None:
            if foreign.blocking:
                faults |= FAULT_FOREIGN
                self.foreign_ticks += 1
                stale = foreign          # it is the cause of the stop: CTRL_FAULT names it
            elif k > self._fault_until or self._fault is None or self._fault.source == SRC_FOREIGN_SENDER:
                self._raise(foreign)
        if self.bus_state != errframe.ACTIVE and self.bus_state != errframe.WARNING or self._bus_back_k >= 0:
            bus = self._bus_state_fault(fb)
            if bus is not None:
                faults |= FAULT_BUS_STATE
                self.bus_state_ticks += 1
                stale = bus          # the cause of the stop: CTRL_FAULT names it
        if self.auth is not None and (why := self.auth.failure):
            # a freshness state that cannot be written: nothing accepted above the ceiling on disk and no
            # block reserved, so go no further on what was accepted before; it clears once a write succeeds
            faults |= FAULT_FRESHNESS
            self.freshness_ticks += 1
            self.freshness_error = self.freshness_error or why
            stale = BaseFault(SRC_FRESHNESS, AXIS_NONE, text=f"the freshness state cannot be written: {why}")
        stop = bool(faults & STOPPING)
        ranges = self._scan if self._scan_new else None
        if ranges is not None and self.audit is not None and not stop:
            self.audit.extend(self._scan_msgs)
        self._scan_new = False
        ticks_l, ticks_r = (fb.ticks_left, fb.ticks_right) if fb is not None else (0, 0)
        clock = self.clock
        t_step = clock() if clock is not None else 0.0
        res = step(self.params, self.state, Inputs(ticks_l, ticks_r, ranges, self.oracle, self._goal, stop,
                                                   fb is not None), self.period_s)
        if clock is not None:
            self.step_hist.add(clock() - t_step)
        self._goal = None
        if not (math.isfinite(res.command.left_rad_s) and math.isfinite(res.command.right_rad_s)):
            # never put a NaN/inf on the bus (it would not encode, and the loop would die): stop the
            # wheels and say so; the state keeps what the core returned, so the fault persists
            # until the core produces finite commands again
            res = dataclasses.replace(res, command=ZERO)
            faults |= FAULT_NONFINITE
        self.state, self.last = res.state, res
        cmd = res.command
        # the command first (and out at once with ``emit``): it is what the base waits for; the
        # bookkeeping and the report frames after it do not delay it
        if faults & FAULT_FOREIGN:
            out = self.base.lockout_frames(k)
            cmd = ZERO
        else:
            out = self.base.command(cmd.left_rad_s, cmd.right_rad_s, k, fb.seq if fb is not None else 0)
        self.note_sent(out)
        if emit is not None:
            emit(out)
            out = []
        n_noted = len(out)
        self._record_command(cmd.left_rad_s, cmd.right_rad_s)
        t = res.telemetry
        if overrun:
            self.overruns += 1
        # the fault CTRL_FAULT reports: a foreign sender or an overload (the cause of what else goes
        # wrong), the base's own (while it lasts), why the inputs are stale, else the latest transient one
        if faults & (FAULT_OVERLOAD | FAULT_FOREIGN | FAULT_FRESHNESS) or health is None:
            shown = stale if stale is not None else (self._fault if k <= self._fault_until else None)
        else:
            shown = health
        if self.records is not None:
            self.records.append(Record(k, t.mode, t.V, t.k1, t.v_m_s, t.omega_rad_s, cmd.left_rad_s,
                                       cmd.right_rad_s, t.theta_tilde, t.active_obstacle, t.events,
                                       t.saturated, t.x_m, t.y_m, t.V_bs, t.guarantee_void, faults,
                                       shown.source if shown is not None else SRC_NONE, t.setpoint_moved, res.work,
                                       t.supervisor, t.ttc_s, t.n_movers, t.still_s, t.hold))
        tick16 = k & 0xFFFF
        if k % rt.status_every == 0:
            # events and faults of skipped ticks are OR-ed into the next status sent, never lost
            self._status_events |= int(t.events)
            self._status_faults |= faults
            out.append(self.codec.encode(CtrlStatus(
                int(t.mode), int(t.phase), t.a, int(t.saturated), self._status_events & 0xF, int(t.guarantee_void),
                self._status_faults & 0x7FF, 255 if t.active_obstacle < 0 else t.active_obstacle % 255,
                self._scan_used, tick16), strict=False))
            self._status_events = self._status_faults = 0
        else:
            self._status_events |= int(t.events)
            self._status_faults |= faults
        key = None if shown is None else (shown.source, shown.axis, shown.code, shown.state)
        if key != self._fault_sent or k % self.fault_every == 0:
            if key != self._fault_sent and key is not None:
                self._fault_count += 1
                self.last_fault_text = shown.text  # type: ignore[union-attr]
            self._fault_sent = key
            out.append(self.codec.encode(CtrlFault(*(key or (SRC_NONE, AXIS_NONE, 0, 255)),
                                                   self._fault_count & 0xFF), strict=False))
        # the supervisor for movers: counted always (the stats), reported while it has something to say
        if t.supervisor:
            self.held_ticks += 1
        if t.supervisor == SUP_CORNERED:
            if (k - self._cornered_k) * self.period_s > 0.5:
                self.cornered_events += 1       # an episode: not cornered for half a second before
            self._cornered_k = k
        movers_now = bool(t.n_movers or t.supervisor)
        if self.telemetry and (movers_now or self._movers_said) and k % rt.telemetry_every == 0:
            self._movers_said = movers_now      # once more when it ends, then quiet
            ttc = t.ttc_s if t.ttc_s < 40.95 else 40.95
            closing = self.last.state.sup.closing_m_s
            out.append(self.codec.encode(CtrlMovers(
                t.supervisor, min(15, t.n_movers), ttc, 255 if self.last.state.sup.mover < 0 else self.last.state.sup.mover % 255,
                _clamp(closing, -5.12, 5.11), self.cornered_events & 0xFF,
                min(6553.5, self.held_ticks * self.period_s)), strict=False))
        self._sup_prev = t.supervisor
        # liveness: counted always (the stats), reported while the robot has been still a while
        if t.still_s == 0.0:
            self._still_excused = self._still_counted = False
        if t.hold == Hold.YIELD or t.hold == Hold.FAULT:
            self._still_excused = True
        if t.still_s >= STALL_S and not self._still_excused:
            if not self._still_counted:
                self.stalls += 1
                self._still_counted = True
            self.longest_stall_s = max(self.longest_stall_s, t.still_s)
        still_now = t.still_s >= PROGRESS_AFTER_S
        if self.telemetry and (still_now or self._progress_said) and k % self.progress_every == 0:
            self._progress_said = still_now
            st = self.last.state.route
            out.append(self.codec.encode(CtrlProgress(
                min(6553.5, t.still_s), t.hold, 255 if t.held_by < 0 else t.held_by % 255, t.dead_ends & 0xFF,
                min(15, len(st.tried)), int(st.escape), self.stalls & 0xFF, min(6553.5, self.longest_stall_s)),
                strict=False))
        if self.telemetry and k % rt.telemetry_every == 0:
            out.append(self.codec.encode(CtrlTelem(_clamp(t.theta_tilde, -3.1416, 3.1416), _clamp(t.k1, 0.0, 1310.7),
                                                   _clamp(t.V_bs, 0.0, 5.0)), strict=False))
            out.append(self.codec.encode(CtrlPose(_clamp(t.x_m, -524.287, 524.287), _clamp(t.y_m, -524.287, 524.287),
                                                  _clamp(t.theta_rad, -3.1416, 3.1416), min(t.n_obstacles, 255)),
                                         strict=False))
        if self.auth_goal:
            v = self.auth.verifier   # type: ignore[union-attr]
            for nonce in self._goal_requests:
                ans = v.challenge(self._goal_id, self._goal_fv_id, nonce, self.challenge_nonce(), k)
                if ans is not None:
                    out.append(self.codec.encode(Challenge("GOAL", *ans)))
                else:
                    self.goal_requests_dropped += 1
            self._goal_requests.clear()
            if v.challenges.get(self._goal_id):
                v.expire_challenges(k)
        self.note_sent(out[n_noted:])
        self.k += 1
        return out

    def zero_command(self) -> list[can.Message]:
        """What to send on exit, so the base stops at once, not after its timeout (ODrive: then IDLE)."""
        return self.base.stop_frames(self.k)

    def summary(self) -> dict:
        """Counters for the stats file: what was rejected, lost, implausible, and the base's state."""
        return {"malformed": self.malformed, "e2e_errors": self.e2e_errors, "lost_frames": self.lost_frames,
                "partial_scans": self.partial_scans, "goals_rejected": self.goals_rejected,
                "last_goal_rejection": self.last_goal_rejection,
                "goals_accepted": self.goals_accepted, "last_goal": self.last_goal,
                "feedback_implausible": self.implausible, "feedback_recovered": self.recovered,
                "feedback_rejections": [t for t in self.rejection_texts if t],
                "auth_failures": self.auth_failures
                + (self.auth.verifier.rejected_mac + self.auth.verifier.rejected_stale if self.auth else 0),
                "auth_unpaired": self.auth.verifier.unpaired if self.auth else 0,
                "goal_challenges": ({"opened": self.auth.verifier.challenges_opened,
                                     "closed_unused": self.auth.verifier.challenges_dropped,
                                     "requests_dropped": self.goal_requests_dropped,
                                     "refused_unchallenged": self.auth.verifier.unchallenged}
                                    if self.auth_goal else None),
                "auth_over_budget": self.auth.verifier.over_budget if self.auth else 0,
                "freshness": ({"writes": self.auth.store.writes, "write_failures": self.auth.store.failures,
                               "refused_above_ceiling": self.auth.verifier.rejected_ceiling,
                               "stopped_s": round(self.freshness_ticks * self.period_s, 6),
                               "first_error": self.freshness_error}
                              if self.auth is not None and self.auth.store is not None else None),
                "faults_raised": self._fault_count, "last_fault": self.last_fault_text, "base": self.base.summary(),
                "stale_samples": self.stale_samples, "missed_deadlines": self.missed,
                "overload_ticks": self.overload_ticks, "foreign_frames": self.foreign_frames,
                "foreign_by_id": {f"0x{i:03X}": n for i, n in sorted(self.foreign_by_id.items())},
                "foreign_ticks": self.foreign_ticks, "supervisor_held_s": round(self.held_ticks * self.period_s, 6),
                "cornered_events": self.cornered_events,
                "stalls": self.stalls, "longest_stall_s": round(self.longest_stall_s, 6),
                "receive_errors": dict(sorted(self.receive_errors.items())),
                "bus": {"state": self.bus_state, "error_frames": dict(sorted(self.error_frames.items())),
                        "bus_off_events": self.bus_off_events, "passive_events": self.bus_passive_events,
                        "stopped_s": round(self.bus_state_ticks * self.period_s, 6)},
                "core": _core_build()}
