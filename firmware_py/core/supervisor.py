"""The supervisor: the time to contact with each mover decides whether the robot goes on, yields,
evades or stops, so that it is never the one moving when a contact happens.

Passive motion safety (Fraichard and colleagues: a robot is passively safe when, if a collision
happens, it is at rest). The paper's controller, and the limit cycle that follows a mover, assume
the mover keeps its velocity; a person does not have to. Each tick, for every mover the perception
follows (position, velocity, radius), the robot's path under the command the controller is about to
give is predicted over ``yield_horizon_s`` (the heading turning onto its set-point at k1, the speed
held) against the mover's constant-velocity path, with a margin that grows with the prediction's
age (``yield_margin_m`` + a/2 t^2, a = ``yield_accel_m_s2``: what a person may do unpredicted):

- no contact within the horizon: GO, the command stands;
- a contact, but none if the robot stands still here: YIELD, v = 0 (it may turn on the spot towards
  its set-point: a disc turning in place sweeps nothing), until the way is free again;
- a contact even standing still (the mover walks into where the robot is): EVADE, the direction
  (forwards or backwards, after a turn of at most 90 degrees) whose predicted path keeps out of
  every mover's way for the whole horizon and clear of the static hits, followed by the same
  control law (theta_tilde to that heading, omega = k1 theta_tilde);
- no such direction (cornered, or the mover is too fast): CORNERED, the robot stops: if the
  contact comes, it comes with the robot at rest.

A predicted path is clear of a mover only if it keeps out of that mover's brake zone at the speed
the path closes on it (its own travel's component towards the mover, not its speed): a way that
passes inside the zone ends in a stop in the mover's way. Inside the zone of a mover slower than
the robot that comes on, yet outside what it can close while the robot stops, the robot backs
away (``_back_away``) instead of waiting to be walked into.

A pure function of the tick's values.
"""

from __future__ import annotations

import math

try:
    import cython
except ImportError:  # without Cython: its pure-Python mode's names, doing nothing
    from firmware_py.core import _cython as cython  # type: ignore[no-redef]
if cython.compiled:
    from cython.cimports.libc.math import sqrt
else:
    from math import sqrt

from firmware_py.core.geometry import wrap_angle

GO, YIELD, EVADE, CORNERED = 0, 1, 2, 3
NAMES = ("go", "yield", "evade", "cornered")
#: the prediction's step (s): the brake zone keeps the short term, this the ranking of actions
STEP_S = 0.1
#: an evasion ends when the command keeps clear this much longer than the horizon (s)
EVADE_EXIT_S = 0.5
#: backing away from a mover in the brake zone: within this cosine of straight away from it
BACK_AWAY_COS = 0.5
#: ... and only along a free run at least this long (m)
BACK_AWAY_MIN_RUN_M = 0.3
#: the margin's growth with the prediction's age stops at this (m)
GROWTH_MAX_M = 0.1
#: the candidate directions of an escape: this many round the robot
ESCAPE_DIRECTIONS = 12
#: a free run from nearer than its margin to a static surface may bring the robot this much nearer
#: (m), and never within the floor of it (m)
FREE_RUN_SLACK_M = 0.005
FREE_RUN_FLOOR_M = 0.01
#: a way out from inside a mover's margin may lose at most this share of the gap left
INNER_KEEP = 0.5
#: inside a slow mover's own brake gap the robot backs away only if it does not travel towards
#: the mover faster than this now (m/s); else it stops first
INNER_TOWARD_M_S = 0.02
#: ... and only with at least this gap (m) beyond what the mover closes while the robot reacts
INNER_FLOOR_M = 0.02


@cython.dataclasses.dataclass(frozen=True)
@cython.cclass
class Decision:
    """What the supervisor decided this tick, and why."""

    state: int = GO
    ttc_s: float = math.inf      #: predicted time to contact of the command as it was (inf: none in the horizon)
    mover: int = -1              #: the track id of the mover that decided it
    heading: float = 0.0         #: EVADE: the direction of travel (rad, world frame)
    reverse: bool = False        #: EVADE: travel backwards (the robot's heading is heading + pi)
    closing_m_s: float = 0.0     #: that mover's closing speed towards the robot (m/s)


