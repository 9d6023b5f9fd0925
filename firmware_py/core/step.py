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
  exponential decay of eq. 12 no longer holds: ``guarantee_void`` is raised for that switch. The
  same when its set-point moves after t_s (perception revises the obstacle being orbited, a group
  gains a member, a new goal arrives during attraction): θ_d then jumps by what the revision moved
  it, which eq. 12 knows nothing of. Each tick of a pending switch compares θ_d with the one the
  switch's own set-point gives at the same pose; a difference above ``setpoint_moved_tol_rad``
  raises ``setpoint_moved`` and ``guarantee_void``.
- Obstacles are the tracks, walls and groups of ``avoidance.obstacles``; an obstacle with a
  terminal margin (target inside its nominal R_cl) adapts k1 for t_min = epsilon_eff / v_max.
"""

from __future__ import annotations

try:
    import cython
except ImportError:  # without Cython: its pure-Python mode's names, doing nothing
    from firmware_py.core import _cython as cython  # type: ignore[no-redef]

import dataclasses
import math

from firmware_py.core import control_law, gain, kinematics, route, supervisor
from firmware_py.core.attraction import omega_r_attraction, target_distance, theta_tilde_attraction
from firmware_py.core.avoidance import limit_cycle
from firmware_py.core.avoidance import obstacles as obstacles_mod
from firmware_py.core.avoidance.obstacles import Obstacle
from firmware_py.core.geometry import Circle, Pose, wrap_angle
from firmware_py.core.gain import Adaptation, GainState
from firmware_py.core.odometry import Odometry, integrate_arc, sample
from firmware_py.core.route import PLAN_DEAD_END, PLAN_NEXT, PLAN_NONE, RouteState
from firmware_py.params import Params
from firmware_py.core.perception import (PerceptionState, Track, free_rays, hit_points, near_points, near_reach_m, oracle_tracks,
                                        outside_trails, perceive, predicted, suspect_of_late)
from firmware_py.core.selection import AVOIDING, Behaviour, select
from firmware_py.core.telemetry import Event, Hold, Mode, Phase, Telemetry
from firmware_py.core.work import Work

SWITCH_EVENTS = Event.CONTROLLER_SWITCH | Event.OBSTACLE_SWITCH | Event.PHASE_SWITCH
_SWITCH_MASK = int(SWITCH_EVENTS)   # tested as a plain int: IntFlag's & runs Python code each tick


@cython.dataclasses.dataclass(frozen=True)
@cython.cclass
class Target:
    """The goal: centre (x_T, y_T) and radius R_T, metres."""

    x_m: float
    y_m: float
    radius_m: float


@cython.dataclasses.dataclass(frozen=True)
@cython.cclass
class Inputs:
    """Everything sampled at tick k. Ranges >= the beam's max range mean 'no echo'; ``ranges_m = None``
    means no new scan arrived since the last tick (range sensors are often slower than the loop)."""

    ticks_left: int
    ticks_right: int
    ranges_m: tuple[float, ...] | None = ()
    obstacles: tuple = ()                #: true circles and walls (Shape), only with perception = "oracle"
    goal: Target | None = None           #: a goal received at this tick, if any
    fault: bool = False                  #: the runtime found the inputs stale or invalid
    #: False while no wheel feedback has arrived yet: the ticks are placeholders, and odometry starts
    #: from the first real sample (the start pose is where the robot is then, whatever the base's
    #: counters read: a restarted controller's base keeps counting from where it was)
    ticks_valid: bool = True


@cython.dataclasses.dataclass(frozen=True)
@cython.cclass
class WheelCommand:
    left_rad_s: float
    right_rad_s: float


ZERO = WheelCommand(0.0, 0.0)


@cython.dataclasses.dataclass(frozen=True)
@cython.cclass
class Progress:
    """Progress towards the goal (``ControllerState.progress``; the step updates it): the dead-end
    window and the liveness record."""

    #: dead-end detection: the nearest the robot has come to the aim since ``window_tick``, and
    #: where it stood then (a dead end within ``stuck_radius_m`` of it held the robot in place)
    best_m: float = math.inf
    window_tick: int = 0
    window_xy: tuple[float, float] = (0.0, 0.0)
    #: the direction rule reversed (toggled at each dead end, reset by a new goal)
    reverse: bool = False
    #: liveness: where the robot has stayed within ``STILL_RADIUS_M`` of since tick ``still_tick``
    #: (with a goal), and the dead ends met since the goal arrived
    still_xy: tuple[float, float] = (0.0, 0.0)
    still_tick: int = 0
    dead_ends: int = 0


@cython.dataclasses.dataclass(frozen=True)
@cython.cclass
class ControllerState:
    """Everything the step carries from one tick to the next, by concern: each part is owned by the
    module that updates it (``odometry``, ``gain``, ``perception``, ``route``; ``progress`` and the
    behaviour by the step itself)."""

    tick: int
    odometry: Odometry
    target: Target | None
    gain: GainState
    #: the behaviour run at the last tick (action selection: ``selection.select``) and the command sent
    mode: Mode = Mode.IDLE
    active: int = -1
    a: int = 0
    phase: Phase = Phase.NONE
    wheels: tuple[float, float] = (0.0, 0.0)
    obstacles: tuple[Obstacle, ...] = ()   #: the tracks as avoidance sees them (groups, margins)
    #: the supervisor's last decision (``supervisor.Decision``): go on, yield, evade, cornered
    sup: supervisor.Decision = supervisor.Decision()
    perception: PerceptionState = PerceptionState()
    route: RouteState = RouteState()
    progress: Progress = Progress()


#: the most unreached sub-targets the route memory keeps (bounded work per tick)
TRIED_MAX = 8
#: liveness: within this of one place the robot is still (the trace's stall class, hil.failures, uses
#: the same), and a command at most this fast is no motion (a contact's ``robot_at_rest`` too)
STILL_RADIUS_M = 0.05
STILL_SPEED_M_S = 0.02
#: turning on the spot: |omega| above this with v at rest (rad/s)
STILL_TURN_RAD_S = 0.05
#: an escape held by the caps towards its sub-target heads the nearest way (in steps of this, rad,
#: on a fixed grid so the set-point stays put while the robot turns) that the caps let it go at
#: least FREE_SPEED_RATIO v_max; and back towards the sub-target once that way is as free
FREE_HEADING_STEP_RAD = math.pi / 12.0
FREE_HEADING_STEPS = 6
FREE_SPEED_RATIO = 0.25


@cython.dataclasses.dataclass(frozen=True)
@cython.cclass
class StepResult:
    state: ControllerState
    command: WheelCommand
    telemetry: Telemetry
    #: the step's work units by part (``work.PARTS``): its cost, counted the same on every machine
    work: tuple[int, ...] = (0, 0, 0, 0, 0)


#: what a route plan is for: the way out of a dead end, or the next sub-target after one was reached


def initial_state(params: Params, pose: Pose = Pose(0.0, 0.0, 0.0), target: Target | None = None) -> ControllerState:
    """State before the first tick: the pose odometry starts from, and the goal if known."""
    return ControllerState(0, Odometry(pose), target, GainState(params.controller.k1_nominal))


def with_parts(state: ControllerState, **changes) -> ControllerState:
    """``state`` with fields replaced, a part's as a dict of its own fields (for tests and tools that
    set a state up: ``with_parts(st, route=dict(aim=(1.0, 0.0)), tick=5)``)."""
    parts = {k: dataclasses.replace(getattr(state, k), **v) for k, v in changes.items() if isinstance(v, dict)}
    return dataclasses.replace(state, **{**changes, **parts})


@cython.locals(prog=Progress, pose=Pose)
def _still(prog: Progress, pose: Pose, k: int, goal: bool) -> tuple[tuple[float, float], int]:
    """Where the robot has been still since, and since when: a new place once it is more than
    ``STILL_RADIUS_M`` from the last one, or when there is no goal to be still with."""
    sx, sy = prog.still_xy
    if not goal or (pose.x - sx) ** 2 + (pose.y - sy) ** 2 > STILL_RADIUS_M * STILL_RADIUS_M:
        return (pose.x, pose.y), k
    return prog.still_xy, prog.still_tick


@cython.locals(state=ControllerState, odo=Odometry, pose=Pose, g=GainState, rs=RouteState, prog=Progress,
               ps=PerceptionState)
def _stopped(state: ControllerState, mode: Mode, odo: Odometry, target: Target | None,
             tracks: tuple[Track, ...], next_id: int, d: float, obstacles: tuple[Obstacle, ...] = (),
             seen: frozenset | None = None, work: Work | None = None, period_s: float = 0.0) -> StepResult:
    # a stop is not a dead end: the progress window restarts when the robot moves again (and a
    # route plan under way is dropped: the next dead end asks again from where the robot is then);
    # the switch's pending guarantee, the near hits and the scans' history are let go
    k = state.tick
    pose = odo.pose
    g, rs, prog = state.gain, state.route, state.progress
    waiting = mode == Mode.SAFE_STOP and target is not None     # still with a goal: for a fault
    still_xy, still_tick = _still(prog, pose, k, waiting)
    dead_ends = prog.dead_ends if waiting else 0
    ps = state.perception
    seen = rs.seen if seen is None else seen
    # a part already as the stop leaves it is kept (the same values, one object fewer a tick)
    new = ControllerState(k + 1, odo, target,
                          g if not (g.recovering or g.guarantee_void or g.moved) and g.sp_ref is None
                          else GainState(g.k1, g.V_prev, g.V_bs, g.V_target), mode,
                          obstacles=obstacles,
                          perception=ps if (tracks is ps.tracks and next_id == ps.next_track_id and not ps.near
                                            and not ps.near_cells and not ps.free and not ps.rays_hist
                                            and ps.conts is None)
                          else PerceptionState(tracks, next_id),
                          route=rs if (seen is rs.seen and rs.plan is None and rs.plan_for == PLAN_NONE
                                       and not rs.plan_held and rs.plan_units == 0 and not rs.escape)
                          else RouteState(seen, rs.aim, memory=rs.memory, tried=rs.tried),
                          progress=Progress(prog.best_m, k + 1, (pose.x, pose.y), prog.reverse, still_xy,
                                            still_tick, dead_ends))
    tel = Telemetry(k, mode, -1, 0, Phase.NONE, 0.0, 0.0, g.k1, g.V_bs, Event.NONE, False, False,
                    d, 0.0, 0.0, pose.x, pose.y, pose.theta, len(tracks),
                    still_s=(k - still_tick) * period_s, hold=Hold.FAULT if waiting else Hold.NONE,
                    dead_ends=dead_ends)
    return StepResult(new, ZERO, tel, work.parts() if work is not None else (0, 0, 0, 0, 0))


@cython.locals(state=ControllerState, inputs=Inputs, target=Target, odo=Odometry, pose=Pose, ps=PerceptionState,
               rs=RouteState, prog=Progress, g=GainState, ad=Adaptation)
def step(params: Params, state: ControllerState, inputs: Inputs, period_s: float) -> StepResult:
    """One control period. See the module docstring for the order of operations."""
    robot, c = params.robot, params.controller
    k = state.tick
    work = Work()
    ps, rs, prog = state.perception, state.route, state.progress
    odo = sample(state.odometry, inputs.ticks_left, inputs.ticks_right, inputs.ticks_valid, robot)
    pose = odo.pose
    new_goal = inputs.goal is not None and inputs.goal != state.target
    target = inputs.goal if inputs.goal is not None else state.target

    if inputs.fault:
        return _stopped(state, Mode.SAFE_STOP, odo, target, ps.tracks, ps.next_track_id, 0.0,
                        state.obstacles, period_s=period_s)

    avoiding = state.mode in AVOIDING
    obstacles = state.obstacles
    scanned = c.perception == "ranges" and inputs.ranges_m is not None
    rays = free_rays(pose, inputs.ranges_m, robot) \
        if scanned and inputs.ranges_m and (c.unseen_end_m > 0.0 or c.movers) else None
    rays_hist = ps.rays_hist
    if rays is not None and c.movers:
        keep_after = k - c.mover_window_s / period_s
        rays_hist = tuple(e for e in rays_hist if e[0] >= keep_after) + ((k, pose.theta, rays),)
    static_hits: tuple | None = None
    vacated: tuple = ()
    if c.perception == "oracle":
        tracks, next_id = oracle_tracks(inputs.obstacles, k), ps.next_track_id
    elif inputs.ranges_m is None:
        # between scans: each mover where its estimate puts it now (the static tracks as they were)
        tracks, next_id = predicted(ps.tracks, k, period_s), ps.next_track_id
    else:
        active = obstacles_mod.find(obstacles, state.active) if avoiding else None
        per = perceive(ps.tracks, ps.next_track_id, pose, inputs.ranges_m, robot, c, k, period_s,
                       keep_id=active.members if active is not None else -1, work=work, history=rays_hist,
                       rays=rays)
        tracks, next_id, static_hits, vacated = per.tracks, per.next_id, per.static_hits, per.vacated
    seen = frozenset() if new_goal else rs.seen   # the memory is a goal's: bounded by one exploration
    free = ps.free
    if rays is not None and c.unseen_end_m > 0.0:
        free = free[-1:] + (rays,)
    if c.route and scanned:
        # what the route remembers: the hits of no mover (a person's are no lasting obstacle), less
        # the hits free space has refuted since
        hits = static_hits if static_hits is not None else \
            [(x, y) for _, x, y in hit_points(pose, inputs.ranges_m, robot)]  # type: ignore[arg-type]  # scanned
        seen = route.remember(seen, hits, c.route_cell_m)
        if vacated:
            seen = route.forget(seen, vacated, c.route_cell_m)
    if target is None:
        return _stopped(state, Mode.IDLE, odo, None, tracks, next_id, 0.0, obstacles, seen, work)
    if tracks is not ps.tracks or new_goal or target != state.target or (tracks and not obstacles):
        obstacles = obstacles_mod.build(tracks, robot.robot_radius_m, c.epsilon_m, c.xi_m, c.terminal_clearance_m,
                                        (target.x_m, target.y_m), c.mover_epsilon_m)
        work.obstacles += len(tracks) * (len(tracks) + 1) // 2
    d = target_distance(pose, target.x_m, target.y_m)
    if d <= target.radius_m or (state.mode == Mode.GOAL_REACHED and not new_goal):
        return _stopped(state, Mode.GOAL_REACHED, odo, target, tracks, next_id, d, obstacles, seen, work)

    prev_mode = Mode.IDLE if new_goal and state.mode == Mode.GOAL_REACHED else state.mode
    prog_best, prog_tick, reverse, prog_xy = prog.best_m, prog.window_tick, prog.reverse, prog.window_xy
    aim = None if new_goal else rs.aim
    tried = () if new_goal else rs.tried
    dead_ends = 0 if new_goal else prog.dead_ends
    escape = rs.escape and not new_goal
    if new_goal:
        prog_best, prog_tick, reverse, prog_xy = math.inf, k, False, (pose.x, pose.y)
    aim_changed = False
    budget = max(1, int(c.route_work_per_s * period_s))
    if new_goal:
        plan, plan_for, plan_held = None, PLAN_NONE, False
    else:
        plan, plan_for, plan_held = route.resume(rs.plan, rs.plan_units), rs.plan_for, rs.plan_held
    memory = rs.memory
    if aim is not None and plan is None and seen and math.hypot(pose.x - aim[0], pose.y - aim[1]) <= c.route_reach_m:
        # a sub-target reached: the next one on a route planned from here (None: the target is in
        # sight); until the plan is done (most take one tick) the robot keeps to the reached one
        plan, plan_for = _new_plan(seen, pose, target, params, memory), PLAN_NEXT
        memory = plan.memory
    if plan is not None and plan_for == PLAN_NEXT:
        done, new_aim, _ = _work_plan(plan, budget, work, params)
        if done:
            aim, plan, plan_for = new_aim, None, PLAN_NONE
            aim_changed = True
            escape = _tried_near(tried, aim, c.route_tried_m)
            prog_best, prog_tick, prog_xy = math.inf, k, (pose.x, pose.y)
    ax, ay = (target.x_m, target.y_m) if aim is None else aim
    d_aim = d if aim is None else math.hypot(ax - pose.x, ay - pose.y)
    if d_aim < prog_best - c.trap_progress_m:
        prog_best, prog_tick, prog_xy = d_aim, k, (pose.x, pose.y)
    prev_beh = Behaviour(prev_mode, state.active, state.a, state.phase)
    # turning on the spot: the command sent last tick had v at rest and turned (selection.select)
    in_place = False
    if c.turn_latch:
        v_sent, omega_sent = kinematics.from_wheels(state.wheels[0], state.wheels[1], robot)
        in_place = abs(v_sent) <= STILL_SPEED_M_S and abs(omega_sent) > STILL_TURN_RAD_S
    # within near_aim_m of the point attracted to: only what hinders the straight way there engages
    near_goal = c.near_aim_m > 0.0 and d_aim <= c.near_aim_m
    if escape and aim is not None:
        # on the way out of a dead end that held the robot (see below): attraction to the sub-target
        beh = Behaviour(Mode.ATTRACTION)
    else:
        escape = False
        beh = select(pose, ax, ay, obstacles, prev_beh, params, reverse, in_place, near_goal)
        work.obstacles += len(obstacles)
    # held still with no progress and nothing to yield to (yielding restarts the window) for
    # stall_time_s: a dead end now, where the window would wait trap_time_s (the liveness rule:
    # 31 hard and 40 box runs of 1,000 at 20 Hz stood 5-23 s, mostly until the 12 s window ended)
    held = (c.stall_time_s > 0.0 and (k - max(prog_tick, prog.still_tick)) * period_s >= c.stall_time_s)
    dead_end = (((c.trap_time_s > 0.0 and (k - prog_tick) * period_s >= c.trap_time_s
                  and (beh.mode in AVOIDING or c.route)) or held) and plan is None)
    if dead_end and c.route and seen:
        # the plan comes first: worked from this tick on, its answer acted on when it is done
        plan, plan_for = _new_plan(seen, pose, target, params, memory), PLAN_DEAD_END
        memory = plan.memory
        plan_held = held or math.hypot(pose.x - prog_xy[0], pose.y - prog_xy[1]) <= c.stuck_radius_m
    answer = None
    if plan is not None and plan_for == PLAN_DEAD_END:
        done, new_aim, found = _work_plan(plan, budget, work, params)
        if done:
            answer, plan, plan_for = (new_aim, found), None, PLAN_NONE
    elif dead_end:
        answer = (None, False)                   # no route: the direction rule alone
    if answer is not None:
        # a dead end (a room's corner, a pocket the groups do not close): no progress for
        # trap_time_s while avoiding (or attracted, with the route: held by the speed cap beside
        # hits the model misses, hard 14547 at 20 Hz). Go round the other way: a reversed, and the side rule
        # reversed for the obstacles engaged from now on, until the next dead end. A switch of the
        # set-point like any other (the gain adapts; the switch record shows it). With ``route``,
        # a route round what the hits showed comes first (a sub-target); reversing is the fallback.
        # Held in place (within stuck_radius_m of where the window began: a room's corner, where
        # the cycles of its two walls lead into each other and the speed cap holds v = 0, hard 12878
        # at 20 Hz) the sub-target alone changes nothing: the obstacles the robot faces stay
        # engaged. With ``escape_turn`` it is attracted to the sub-target alone until it reaches it
        # (or the next dead end): first on the spot (v = 0, omega = k1 theta_tilde: eq. 12 with the
        # gain adapted at this switch) until it faces it, then driving, with the speed caps as the
        # only guard. The route's sub-target is in straight sight of the robot on the memory, at
        # least the route's inflation from every remembered hit; the caps keep
        # dc/dt >= -v_max c / epsilon towards anything else. Selecting again as soon as it faced
        # the sub-target engaged the obstacle beside it again (hard 12987 at 20 Hz: wedged at the
        # mouth of a gap narrower than the robot).
        escape = False
        dead_ends += 1
        new_aim, found = answer
        if aim is not None and c.route_tried_m > 0.0:
            tried = (tried + (aim,))[-TRIED_MAX:]     # the sub-target this dead end left unreached
        if found and new_aim is not None:
            aim, aim_changed = new_aim, True
            ax, ay = aim
            d_aim = math.hypot(ax - pose.x, ay - pose.y)
            prog_best, prog_tick, prog_xy = d_aim, k, (pose.x, pose.y)
            escape = (c.escape_turn and plan_held) or _tried_near(tried, aim, c.route_tried_m)
            beh = Behaviour(Mode.ATTRACTION) if escape else select(pose, ax, ay, obstacles, prev_beh, params,
                                                                    reverse, in_place)
        elif beh.mode in AVOIDING:
            reverse = not reverse
            prog_best, prog_tick, prog_xy = d_aim, k, (pose.x, pose.y)
            beh = Behaviour(beh.mode, beh.active, -beh.a, beh.phase, beh.events | Event.CONTROLLER_SWITCH)
        else:
            prog_best, prog_tick, prog_xy = d_aim, k, (pose.x, pose.y)
    if beh.mode == Mode.ATTRACTION and prev_mode in AVOIDING and not int(beh.events) & _SWITCH_MASK:
        beh = Behaviour(beh.mode, events=beh.events | Event.CONTROLLER_SWITCH)   # an escape turn began
    if aim_changed and not int(beh.events) & _SWITCH_MASK:
        # the attraction point (or the side of an obstacle's axis) changed: a set-point switch
        beh = Behaviour(beh.mode, beh.active, beh.a, beh.phase, beh.events | Event.CONTROLLER_SWITCH)

    work.caps += len(tracks)
    v_cap = control_law.clearance_speed_cap(pose.x, pose.y, pose.theta, [t.shape for t in tracks],
                                            robot.robot_radius_m, c.epsilon_m, c.v_max_m_s)
    shape_cap, point_cap = v_cap, math.inf
    near, near_cells = ps.near, ps.near_cells
    movers = [t for t in tracks if t.motion is not None] if c.movers else []
    # tracks that came into free space: possibly movers not known as such yet (their brake zone is a
    # fast mover's), for SUSPECT_HOLD_S after the last hits that did
    suspects = [t for t in tracks if suspect_of_late(t, k, period_s)] \
        if c.movers else []
    if tracks is not ps.tracks and (scanned or c.perception == "oracle"):
        # the speed cap's evidence: static hits only (a mover is the supervisor's), and none of
        # what a mover left where it has walked since it was first seen to move
        if movers:
            near, near_cells = outside_trails(near, near_cells, movers, robot.robot_radius_m)
            statics = tuple(t for t in tracks if t.motion is None)
        else:
            statics = tracks
        near, near_cells = near_points(near, near_cells, statics, pose.x, pose.y, near_reach_m(robot, c), work)
    point_stop = False
    conts = None
    if near:
        conts = control_law.Continuations.follow(ps.conts, near, free, c.unseen_end_m, work)
        point_cap = control_law.point_speed_cap(pose.x, pose.y, pose.theta, near, robot.robot_radius_m,
                                                c.epsilon_m, c.v_max_m_s, c.unseen_margin_m, c.unseen_end_m, free,
                                                conts, work)
        # the hits stop the robot (or hold it to a creep: within stall_slack_m of R_r + unseen, the
        # cap a point head-on gives), the model would not
        point_stop = point_cap <= c.v_max_m_s * c.stall_slack_m / c.epsilon_m < v_cap
        v_cap = min(v_cap, point_cap)
    t_min = params.t_min_s
    turning = False
    moving_sp = False
    if beh.mode == Mode.ATTRACTION:
        theta_tilde = theta_tilde_attraction(pose, ax, ay)
        sp: tuple = ("t", ax, ay)
        if escape and c.free_heading:
            ref = state.gain.sp_ref
            h = _free_heading(pose, ax, ay, tracks, near, free, conts, params, work,
                              ref[1] if ref is not None and ref[0] == "e" else None)
            if h is not None:
                # the caps hold the way to the sub-target shut (hits beside the robot it faces past):
                # the nearest way they leave open first (hard 10477 at 20 Hz: 70 s at v = 0 facing
                # a sub-target 0.46 m off, between two obstacles 2 cm from its margin)
                theta_tilde, sp = wrap_angle(h - pose.theta), ("e", h)
        if sp[0] == "e":
            # on the spot until the way the robot faces is open, then along it (the caps shift as
            # it turns: it need not face the grid's heading exactly). Open to half what the heading
            # was chosen for: the turn approaches it exponentially, so its cap there is reached
            # only in the limit (hard 10288 at 20 Hz stood 3.5 s facing it with a cap of 0.0999 m/s)
            if v_cap < 0.5 * c.v_max_m_s * FREE_SPEED_RATIO or abs(theta_tilde) > 0.5 * math.pi:
                v, turning = 0.0, True
            else:
                v = min(control_law.linear_velocity(theta_tilde, d, c), v_cap)
        elif escape and abs(theta_tilde) > c.escape_align_rad:
            v, turning = 0.0, True        # turning on the spot towards the sub-target first
        else:
            v = min(control_law.linear_velocity(theta_tilde, d, c), v_cap)
        omega_r = omega_r_attraction(v, theta_tilde, d_aim) if sp[0] == "t" else 0.0
        if escape and sp != state.gain.sp_ref and (sp[0] == "e" or (state.gain.sp_ref is not None
                                                                    and state.gain.sp_ref[0] == "e")) \
                and not int(beh.events) & _SWITCH_MASK:
            beh = Behaviour(beh.mode, beh.active, beh.a, beh.phase, beh.events | Event.CONTROLLER_SWITCH)
    else:
        o = obstacles_mod.find(obstacles, beh.active)
        assert o is not None   # select chose it from obstacles
        r_c = o.r_cl - c.xi_m if beh.phase == Phase.ATTRACTIVE else o.r_cl + c.xi_m
        if o.moving:
            # the cycle in the mover's frame (limit_cycle.moving_setpoint); its rate over the period
            # with the mover moved on is taken below
            _, theta_tilde = limit_cycle.moving_setpoint(pose, o.shape, r_c, beh.a, o.vx, o.vy, c.v_max_m_s)
            v = min(control_law.linear_velocity(theta_tilde, d, c), v_cap)
            omega_r = 0.0
            sp = ("m", o.shape, r_c, beh.a, o.vx, o.vy, k)
            moving_sp = True
        else:
            _, theta_tilde, omega_r_per_v = limit_cycle.setpoint(pose, o.shape, r_c, beh.a)
            v = min(control_law.linear_velocity(theta_tilde, d, c), v_cap)
            omega_r = v * omega_r_per_v
            sp = ("o", o.shape, r_c, beh.a)
        if o.terminal:
            t_min = o.epsilon_m / c.v_max_m_s
    sup = supervisor.Decision()
    if (movers or suspects) and c.supervisor:
        sup = _supervise(pose, theta_tilde, v, state, movers, tracks, near, params, work, period_s, suspects)
        if sup.state == supervisor.YIELD or sup.state == supervisor.CORNERED:
            # yield (the way ahead is a mover's) or cornered (none is free): at rest; turning on
            # the spot towards the set-point sweeps nothing
            v = 0.0
            if not moving_sp:
                omega_r = 0.0 if sp[0] == "o" else omega_r_attraction(0.0, theta_tilde, d_aim)
        elif sup.state == supervisor.EVADE:
            heading = wrap_angle(sup.heading + math.pi) if sup.reverse else sup.heading
            theta_tilde = wrap_angle(heading - pose.theta)
            cap = _travel_cap(pose, sup.heading, tracks, near, free, conts, params, work)
            v = min(c.v_max_m_s * max(0.0, math.cos(theta_tilde)), cap)
            if sup.reverse:
                v = -v
            omega_r = 0.0
            sp, moving_sp = ("e", heading), False
            fresh = state.mode != Mode.EVADE or state.sup.heading != sup.heading or state.sup.reverse != sup.reverse
            beh = Behaviour(Mode.EVADE, events=Event.CONTROLLER_SWITCH if fresh else Event.NONE)
    if beh.mode != Mode.EVADE and prev_mode == Mode.EVADE and not int(beh.events) & _SWITCH_MASK:
        beh = Behaviour(beh.mode, beh.active, beh.a, beh.phase, beh.events | Event.CONTROLLER_SWITCH)
    if sup.state != supervisor.GO:
        prog_best, prog_tick, prog_xy = d_aim, k, (pose.x, pose.y)   # yielding is no dead end
    V = 0.5 * theta_tilde * theta_tilde

    events = beh.events
    g = state.gain
    k1, V_bs, V_target, recovering, void = g.k1, g.V_bs, g.V_target, g.recovering, g.guarantee_void
    sp_ref, moved = g.sp_ref, g.moved
    if int(events) & _SWITCH_MASK:
        # A switch during the recovery of the previous one inherits its pending target, so a chain
        # of switches cannot ratchet the reference V(t_bs) upwards.
        V_bs = min(g.V_prev, g.V_target) if recovering else g.V_prev
        # the wheels still turn at the previous command's rate for part of the coming period
        # (gain.py: the carry-over); the command sent last tick is the best estimate of that rate
        omega_w = kinematics.from_wheels(state.wheels[0], state.wheels[1], robot)[1]
        ad = gain.adapt(c, V_bs, V, t_min, period_s, theta_tilde, omega_w - omega_r)
        k1, V_target, recovering, void = ad.k1, ad.V_target, V > ad.V_target, not ad.feasible
        sp_ref, moved = sp, False
    else:
        if recovering and not moved and sp_ref is not None:
            # has the set-point the switch adapted k1 for moved since? compare theta_d at this pose
            if sp != sp_ref:
                old = _sp_tilde(pose, sp_ref, sp, k, period_s, c.v_max_m_s)
                if old == math.inf or not abs(wrap_angle(theta_tilde - old)) <= c.setpoint_moved_tol_rad:
                    moved = void = True
        if recovering and V <= V_target:
            events |= Event.RECOVERED
            recovering = False
            if c.dynamic_gain_on:
                k1 = gain.nominal_k1(c, period_s)
    omega = control_law.angular_velocity(omega_r, k1, theta_tilde)
    if (c.setpoint_rate == "predicted" and v > 0.0) or moving_sp:
        # the set-point's rate over the coming period, not at its start: theta_d at the pose this
        # command leads to, minus theta_d now, over T. Then theta_tilde_{k+1} = (1 - k1 T) theta_tilde_k
        # holds for the held command (what the discrete gain designs for), also where the cycle's
        # curvature changes within the period (a wall's end, a group's vertex), and round a mover
        # that moves on meanwhile.
        nxt = integrate_arc(pose, v * period_s, omega * period_s)
        th_next = _sp_theta(nxt, sp, k + 1, period_s, c.v_max_m_s)
        omega_r = wrap_angle(th_next - (theta_tilde + pose.theta)) / period_s
        omega = control_law.angular_velocity(omega_r, k1, theta_tilde)

    if point_stop and c.stall_turn and not recovering and not turning and sup.state == supervisor.GO and \
            control_law.linear_velocity(theta_tilde, d, c) > 0.0:
        # held at v = 0 by hits the model misses while the control law would drive on: turn on the
        # spot until they are behind abeam (control_law.stall_turn). Not eq. 8b, so never while a
        # switch recovers (held at v = 0, omega = k1 theta_tilde still recovers it within t_min;
        # a turn then left a switch late, hard 10067 at 20 Hz). Only a turn after which the control
        # law would still drive: one it would undo at once is no way out (hard 10067 and 10033:
        # the set-point heading into a gap narrower than the robot; standing still, the dead-end
        # timer routes the robot out).
        turn = control_law.stall_turn(pose.x, pose.y, pose.theta, near, robot.robot_radius_m,
                                      c.unseen_margin_m, c.unseen_end_m, free, epsilon_m=c.epsilon_m,
                                      v_max_m_s=c.v_max_m_s, slack_m=c.stall_slack_m, conts=conts, work=work)
        if turn is not None and control_law.linear_velocity(wrap_angle(theta_tilde - turn), d, c) > 0.0:
            v, omega = 0.0, k1 * turn
    wl, wr = kinematics.to_wheels(v, omega, robot)
    wl, wr, saturated = kinematics.limit(wl, wr, state.wheels, period_s, robot)
    if saturated and recovering:
        void = True
    v_out, omega_out = kinematics.from_wheels(wl, wr, robot)
    still_xy, still_tick = _still(prog, pose, k, True)
    hold, held_by = Hold.NONE, -1
    if abs(v_out) <= STILL_SPEED_M_S:
        # why it does not move (the liveness report): the first that applies
        # (a cap before a turn: the stall turn and an escape's alignment turn because a cap holds v)
        if sup.state == supervisor.YIELD or sup.state == supervisor.CORNERED:
            hold = Hold.YIELD
        elif point_cap <= STILL_SPEED_M_S and point_cap <= shape_cap:
            hold = Hold.HITS
        elif shape_cap <= STILL_SPEED_M_S:
            hold, held_by = Hold.SHAPE, _holding_track(pose, tracks, params, work)
        elif abs(omega_out) > STILL_TURN_RAD_S:
            hold = Hold.TURN
        else:
            hold = Hold.LAW

    # a part nothing changed in is the same object (most ticks between scans change only the
    # odometry and the gain's V): fewer objects a tick, the same values
    plan_units = plan.units if plan is not None else 0
    new = ControllerState(k + 1, odo, target, GainState(k1, V, V_bs, V_target, recovering, void, sp_ref, moved),
                          beh.mode, beh.active, beh.a, beh.phase, (wl, wr), obstacles, sup,
                          ps if (tracks is ps.tracks and next_id == ps.next_track_id and near is ps.near
                                 and near_cells is ps.near_cells and free is ps.free and rays_hist is ps.rays_hist
                                 and conts is ps.conts)
                          else PerceptionState(tracks, next_id, near, near_cells, free, rays_hist, conts),
                          rs if (seen is rs.seen and aim is rs.aim and plan is rs.plan and plan_for == rs.plan_for
                                 and plan_held == rs.plan_held and plan_units == rs.plan_units and memory is rs.memory
                                 and tried is rs.tried and escape == rs.escape)
                          else RouteState(seen, aim, plan, plan_for, plan_held, plan_units, memory, tried, escape),
                          prog if (prog_best == prog.best_m and prog_tick == prog.window_tick
                                   and prog_xy is prog.window_xy and reverse == prog.reverse
                                   and still_xy is prog.still_xy and still_tick == prog.still_tick
                                   and dead_ends == prog.dead_ends)
                          else Progress(prog_best, prog_tick, prog_xy, reverse, still_xy, still_tick, dead_ends))
    tel = Telemetry(k, beh.mode, beh.active, beh.a, beh.phase, theta_tilde, V, k1, V_bs, events, saturated, void, d,
                    v_out, omega_out, pose.x, pose.y, pose.theta, len(tracks), moved, sup.state, sup.ttc_s,
                    len(movers), (k - still_tick) * period_s, hold, held_by, dead_ends)
    return StepResult(new, WheelCommand(wl, wr), tel, work.parts())


def _holding_track(pose: Pose, tracks: tuple[Track, ...], params: Params, work: Work) -> int:
    """The track whose shape gives the least speed cap (the one holding the robot), -1 if none."""
    robot, c = params.robot, params.controller
    best, best_id = math.inf, -1
    work.caps += len(tracks)
    for t in tracks:
        cap = control_law.clearance_speed_cap(pose.x, pose.y, pose.theta, [t.shape], robot.robot_radius_m,
                                              c.epsilon_m, c.v_max_m_s)
        if cap < best:
            best, best_id = cap, t.id
    return best_id


def _tried_near(tried: tuple[tuple[float, float], ...], aim: tuple[float, float] | None, reach_m: float) -> bool:
    """``aim`` is within ``reach_m`` of a sub-target a dead end found unreached."""
    if aim is None or reach_m <= 0.0:
        return False
    for x, y in tried:
        if math.hypot(aim[0] - x, aim[1] - y) <= reach_m:
            return True
    return False


#: the last try's inflation is the robot's radius less this many cells (half a cell's diagonal)
ROUTE_QUANT = 0.5 * math.sqrt(2.0)


def _route_tries(params: Params) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The inflations a plan searches with, in turn, and the goal's open radius for each: the full
    one first; when that closes every way (a pocket whose exits are narrower than the limit cycles
    like), the narrower one, then the robot's radius, then the robot's radius less the memory's
    quantisation (half a cell's diagonal: a hit is remembered by its cell, so a gap the robot fits
    through by up to that much on each side is closed at its radius; box 86 at 20 Hz: a 0.58 m
    passage between two obstacles, the only way out of a pocket, shuttled in until the limit)."""
    c = params.controller
    r = params.robot.robot_radius_m
    tries = (c.route_inflate_m, c.route_inflate_narrow_m, r, r - ROUTE_QUANT * c.route_cell_m) \
        if c.route_inflate_narrow_m > 0.0 else (c.route_inflate_m,)
    return tries, tuple(max(c.route_cell_m, inf + c.route_cell_m) for inf in tries)


