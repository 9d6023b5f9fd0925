"""Action selection (Fig. 3, block AS): which behaviour, which obstacle, which direction and phase.

Rules (sec. II-B and ref. [13]), over the obstacles of ``avoidance.obstacles`` (circles, walls and
groups of obstacles the robot cannot pass between):
- the nearest (by distance to its edge) hindering obstacle within detection range is engaged;
- its direction a comes from the side of the robot -> target line a circle's centre lies on (for a
  wall or a group: the side where its extent leaves the target direction least), and is held for
  the whole avoidance episode; on a switch to another obstacle that the robot cannot pass between
  (R_cl regions overlap) a is kept, which is what prevents oscillating between two close
  obstacles and the dead end between them;
- attractive phase (R_c = R_cl - xi) until the robot passes the axis through the obstacle centre
  (a shape's skeleton point nearest the target) perpendicular to the line to the target, then
  repulsive (R_c = R_cl + xi);
- back to attraction once nothing hinders.
Hysteresis (``hinder_hysteresis_m``) is applied to engaging an obstacle and to switching from the
active obstacle to a nearer one, so a robot on a boundary does not chatter between set-points
(each chatter would be a switch event with its own gain adaptation).
"""

from __future__ import annotations

try:
    import cython
except ImportError:  # without Cython: its pure-Python mode's names, doing nothing
    from firmware_py.core import _cython as cython  # type: ignore[no-redef]

import math

from firmware_py.core.avoidance import limit_cycle, shapes
from firmware_py.core.avoidance import obstacles as obstacles_mod
from firmware_py.core.avoidance.obstacles import Obstacle
from firmware_py.core.avoidance.shapes import Shape
from firmware_py.core.geometry import Circle, Pose
from firmware_py.params import Params
from firmware_py.core.telemetry import Event, Mode, Phase

AVOIDING = (Mode.AVOIDANCE_ATTRACTIVE, Mode.AVOIDANCE_REPULSIVE)


@cython.dataclasses.dataclass(frozen=True)
@cython.cclass
class Behaviour:
    mode: Mode
    active: int = -1
    a: int = 0
    phase: Phase = Phase.NONE
    events: Event = Event.NONE


@cython.locals(o=Obstacle)
def candidates(obstacles: tuple[Obstacle, ...], x: float, y: float, target: tuple[float, float],
               robot_radius_m: float) -> list[Obstacle]:
    """The obstacles to choose from here: a usable group instead of its members, else the members."""
    G = obstacles_mod.GROUP_ID_BASE
    if not obstacles or obstacles[-1].id < G:   # groups come last: none here
        return list(obstacles)
    use = {o.id: obstacles_mod.usable(o, x, y, target, robot_radius_m) for o in obstacles if o.id >= G}
    return [o for o in obstacles if (use[o.id] if o.id >= G else not use.get(o.group, False))]


def choose_direction(pose: Pose, x_t: float, y_t: float, o: Obstacle) -> int:
    """a for a newly engaged obstacle: the paper's side rule for a circle; for a wall or a group the
    side where its R_cl extent, seen from the robot, deviates least from the target direction (so
    the robot does not orbit into the closed side of a group or the long way round a wall)."""
    if isinstance(o.shape, Circle):
        return limit_cycle.direction_from_side(pose, x_t, y_t, o.shape)
    return limit_cycle.direction_from_extent(pose, x_t, y_t, o.shape.vertices, o.r_cl)


@cython.locals(o=Obstacle, cc=Circle, sh=Shape)
def _edge(o: Obstacle, x: float, y: float) -> float:
    s = o.shape
    if isinstance(s, Circle):
        cc = s
        return math.hypot(cc.x - x, cc.y - y) - cc.radius
    sh = s
    return shapes.distance(sh.vertices, x, y) - sh.radius_m


@cython.locals(o=Obstacle, pose=Pose)
def frame_target(o: Obstacle, pose: Pose, x_t: float, y_t: float, params: Params) -> tuple[float, float]:
    """The target as ``o`` sees it: itself for a static obstacle, ``limit_cycle.relative_target`` for
    a mover (every test of the line robot -> target is then made in the mover's frame)."""
    if not o.moving:
        return x_t, y_t
    c = params.controller
    return limit_cycle.relative_target(pose.x, pose.y, x_t, y_t, o.vx, o.vy, c.v_max_m_s, c.mover_horizon_s)


@cython.locals(o=Obstacle, pose=Pose)
def _intrudes(o: Obstacle, pose: Pose, r_cl_m: float, v_ref: float) -> bool:
    """``limit_cycle.intrudes``; for a mover, with the velocity relative to it (at ``v_ref``)."""
    if not o.moving:
        return limit_cycle.intrudes(pose, o.shape, r_cl_m)
    s = o.shape
    assert isinstance(s, Circle)
    dx, dy = s.x - pose.x, s.y - pose.y
    return math.hypot(dx, dy) < r_cl_m and \
        dx * (v_ref * math.cos(pose.theta) - o.vx) + dy * (v_ref * math.sin(pose.theta) - o.vy) > 0.0


@cython.locals(o=Obstacle)
def _avoid(o: Obstacle, a: int, pose: Pose, x_t: float, y_t: float, events: Event,
           params: Params | None = None) -> Behaviour:
    if params is not None:
        x_t, y_t = frame_target(o, pose, x_t, y_t, params)
    if limit_cycle.passed_axis(pose, x_t, y_t, o.shape):
        return Behaviour(Mode.AVOIDANCE_REPULSIVE, o.id, a, Phase.REPULSIVE, events)
    return Behaviour(Mode.AVOIDANCE_ATTRACTIVE, o.id, a, Phase.ATTRACTIVE, events)