@cython.locals(x=cython.double, y=cython.double, theta=cython.double, theta_d=cython.double,
               theta_tilde=cython.double, v=cython.double, k1=cython.double, horizon=cython.double,
               margin=cython.double, accel=cython.double, mx=cython.double, my=cython.double,
               wx=cython.double, wy=cython.double, reach=cython.double, t=cython.double, h=cython.double,
               dx=cython.double, dy=cython.double, grow=cython.double, g0=cython.double, keep=cython.double, px=cython.double, py=cython.double,
               turn_left=cython.double, dth=cython.double, decay=cython.double,
               travelled=cython.double, step=cython.double, sgn=cython.double, n=cython.Py_ssize_t)
def contact_time(x: float, y: float, theta: float, theta_tilde: float, v: float, k1: float, mover,
                 horizon: float, margin: float, accel: float, turn_first: bool = False,
                 omega_turn: float = 0.0, stop_at: float = math.inf, keep: float = 1.0) -> float:
    """The first predicted time (s) the robot comes within reach of ``mover`` (x, y, radius + R_r, vx,
    vy, id) plus ``margin`` (growing with the prediction's age), or inf within ``horizon``. The
    robot's heading turns from theta onto theta + theta_tilde (at k1, or first on the spot at
    ``omega_turn`` when ``turn_first``), at speed v (signed: < 0 backwards), stopping after
    ``stop_at`` metres. ``keep`` < 1: where the gap now is already under the margin, the margin is
    that fraction of the gap (a way out of a margin entered cannot start outside it; it may not
    lose more of what is left than that)."""
    mx, my, reach, wx, wy = mover[0], mover[1], mover[2], mover[3], mover[4]
    if keep < 1.0:
        g0 = sqrt((x - mx) * (x - mx) + (y - my) * (y - my)) - reach
        if g0 <= 0.0:
            return 0.0
        if g0 < margin:
            margin = keep * g0
    theta_d = theta + theta_tilde
    px, py = x, y
    travelled = 0.0
    turn_left = abs(theta_tilde)
    t = 0.0
    h = STEP_S
    n = int(horizon / h) + 1
    decay = math.exp(-k1 * h)
    for _ in range(n):
        grow = margin + min(0.5 * accel * t * t, GROWTH_MAX_M)
        dx, dy = px - (mx + wx * t), py - (my + wy * t)
        if dx * dx + dy * dy < (reach + grow) * (reach + grow):
            return t
        # advance the robot by one step
        if turn_first and turn_left > 1e-3:
            dth = min(turn_left, omega_turn * h)
            turn_left -= dth
            theta += dth if theta_tilde > 0.0 else -dth
        else:
            if not turn_first:
                theta = theta_d - (theta_d - theta) * decay
            if travelled < stop_at:
                step = min(abs(v) * h, stop_at - travelled)
                travelled += step
                sgn = 1.0 if v >= 0.0 else -1.0
                px += sgn * step * math.cos(theta)
                py += sgn * step * math.sin(theta)
        t += h
    return math.inf


def closing_speed(x: float, y: float, vx_r: float, vy_r: float, mover) -> float:
    """How fast the gap to ``mover`` shrinks now (m/s; negative: it grows)."""
    dx, dy = mover[0] - x, mover[1] - y
    d = math.hypot(dx, dy)
    if d <= 0.0:
        return 0.0
    return ((mover[3] - vx_r) * -dx + (mover[4] - vy_r) * -dy) / d


def nearest2(x: float, y: float, points) -> float:
    """The squared distance (m^2) from (x, y) to the nearest of ``points`` (inf: none): what
    ``free_run`` needs once per position, not once per direction."""
    best = math.inf
    for px, py in points:
        d2 = (px - x) * (px - x) + (py - y) * (py - y)
        if d2 < best:
            best = d2
    return best