def _new_plan(seen: frozenset, pose: Pose, target: Target, params: Params, memory) -> route.RouteJob:
    c = params.controller
    tries, goal_open = _route_tries(params)
    goal_open = tuple(max(target.radius_m, g) for g in goal_open)
    return route.RouteJob(seen, (pose.x, pose.y), (target.x_m, target.y_m), c.route_cell_m, tries, goal_open,
                          max_cells=c.route_max_cells, memory=memory)


def _work_plan(plan: route.RouteJob, budget: int, work: Work, params: Params
               ) -> tuple[bool, tuple[float, float] | None, bool]:
    """Work the plan for this tick (the memory's closed cells first, then the search): (done,
    sub-target (None: the target is in sight, or no route), route found)."""
    spent = 0
    while spent < budget and not plan.done:
        m = plan.memory_to_grow()
        spent += m.grow(budget - spent) if m is not None else plan.advance(budget - spent)
    work.route += spent
    if not plan.done:
        return False, None, False
    return (True, *_answer(plan, params))


def _answer(plan: route.RouteJob, params: Params) -> tuple[tuple[float, float] | None, bool]:
    c = params.controller
    if plan.result is None:
        return None, False
    path, blocked = plan.result
    point, at_end = route.subtarget(path, blocked, c.route_cell_m, c.route_lookahead_m, 2.0 * c.route_reach_m)
    return (None if at_end else point), True


