"""The control step: (state, inputs sampled at tick k, period T) -> (state', wheel command, telemetry).

A pure function: no clock, no randomness, no I/O. Same arguments, bit-identical results.

Order within one tick, which is also Fig. 3's "transition phase": odometry, perception, action
selection, set-point, switch detection, gain adaptation, and only then the command. The actuators
therefore never see a command computed with the pre-switch gain for the post-switch set-point.

Sampled-data choices (the paper is continuous-time):
- V(t_bs) is the last V measured before the switch, i.e. at tick k-1 under the old set-point.
- k1 is chosen per ``gain`` (see ``gain.py``); with ``dynamic_gain`` on ("auto": for the discrete
  gain only) it returns to ``k1_nominal`` at
  the first tick with V <= max(V(t_bs), V_min) (the paper's future work).
- When the command is cut by wheel-speed or acceleration limits while a switch is pending, the
  exponential decay of eq. 12 no longer holds: ``guarantee_void`` is raised for that switch.
"""

from __future__ import annotations

from firmware_py import control_law, gain, kinematics, limit_cycle
from firmware_py.attraction import omega_r_attraction, target_distance, theta_tilde_attraction
from firmware_py.frozen import frozen
from firmware_py.geometry import Circle, Pose
from firmware_py.odometry import update_odometry
from firmware_py.params import Params
from firmware_py.perception import Track, find_track, oracle_tracks, update_tracks
from firmware_py.selection import AVOIDING, Behaviour, select
from firmware_py.telemetry import Event, Mode, Phase, Telemetry

SWITCH_EVENTS = Event.CONTROLLER_SWITCH | Event.OBSTACLE_SWITCH | Event.PHASE_SWITCH
_SWITCH_MASK = int(SWITCH_EVENTS)   # tested as a plain int: IntFlag's & runs Python code each tick


@frozen
class Target:
    """The goal: centre (x_T, y_T) and radius R_T, metres."""

    x_m: float
    y_m: float
    radius_m: float


@frozen
class Inputs:
    """Everything sampled at tick k. Ranges >= the beam's max range mean 'no echo'; ``ranges_m = None``
    means no new scan arrived since the last tick (range sensors are often slower than the loop)."""

    ticks_left: int
    ticks_right: int
    ranges_m: tuple[float, ...] | None = ()
    obstacles: tuple[Circle, ...] = ()   #: true circles, used only with perception = "oracle"
    goal: Target | None = None           #: a goal received at this tick, if any
    fault: bool = False                  #: the runtime found the inputs stale or invalid


@frozen
class WheelCommand:
    left_rad_s: float
    right_rad_s: float


ZERO = WheelCommand(0.0, 0.0)


@frozen
class ControllerState:
    tick: int
    pose: Pose
    target: Target | None
    k1: float
    last_ticks: tuple[int, int] | None = None
    mode: Mode = Mode.IDLE
    active: int = -1
    a: int = 0
    phase: Phase = Phase.NONE
    V_prev: float = 0.0      #: V at the previous tick
    V_bs: float = 0.0        #: V(t_bs) of the latest switch
    V_target: float = 0.0    #: max(V(t_bs), V_min) the latest switch must get back under
    recovering: bool = False
    void: bool = False       #: the latest switch's guarantee no longer holds
    tracks: tuple[Track, ...] = ()
    next_track_id: int = 0
    wheels: tuple[float, float] = (0.0, 0.0)


@frozen
class StepResult:
    state: ControllerState
    command: WheelCommand
    telemetry: Telemetry


def initial_state(params: Params, pose: Pose = Pose(0.0, 0.0, 0.0), target: Target | None = None) -> ControllerState:
    """State before the first tick: the pose odometry starts from, and the goal if known."""
    return ControllerState(tick=0, pose=pose, target=target, k1=params.controller.k1_nominal)


def _stopped(state: ControllerState, mode: Mode, pose: Pose, ticks: tuple[int, int], target: Target | None,
             tracks: tuple[Track, ...], next_id: int, d: float) -> StepResult:
    new = ControllerState(state.tick + 1, pose, target, state.k1, ticks, mode, tracks=tracks, next_track_id=next_id,
                          V_prev=state.V_prev, V_bs=state.V_bs, V_target=state.V_target)
    tel = Telemetry(state.tick, mode, -1, 0, Phase.NONE, 0.0, 0.0, state.k1, state.V_bs, Event.NONE, False, False,
                    d, 0.0, 0.0, pose.x, pose.y, pose.theta, len(tracks))
    return StepResult(new, ZERO, tel)