def free_run(x: float, y: float, heading: float, length: float, robot_radius_m: float, margin: float,
             points, shapes_dist, near2: float = -1.0, shape0: float = -1.0) -> float:
    """How far (m, up to ``length``) the robot can travel along ``heading`` before its disc comes
    within ``margin`` of a static hit in ``points`` or a static shape (``shapes_dist(x, y)``: the
    distance from the robot's centre to the nearest static surface). Where the robot already stands
    nearer than that to the hits (or to the shapes), the margin is what is left of it (less
    ``FREE_RUN_SLACK_M``, never under ``FREE_RUN_FLOOR_M``): the way may not bring it nearer than it
    is, and beside an obstacle it brushed, a way along its side is free (crowd 658: every way but
    one blocked, a slow person walked into the robot at rest). ``near2`` (``nearest2`` of the
    points) and ``shape0`` (``shapes_dist(x, y)``), when given (>= 0), save recomputing them for
    each direction from one position."""
    ux, uy = math.cos(heading), math.sin(heading)
    reach = robot_radius_m + margin
    floor = robot_radius_m + FREE_RUN_FLOOR_M
    best = length
    d2min = nearest2(x, y, points) if near2 < 0.0 else near2
    r = reach if d2min >= reach * reach else max(floor, math.sqrt(d2min) - FREE_RUN_SLACK_M)
    for px, py in points:
        qx, qy = px - x, py - y
        along = qx * ux + qy * uy
        if along <= 0.0:
            continue
        lat2 = qx * qx + qy * qy - along * along
        if lat2 >= r * r:
            continue
        s = along - math.sqrt(r * r - lat2)
        if s < best:
            best = max(0.0, s)
    r = min(reach, max(floor, (shapes_dist(x, y) if shape0 < 0.0 else shape0) - FREE_RUN_SLACK_M))
    s = 0.0
    step = 0.05
    while s < best:
        if shapes_dist(x + ux * s, y + uy * s) < r:
            return max(0.0, s - step)
        s += step
    return best


def _toward(x: float, y: float, psi: float, speed: float, mover) -> float:
    """How fast (m/s) travel at ``speed`` along ``psi`` closes on ``mover`` by the robot's own motion
    (0 when it leads away): the robot's share of a brake zone is what it closes, not its speed."""
    dx, dy = mover[0] - x, mover[1] - y
    d = math.hypot(dx, dy)
    if d <= 0.0:
        return speed
    return max(0.0, speed * (math.cos(psi) * dx + math.sin(psi) * dy) / d)


def brake_gap(mover_speed: float, robot_speed: float, react_s: float, margin: float) -> float:
    """The gap (m) to a mover inside which the robot must already be stopping: whatever the mover does
    at its speed, it cannot close more than (its speed + the robot's) x ``react_s`` (a tick, the scan,
    the wheels' braking) before the robot is at rest."""
    return (mover_speed + abs(robot_speed)) * react_s + margin


@cython.locals(i=cython.Py_ssize_t)
def _back_away(x: float, y: float, theta: float, k1: float, movers, zone, prev: Decision, horizon: float,
               margin: float, accel: float, v_max: float, omega_turn: float, robot_radius_m: float, points,
               shapes_dist, react_s: float, work) -> Decision:
    """Inside the brake zone of movers slower than the robot that come at it (``zone``), yet outside
    what they can close while it stops: stopping there lets them walk into it (the slow crowd worlds'
    contacts at rest). It travels away from each of them instead, if a direction does that and keeps
    out of every mover's standing zone over ``horizon``: moving away, it closes on none of them faster
    than standing still would, and if one comes on after all, the gap reaches that standing zone,
    where the robot stops (passive safety holds: at rest at a contact). Else CORNERED."""
    units = len(points) + 1
    n_steps = int(horizon / STEP_S) + 1
    best = None
    near2, shape0 = nearest2(x, y, points), shapes_dist(x, y)
    for i in range(ESCAPE_DIRECTIONS + 1):
        if i == ESCAPE_DIRECTIONS:
            if prev.state != EVADE:
                break
            psi, rev = prev.heading, prev.reverse
        else:
            psi = wrap_angle(theta + 2.0 * math.pi * i / ESCAPE_DIRECTIONS)
            rev = abs(wrap_angle(psi - theta)) > 0.5 * math.pi + 1e-9
        ux, uy = math.cos(psi), math.sin(psi)
        away = True
        for m in zone:
            dx, dy = x - m[0], y - m[1]
            if ux * dx + uy * dy < BACK_AWAY_COS * math.hypot(dx, dy):
                away = False
                break
        if not away:
            continue
        run = free_run(x, y, psi, v_max * horizon, robot_radius_m, margin, points, shapes_dist, near2, shape0)
        units += len(points) + 10
        if run < BACK_AWAY_MIN_RUN_M:
            continue
        heading = psi if not rev else wrap_angle(psi + math.pi)
        turn = wrap_angle(heading - theta)
        worst = math.inf
        for m in movers:
            t = contact_time(x, y, theta, turn, -v_max if rev else v_max, k1, m, horizon,
                             brake_gap(math.hypot(m[3], m[4]), _toward(x, y, psi, v_max, m), react_s, margin),
                             accel,
                             turn_first=True, omega_turn=omega_turn, stop_at=run, keep=INNER_KEEP)
            units += n_steps
            worst = min(worst, t)
        if worst < horizon:
            continue
        # the escape under way first (no back and forth), then the least turn, then the longest run
        key = (i == ESCAPE_DIRECTIONS, -abs(turn), run)
        if best is None or key > best[0]:
            best = (key, psi, rev)
    if work is not None:
        work.caps += units
    who = zone[0]
    closing = closing_speed(x, y, 0.0, 0.0, who)
    if best is None:
        return Decision(CORNERED, 0.0, who[5], closing_m_s=closing)
    return Decision(EVADE, 0.0, who[5], best[1], best[2], closing)