def _route_aim(seen: frozenset, pose: Pose, target: Target, params: Params) -> tuple[tuple[float, float] | None, bool]:
    """(sub-target, route found) of a plan run to completion at once (tools and tests; the step
    works a plan off its budget instead)."""
    if not seen:
        return None, False
    plan = _new_plan(seen, pose, target, params, None)
    plan.run()
    return _answer(plan, params)


def _sp_theta(pose: Pose, sp: tuple, k: int, period_s: float, v_ref: float) -> float:
    """theta_d of a set-point at ``pose`` and tick ``k``: ("t", x, y) a point to attract to, ("o",
    shape, R_c, a) a static obstacle's cycle, ("m", shape, R_c, a, vx, vy, tick) a mover's (moved on
    from where it was at ``tick``), ("e", heading) an escape heading."""
    kind = sp[0]
    if kind == "t":
        return math.atan2(sp[2] - pose.y, sp[1] - pose.x)
    if kind == "o":
        return limit_cycle.setpoint(pose, sp[1], sp[2], sp[3])[0]
    if kind == "m":
        dt = (k - sp[6]) * period_s
        shape = limit_cycle.shifted(sp[1], sp[4] * dt, sp[5] * dt) if dt != 0.0 else sp[1]
        return limit_cycle.moving_setpoint(pose, shape, sp[2], sp[3], sp[4], sp[5], v_ref)[0]
    return sp[1]


