"""Action selection (Fig. 3, block AS): which behaviour, which obstacle, which direction and phase.

Rules (sec. II-B and ref. [13]):
- the nearest (by distance to its edge) hindering obstacle within detection range is engaged;
- its direction a comes from the side of the robot -> target line its centre lies on, and is held
  for the whole avoidance episode; on a switch to another obstacle that the robot cannot pass
  between (R_cl circles overlap) a is kept, which is what prevents oscillating between two close
  obstacles and the dead end between them;
- attractive phase (R_c = R_cl - xi) until the robot passes the axis through the obstacle centre
  perpendicular to the obstacle -> target line, then repulsive (R_c = R_cl + xi);
- back to attraction once nothing hinders.
Hysteresis (``hinder_hysteresis_m``) is applied to engaging an obstacle and to switching from the
active obstacle to a nearer one, so a robot on a boundary does not chatter between set-points
(each chatter would be a switch event with its own gain adaptation).
"""

from __future__ import annotations

import math

from firmware_py import limit_cycle
from firmware_py.frozen import frozen
from firmware_py.geometry import Pose, wrap_angle
from firmware_py.params import Params
from firmware_py.perception import Track, find_track
from firmware_py.telemetry import Event, Mode, Phase

AVOIDING = (Mode.AVOIDANCE_ATTRACTIVE, Mode.AVOIDANCE_REPULSIVE)


@frozen
class Behaviour:
    mode: Mode
    active: int = -1
    a: int = 0
    phase: Phase = Phase.NONE
    events: Event = Event.NONE


def cluster_of(track: Track, tracks: tuple[Track, ...], params: Params) -> list[Track]:
    """The obstacles connected to ``track`` by overlapping R_cl circles (the robot fits between none)."""
    r, eps = params.robot.robot_radius_m, params.controller.epsilon_m
    members, frontier = [track], [track]
    while frontier:
        t = frontier.pop()
        for u in tracks:
            if all(u.id != m.id for m in members) and not limit_cycle.can_pass_between(
                    t.circle, limit_cycle.r_cl(t.circle, r, eps), u.circle, limit_cycle.r_cl(u.circle, r, eps)):
                members.append(u)
                frontier.append(u)
    return members


def choose_direction(pose: Pose, x_t: float, y_t: float, track: Track, tracks: tuple[Track, ...],
                     params: Params) -> int:
    """a for a newly engaged obstacle: pass on the side that deviates least from the target direction.

    For an isolated obstacle this is exactly the paper's rule (the side of the robot -> target line
    its centre lies on). When its R_cl circle overlaps others' (the robot cannot pass between),
    the whole group is what must be gone around: the side is chosen from the group's angular extent
    as seen from the robot, so the robot does not orbit into the closed gap between two obstacles.
    """
    group = cluster_of(track, tracks, params)
    if len(group) == 1:
        return limit_cycle.direction_from_side(pose, x_t, y_t, track.circle)
    r, eps = params.robot.robot_radius_m, params.controller.epsilon_m
    base = math.atan2(y_t - pose.y, x_t - pose.x)
    left = right = -math.pi
    for t in group:
        dist = math.hypot(t.circle.x - pose.x, t.circle.y - pose.y)
        alpha = wrap_angle(math.atan2(t.circle.y - pose.y, t.circle.x - pose.x) - base)
        rcl = limit_cycle.r_cl(t.circle, r, eps)
        beta = math.asin(min(1.0, rcl / dist)) if dist > 0.0 else math.pi / 2
        left, right = max(left, alpha + beta), max(right, beta - alpha)
    return 1 if left < right else -1


def _avoid(track: Track, a: int, pose: Pose, x_t: float, y_t: float, events: Event) -> Behaviour:
    if limit_cycle.passed_axis(pose, x_t, y_t, track.circle):
        return Behaviour(Mode.AVOIDANCE_REPULSIVE, track.id, a, Phase.REPULSIVE, events)
    return Behaviour(Mode.AVOIDANCE_ATTRACTIVE, track.id, a, Phase.ATTRACTIVE, events)


def select(pose: Pose, x_t: float, y_t: float, tracks: tuple[Track, ...], prev: Behaviour,
           params: Params) -> Behaviour:
    """The behaviour for this tick, with the switch events it implies relative to ``prev``.

    Candidates are the obstacles that hinder the path to the target and those the robot intrudes
    on (see ``limit_cycle.intrudes``). Intruded-on obstacles rank first: they are the ones the robot
    is about to hit, whatever the line to the target says. Then the nearest by edge distance.
    """
    c = params.controller
    avoiding = prev.mode in AVOIDING
    best: tuple[bool, float, int] | None = None
    best_track: Track | None = None
    active_key: tuple[bool, float, int] | None = None
    rr, eps, detection, hysteresis = params.robot.robot_radius_m, c.epsilon_m, c.detection_range_m, c.hinder_hysteresis_m
    for t in tracks:
        o = t.circle
        edge = math.hypot(o.x - pose.x, o.y - pose.y) - o.radius
        if edge > detection:
            continue
        rcl = limit_cycle.r_cl(o, rr, eps)
        is_active = avoiding and t.id == prev.active
        margin = 0.0 if is_active else hysteresis
        intr = limit_cycle.intrudes(pose, o, rcl + c.xi_m)
        if intr or limit_cycle.hinders(pose, x_t, y_t, o, rcl, margin):
            key = (not intr, edge, t.id)
            if is_active:
                active_key = key
            if best is None or key < best:
                best, best_track = key, t
    if best is None or best_track is None:
        ev = Event.CONTROLLER_SWITCH if avoiding or prev.mode == Mode.SAFE_STOP else Event.NONE
        return Behaviour(Mode.ATTRACTION, events=ev)
    track = best_track
    if avoiding:
        if active_key is not None and active_key[0] <= best[0] and active_key[1] <= best[1] + c.hinder_hysteresis_m:
            track = find_track(tracks, prev.active) or track
        if track.id == prev.active:
            if prev.phase == Phase.ATTRACTIVE and limit_cycle.passed_axis(pose, x_t, y_t, track.circle):
                return Behaviour(Mode.AVOIDANCE_REPULSIVE, track.id, prev.a, Phase.REPULSIVE, Event.PHASE_SWITCH)
            return Behaviour(prev.mode, track.id, prev.a, prev.phase, Event.NONE)
        old = find_track(tracks, prev.active)
        a = choose_direction(pose, x_t, y_t, track, tracks, params)
        if old is not None:
            r = params.robot.robot_radius_m
            if not limit_cycle.can_pass_between(old.circle, limit_cycle.r_cl(old.circle, r, c.epsilon_m),
                                                track.circle, limit_cycle.r_cl(track.circle, r, c.epsilon_m)):
                a = prev.a
        return _avoid(track, a, pose, x_t, y_t, Event.OBSTACLE_SWITCH)
    a = choose_direction(pose, x_t, y_t, track, tracks, params)
    ev = Event.CONTROLLER_SWITCH if prev.mode in (Mode.ATTRACTION, Mode.SAFE_STOP) else Event.NONE
    return _avoid(track, a, pose, x_t, y_t, ev)