def decide(x: float, y: float, theta: float, theta_tilde: float, v: float, k1: float, movers, prev: Decision,
           horizon: float, margin: float, accel: float, v_max: float, omega_turn: float, robot_radius_m: float,
           points, shapes_dist, safe_s: float = 0.6, work=None, v_now: float = 0.0,
           react_s: float = 0.12, suspects=()) -> Decision:
    """This tick's decision (see the module docstring) for the command (theta_tilde, v) the
    controller is about to give, against ``movers`` ((x, y, radius + R_r, vx, vy, id) each).

    Two horizons: a contact of the command within ``safe_s`` (what braking and the next ticks'
    reactions need) is never accepted; one within ``horizon`` is acted on only where standing still
    would not avoid it either (the mover comes at the robot): then an escape that keeps clear longer
    than the command does."""
    # passive safety first: a mover so near that it could reach the robot before the robot can stop,
    # whatever it does (a turn the prediction does not know): stop now. A suspect (x, y, reach,
    # assumed speed, id: something that came into free space, not yet known to move) counts as a
    # mover at that speed here, and only here
    # The zone is sized for the faster of the speed now and the one commanded: sized for the speed now
    # alone it shrinks as the robot brakes, lets it go on, and grows again as it speeds up (a stop-go
    # chatter at the zone's edge that drove into a mover at 20 Hz)
    hold = 0.0
    v_zone = max(abs(v_now), abs(v))
    for sx, sy, reach, w, sid in suspects:
        if math.hypot(x - sx, y - sy) - reach < brake_gap(w, v_zone, react_s, margin) + hold:
            return Decision(CORNERED, 0.0, sid)
    if not movers:
        return Decision()
    zone = []
    for m in movers:
        w = math.hypot(m[3], m[4])
        gap = math.hypot(x - m[0], y - m[1]) - m[2]
        if gap < brake_gap(w, v_zone, react_s, margin) + hold:
            closing = closing_speed(x, y, v_now * math.cos(theta), v_now * math.sin(theta), m)
            if w >= v_max or closing_speed(x, y, 0.0, 0.0, m) <= 0.0:
                return Decision(CORNERED, 0.0, m[5], closing_m_s=closing)
            # inside its own brake gap a slower mover that comes on is still left behind by a robot
            # that is not travelling towards it (crowd 4 at 20 Hz: a person 0.26 m/s behind the
            # robot, which stopped and was walked into); one travelling towards it stops first
            # what it can close while the robot reacts must be left, or a back-away that the next
            # tick finds blocked ends in a contact with the robot still braking (crowd 144)
            if gap < brake_gap(w, 0.0, react_s, margin) and (
                    gap < w * react_s + INNER_FLOOR_M or
                    _toward(x, y, theta if v_now >= 0.0 else theta + math.pi, abs(v_now), m) > INNER_TOWARD_M_S):
                return Decision(CORNERED, 0.0, m[5], closing_m_s=closing)
            zone.append(m)
    if zone:
        return _back_away(x, y, theta, k1, movers, zone, prev, horizon, margin, accel, v_max, omega_turn,
                          robot_radius_m, points, shapes_dist, react_s, work)
    units = 0
    # the actions are ranked by how long they keep clear of every mover, over twice the horizon
    # (a conflict that develops is met early: standing in a mover's way is left while it is still
    # far); ties go to going on, then to waiting, then to the escape with the longest free run
    far = 2.0 * horizon
    n_steps = int(far / STEP_S) + 1
    go_t, who = math.inf, -1
    # leaving an evasion needs the command to keep clear half a second longer (no chatter at its edge)
    h_go = far + (EVADE_EXIT_S if prev.state == EVADE else 0.0)
    # a predicted path is clear of a mover only if it keeps out of that mover's brake zone at the speed
    # it travels: a path that passes inside it (a mover's predicted way crossed just ahead of it) ends in
    # a stop in its way, and the mover walks into the robot at rest
    for m in movers:
        toward = max(_toward(x, y, theta if v >= 0.0 else theta + math.pi, abs(v), m),
                     _toward(x, y, theta + theta_tilde if v >= 0.0 else theta + theta_tilde + math.pi, abs(v), m))
        t = contact_time(x, y, theta, theta_tilde, v, k1, m, h_go,
                         brake_gap(math.hypot(m[3], m[4]), toward, react_s, margin), accel)
        units += n_steps
        if t < go_t:
            go_t, who = t, m[5]
    if go_t >= h_go:
        if work is not None:
            work.caps += units
        return Decision(GO, go_t, who)
    m_who = next(m for m in movers if m[5] == who)
    closing = closing_speed(x, y, v * math.cos(theta), v * math.sin(theta), m_who)
    stop_t = math.inf
    for m in movers:
        stop_t = min(stop_t, contact_time(x, y, theta, 0.0, 0.0, k1, m, far,
                                          brake_gap(math.hypot(m[3], m[4]), 0.0, react_s, margin), accel))
        units += n_steps
    best_esc = None
    if stop_t < far:
        # an escape: the current one while it still keeps clear, else the best direction
        cands = []
        if prev.state == EVADE:
            cands.append((prev.heading, prev.reverse))
        for i in range(ESCAPE_DIRECTIONS):
            psi = wrap_angle(theta + 2.0 * math.pi * i / ESCAPE_DIRECTIONS)
            fwd = abs(wrap_angle(psi - theta))
            cands.append((psi, fwd > 0.5 * math.pi + 1e-9))
        near2, shape0 = nearest2(x, y, points), shapes_dist(x, y)
        units += len(points) + 1
        for psi, rev in cands:
            heading = psi if not rev else wrap_angle(psi + math.pi)   # the robot's heading while it travels psi
            turn = wrap_angle(heading - theta)
            run = free_run(x, y, psi, v_max * far, robot_radius_m, margin, points, shapes_dist, near2, shape0)
            units += len(points) + 10
            worst = math.inf
            for m in movers:
                t = contact_time(x, y, theta, turn, -v_max if rev else v_max, k1, m, far,
                                 brake_gap(math.hypot(m[3], m[4]), _toward(x, y, psi, v_max, m), react_s, margin),
                                 accel,
                                 turn_first=True, omega_turn=omega_turn, stop_at=run, keep=INNER_KEEP)
                units += n_steps
                worst = min(worst, t)
            key = (min(worst, far), run, -abs(turn))
            if best_esc is None or key > best_esc[0]:
                best_esc = (key, psi, rev)
            if prev.state == EVADE and (psi, rev) == (prev.heading, prev.reverse) and worst >= far:
                best_esc = ((far, math.inf, 0.0), psi, rev)
                break
    if work is not None:
        work.caps += units
    options = [(min(go_t, far), 2, GO), (min(stop_t, far), 1, YIELD)]
    if best_esc is not None:
        options.append((best_esc[0][0], 0, EVADE))
    t_best, _, act = max(options)
    if t_best <= STEP_S:
        return Decision(CORNERED, go_t, who, closing_m_s=closing)   # every way meets it at once: stop
    # short of safe_s the best way is still taken: the brake zone above stops the robot before a
    # contact it cannot avoid, so trying to get away costs nothing of passive safety
    if act == EVADE:
        assert best_esc is not None
        return Decision(EVADE, go_t, who, best_esc[1], best_esc[2], closing)
    return Decision(act, go_t, who, closing_m_s=closing)