def _sp_tilde(pose: Pose, sp_ref: tuple, sp: tuple, k: int, period_s: float, v_ref: float) -> float:
    """theta_tilde at ``pose`` of the switch's set-point ``sp_ref``, to compare with the current one
    ``sp``; inf when they are of different kinds (a different behaviour: certainly moved)."""
    if sp_ref[0] != sp[0]:
        return math.inf
    if sp[0] == "t":
        # as ever: the attraction point's direction, wrapped (the same arithmetic as before)
        return wrap_angle(math.atan2(sp_ref[2] - pose.y, sp_ref[1] - pose.x) - pose.theta)
    if sp[0] == "o":
        return limit_cycle.setpoint(pose, sp_ref[1], sp_ref[2], sp_ref[3])[1]
    return wrap_angle(_sp_theta(pose, sp_ref, k, period_s, v_ref) - pose.theta)


def _static_distance(tracks: tuple[Track, ...]):
    """x, y -> the distance from (x, y) to the nearest static track's surface (for the escape's run)."""
    from firmware_py.core.avoidance import shapes as shapes_mod
    statics = [t.shape for t in tracks if t.motion is None]

    def dist(x: float, y: float) -> float:
        best = math.inf
        for s in statics:
            if isinstance(s, Circle):
                dd = math.hypot(x - s.x, y - s.y) - s.radius
            else:
                dd = shapes_mod.distance(s.vertices, x, y) - s.radius_m
            if dd < best:
                best = dd
        return best
    return dist