def step(params: Params, state: ControllerState, inputs: Inputs, period_s: float) -> StepResult:
    """One control period. See the module docstring for the order of operations."""
    robot, c = params.robot, params.controller
    k = state.tick
    modulus = 1 << robot.encoder_counter_bits
    ticks = (inputs.ticks_left % modulus, inputs.ticks_right % modulus)
    pose = state.pose if state.last_ticks is None else update_odometry(state.pose, state.last_ticks, ticks, robot)[0]
    new_goal = inputs.goal is not None and inputs.goal != state.target
    target = inputs.goal if inputs.goal is not None else state.target

    if inputs.fault:
        return _stopped(state, Mode.SAFE_STOP, pose, ticks, target, state.tracks, state.next_track_id, 0.0)

    avoiding = state.mode in AVOIDING
    if c.perception == "oracle":
        tracks, next_id = oracle_tracks(inputs.obstacles, k), state.next_track_id
    elif inputs.ranges_m is None:
        tracks, next_id = state.tracks, state.next_track_id
    else:
        tracks, next_id = update_tracks(state.tracks, state.next_track_id, pose, inputs.ranges_m, robot, c, k,
                                        period_s, keep_id=state.active if avoiding else -1)
    if target is None:
        return _stopped(state, Mode.IDLE, pose, ticks, None, tracks, next_id, 0.0)
    d = target_distance(pose, target.x_m, target.y_m)
    if d <= target.radius_m or (state.mode == Mode.GOAL_REACHED and not new_goal):
        return _stopped(state, Mode.GOAL_REACHED, pose, ticks, target, tracks, next_id, d)

    prev_mode = Mode.IDLE if new_goal and state.mode == Mode.GOAL_REACHED else state.mode
    beh = select(pose, target.x_m, target.y_m, tracks, Behaviour(prev_mode, state.active, state.a, state.phase), params)

    v_cap = control_law.clearance_speed_cap(pose.x, pose.y, pose.theta, [t.circle for t in tracks],
                                            robot.robot_radius_m, c.epsilon_m, c.v_max_m_s)
    if beh.mode == Mode.ATTRACTION:
        theta_tilde = theta_tilde_attraction(pose, target.x_m, target.y_m)
        v = min(control_law.linear_velocity(theta_tilde, d, c), v_cap)
        omega_r = omega_r_attraction(v, theta_tilde, d)
    else:
        circle = find_track(tracks, beh.active).circle  # type: ignore[union-attr]  # select chose it from tracks
        rcl = limit_cycle.r_cl(circle, robot.robot_radius_m, c.epsilon_m)
        r_c = rcl - c.xi_m if beh.phase == Phase.ATTRACTIVE else rcl + c.xi_m
        _, theta_tilde, omega_r_per_v = limit_cycle.setpoint(pose, circle, r_c, beh.a)
        v = min(control_law.linear_velocity(theta_tilde, d, c), v_cap)
        omega_r = v * omega_r_per_v
    V = 0.5 * theta_tilde * theta_tilde

    events = beh.events
    k1, V_bs, V_target, recovering, void = state.k1, state.V_bs, state.V_target, state.recovering, state.void
    if int(events) & _SWITCH_MASK:
        # A switch during the recovery of the previous one inherits its pending target, so a chain
        # of switches cannot ratchet the reference V(t_bs) upwards.
        V_bs = min(state.V_prev, state.V_target) if recovering else state.V_prev
        ad = gain.adapt(c, V_bs, V, params.t_min_s, period_s)
        k1, V_target, recovering, void = ad.k1, ad.V_target, V > ad.V_target, not ad.feasible
    elif recovering and V <= V_target:
        events |= Event.RECOVERED
        recovering = False
        if c.dynamic_gain_on:
            k1 = gain.nominal_k1(c, period_s)
    omega = control_law.angular_velocity(omega_r, k1, theta_tilde)

    wl, wr = kinematics.to_wheels(v, omega, robot)
    wl, wr, saturated = kinematics.limit(wl, wr, state.wheels, period_s, robot)
    if saturated and recovering:
        void = True
    v_out, omega_out = kinematics.from_wheels(wl, wr, robot)

    new = ControllerState(k + 1, pose, target, k1, ticks, beh.mode, beh.active, beh.a, beh.phase, V, V_bs, V_target,
                          recovering, void, tracks, next_id, (wl, wr))
    tel = Telemetry(k, beh.mode, beh.active, beh.a, beh.phase, theta_tilde, V, k1, V_bs, events, saturated, void, d,
                    v_out, omega_out, pose.x, pose.y, pose.theta, len(tracks))
    return StepResult(new, WheelCommand(wl, wr), tel)