@cython.locals(pose=Pose, o=Obstacle, prev=Behaviour)
def select(pose: Pose, x_t: float, y_t: float, obstacles: tuple[Obstacle, ...], prev: Behaviour,
           params: Params, reverse: bool = False, in_place: bool = False, near_goal: bool = False) -> Behaviour:
    """The behaviour for this tick, with the switch events it implies relative to ``prev``.
    ``reverse``: after a dead end, a newly engaged obstacle is gone round the other way.
    ``in_place``: the robot is turning on the spot (the last command's v at rest); while avoiding,
    another obstacle's intrusion does not take the engagement then (see below).

    Candidates are the obstacles that hinder the path to the target and those the robot intrudes
    on (see ``limit_cycle.intrudes``). Intruded-on obstacles rank first: they are the ones the robot
    is about to hit, whatever the line to the target says. Then the nearest by edge distance.

    Intrusion is judged along the heading, which is where the robot goes only while it drives. A
    robot turning on the spot towards the engaged obstacle's set-point sweeps nothing; its heading
    passing a neighbour said "intrudes" and took the engagement, whose set-point turned it back,
    where the first one's did the same: a chatter of switches at v = 0 (hard 10297 at 20 Hz: 12 s
    of it, 3 ticks each way, between two posts 1 m apart). So while it turns in place only the
    engaged obstacle's own intrusion counts; a neighbour still engages by hindering the path, and by
    intrusion from the first tick the robot drives.

    ``near_goal``: the robot is within ``near_aim_m`` of (x_t, y_t), the target or a route
    sub-target; then intrusion on a static obstacle engages nothing (a mover's still does) and only
    what hinders the straight way there does.
    Near a point beside obstacles the heading sweeps over their R_cl as the robot turns to it, and
    the intruded-on obstacle's cycle turned it away again: box 834 at 20 Hz, 0.18 m from a target
    with 0.02 m of clearance from an obstacle, held by the cycle of a group beside it for 75 s; box
    893, at the mouth of the gap a sub-target led into, for 35 s. The speed caps guard every
    approach as before, and the straight way is still tested against every R_cl.
    """
    c = params.controller
    avoiding = prev.mode in AVOIDING
    best: tuple[bool, float, int] | None = None
    best_o: Obstacle | None = None
    active_key: tuple[bool, float, int] | None = None
    rr, detection, hysteresis = params.robot.robot_radius_m, c.detection_range_m, c.hinder_hysteresis_m
    cands = candidates(obstacles, pose.x, pose.y, (x_t, y_t), rr)
    for o in cands:
        edge = _edge(o, pose.x, pose.y)
        if edge > detection:
            continue
        is_active = avoiding and o.id == prev.active
        margin = 0.0 if is_active else hysteresis
        intr = (is_active or not (in_place and avoiding)) and (o.moving or not near_goal) and \
            _intrudes(o, pose, o.r_cl + c.xi_m, c.v_max_m_s)
        ox, oy = frame_target(o, pose, x_t, y_t, params)
        if intr or limit_cycle.hinders(pose, ox, oy, o.shape, o.r_cl, margin):
            key = (not intr, edge, o.id)
            if is_active:
                active_key = key
            if best is None or key < best:
                best, best_o = key, o
    if best is None or best_o is None:
        ev = Event.CONTROLLER_SWITCH if avoiding or prev.mode in (Mode.SAFE_STOP, Mode.EVADE) else Event.NONE
        return Behaviour(Mode.ATTRACTION, events=ev)
    o = best_o
    if avoiding:
        if active_key is not None and active_key[0] <= best[0] and active_key[1] <= best[1] + c.hinder_hysteresis_m:
            o = obstacles_mod.find(obstacles, prev.active) or o
        ox, oy = frame_target(o, pose, x_t, y_t, params)
        if o.id == prev.active:
            # a held for the whole episode (for a mover: the side chosen with the relative velocity
            # stays latched while it is engaged)
            if prev.phase == Phase.ATTRACTIVE and limit_cycle.passed_axis(pose, ox, oy, o.shape):
                return Behaviour(Mode.AVOIDANCE_REPULSIVE, o.id, prev.a, Phase.REPULSIVE, Event.PHASE_SWITCH)
            return Behaviour(prev.mode, o.id, prev.a, prev.phase, Event.NONE)
        old = obstacles_mod.find(obstacles, prev.active)
        a = -choose_direction(pose, ox, oy, o) if reverse else choose_direction(pose, ox, oy, o)
        if old is not None and not limit_cycle.can_pass_between(old.shape, old.r_cl, o.shape, o.r_cl):
            a = prev.a
        return _avoid(o, a, pose, x_t, y_t, Event.OBSTACLE_SWITCH, params)
    ox, oy = frame_target(o, pose, x_t, y_t, params)
    a = -choose_direction(pose, ox, oy, o) if reverse else choose_direction(pose, ox, oy, o)
    ev = Event.CONTROLLER_SWITCH if prev.mode in (Mode.ATTRACTION, Mode.SAFE_STOP, Mode.EVADE) else Event.NONE
    return _avoid(o, a, pose, x_t, y_t, ev, params)