def _supervise(pose: Pose, theta_tilde: float, v: float, state: ControllerState, movers: list[Track],
               tracks: tuple[Track, ...], near, params: Params, work: Work, period_s: float,
               suspects: list[Track] = ()) -> supervisor.Decision:  # type: ignore[assignment]
    """The supervisor's decision for the command the control law gives (supervisor.py)."""
    c, robot = params.controller, params.robot
    ms = tuple((t.circle.x, t.circle.y, t.circle.radius + robot.robot_radius_m, t.motion.vx, t.motion.vy,  # type: ignore[union-attr]
                t.id) for t in movers)
    sus = tuple(_suspect_disc(t, pose, robot.robot_radius_m, c.mover_max_speed_m_s) for t in suspects)
    omega_turn = 0.5 * robot.max_wheel_speed_rad_s * robot.wheel_radius_m * 2.0 / robot.track_width_m
    # how long from a mover appearing to the robot at rest: two periods, a scan, the wheels' ramp down
    # (from the faster of the speed now and the one commanded: supervisor.decide sizes its brake zone so)
    v_now = kinematics.from_wheels(state.wheels[0], state.wheels[1], robot)[0]
    ramp = max(abs(v_now), abs(v)) / (robot.max_wheel_accel_rad_s2 * robot.wheel_radius_m)
    react = 2.0 * period_s + 0.02 + ramp + c.wheel_lag_s
    return supervisor.decide(pose.x, pose.y, pose.theta, theta_tilde, v, max(state.gain.k1, c.k1_nominal), ms, state.sup,
                             c.yield_horizon_s, c.yield_margin_m, c.yield_accel_m_s2, c.v_max_m_s, omega_turn,
                             robot.robot_radius_m, near, _static_distance(tracks), c.yield_safe_s, work, v_now, react,
                             sus)


def _suspect_disc(t: Track, pose: Pose, robot_radius_m: float, speed: float) -> tuple[float, float, float, float, int]:
    """A suspect as the supervisor's brake zone sees it: (x, y, reach, assumed speed, id), a circle by
    its centre, a wall by its point nearest the robot."""
    if t.segment is None:
        best = (t.circle.x, t.circle.y, t.circle.radius + robot_radius_m, speed, t.id)
        gap = math.hypot(pose.x - t.circle.x, pose.y - t.circle.y) - best[2]
        # its newest hits where they are: a mover merged with an older track's points leaves the
        # fitted circle behind it (crowd 566 at 20 Hz: the circle's edge 0.16 m further than the
        # person's, a brake zone not entered, a contact with the robot moving)
        if len(t.ticks) == len(t.points):
            for (px, py), tk in zip(t.points, t.ticks):
                if tk == t.last_seen_tick:
                    g = math.hypot(pose.x - px, pose.y - py) - robot_radius_m
                    if g < gap:
                        gap, best = g, (px, py, robot_radius_m, speed, t.id)
        return best
    x1, y1, x2, y2 = t.segment
    ex, ey = x2 - x1, y2 - y1
    l2 = ex * ex + ey * ey
    u = 0.0 if l2 <= 0.0 else max(0.0, min(1.0, ((pose.x - x1) * ex + (pose.y - y1) * ey) / l2))
    return (x1 + u * ex, y1 + u * ey, robot_radius_m, speed, t.id)


def _free_heading(pose: Pose, ax: float, ay: float, tracks: tuple[Track, ...], near, free, conts,
                  params: Params, work: Work, prev: float | None = None) -> float | None:
    """An escape's way out when the caps hold the way to its sub-target shut: None if that way lets
    the robot go at least FREE_SPEED_RATIO v_max (or nothing nearer does), else the heading on the
    FREE_HEADING_STEP_RAD grid nearest to it, at most FREE_HEADING_STEPS steps to either side
    (left first at a tie), that does. ``prev``: the way taken so far, kept while it is open, and
    left for the sub-target only once that is open twice as much (hard 12111 at 20 Hz: the caps
    depend on the scans, which turn with the robot, and a way chosen afresh each tick flipped
    between the two for 100 s)."""
    c = params.controller
    want = c.v_max_m_s * FREE_SPEED_RATIO
    aim_dir = math.atan2(ay - pose.y, ax - pose.x)
    if _travel_cap(pose, aim_dir, tracks, near, free, conts, params, work) >= (want if prev is None else 2.0 * want):
        return None
    if prev is not None and _travel_cap(pose, prev, tracks, near, free, conts, params, work) >= want:
        return prev
    base = round(aim_dir / FREE_HEADING_STEP_RAD)
    off = aim_dir / FREE_HEADING_STEP_RAD - base     # the grid's nearest heading first, then outwards
    side = -1 if off < 0.0 else 1
    order = [0]
    for j in range(1, FREE_HEADING_STEPS + 1):
        order.append(side * j)
        order.append(-side * j)
    for j in order:
        h = wrap_angle((base + j) * FREE_HEADING_STEP_RAD)
        if _travel_cap(pose, h, tracks, near, free, conts, params, work) >= want:
            return h
    return None


def _travel_cap(pose: Pose, heading: float, tracks: tuple[Track, ...], near, free, conts, params: Params,
                work: Work) -> float:
    """The speed caps for travel along ``heading`` (an escape may go backwards): the static shapes
    and the static hits, as for the control law's own command."""
    c, robot = params.controller, params.robot
    cap = control_law.clearance_speed_cap(pose.x, pose.y, heading, [t.shape for t in tracks if t.motion is None],
                                          robot.robot_radius_m, c.epsilon_m, c.v_max_m_s)
    if near:
        cap = min(cap, control_law.point_speed_cap(pose.x, pose.y, heading, near, robot.robot_radius_m, c.epsilon_m,
                                                   c.v_max_m_s, c.unseen_margin_m, c.unseen_end_m, free, conts, work))
    return cap
