"""What the action selection chooses from: perceived tracks as obstacles, groups, terminal margins.

- Every track is an obstacle: a circle, or a wall (a capsule around a segment).
- **Narrow passages.** Two obstacles with a gap g between their edges that the robot fits through
  only with a smaller margin (g < 2 (R_r + epsilon)) shrink both margins to eps = g / 2 - R_r, so
  their R_cl regions no longer overlap and the robot can use the passage (the paper's test for
  passing between two obstacles); the attractive cycle (R_cl - xi) keeps eps - xi of physical
  clearance, the repulsive one (R_cl + xi) the same from the other side. The gap is *closed* when
  eps would be below ``terminal_clearance_m + xi`` (g < 0.5 m with the defaults).
- **Groups.** Circles connected by closed gaps (the robot fits between none of them) form a group,
  enclosed by one rounded convex polygon (``shapes.enclosing``) and orbited as one obstacle: the
  robot goes round the group instead of orbiting into its pockets and chattering between members.
  A wall closed to a group's circle adds the piece of itself beside that circle to the hull, and
  stays an obstacle of its own (the walls of a room would otherwise make the room one group with
  the robot inside). A group is offered only while the robot is outside it (not in a pocket,
  where the hull's cycle is not defined) and the target is outside its R_cl (a target in a pocket
  needs the members); then its members are offered one by one, with the paper's rule of keeping
  ``a`` on a switch between obstacles the robot cannot pass between.
- **Targets near obstacles (terminal margin).** When the target lies inside an obstacle's R_cl the
  cycle at R_cl would orbit the target for ever. The margin epsilon of that obstacle shrinks to
  what leaves the target just outside R_cl, never below ``terminal_clearance_m + xi`` (so the
  attractive cycle, at R_cl - xi, keeps ``terminal_clearance_m`` of physical clearance). The
  guarantee then is the paper's with the smaller margin: with t_min = epsilon_eff / v_max (which
  the gain adaptation uses for that obstacle), the robot stays out of R_o + R_r when every switch
  recovers within t_min.

A pure function of the tracks, the robot's position and the target.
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

from firmware_py.core.avoidance import shapes
from firmware_py.core.avoidance.shapes import Shape
from firmware_py.core.geometry import Circle

#: a group's id: this plus its smallest member's track id (ids below it are tracks)
GROUP_ID_BASE = 1 << 20


@cython.dataclasses.dataclass(frozen=True)
@cython.cclass
class Obstacle:
    """One thing to go around: ``shape`` (a Circle for a plain circle track: the fast path)."""

    id: int
    shape: Circle | Shape
    r_cl: float                  #: R_cl in force: radius + R_r + epsilon_m
    epsilon_m: float             #: the margin in force (epsilon, or the terminal one)
    members: tuple[int, ...]     #: track ids (one for a track)
    group: int = -1              #: for a member of a group: the group's id
    terminal: bool = False       #: the margin is shrunk for a target inside the nominal R_cl
    vx: float = 0.0              #: a mover's velocity (m/s): its limit cycle moves with it
    vy: float = 0.0

    @property
    def moving(self) -> bool:
        return self.vx != 0.0 or self.vy != 0.0


def _radius(shape: Circle | Shape) -> float:
    return shape.radius if isinstance(shape, Circle) else shape.radius_m


def _skeleton(shape: Circle | Shape) -> tuple[tuple[float, float], ...]:
    return ((shape.x, shape.y),) if isinstance(shape, Circle) else shape.vertices


def _dist(shape: Circle | Shape, x: float, y: float) -> float:
    return shapes.distance(_skeleton(shape), x, y)


def margin_for(shape: Circle | Shape, target: tuple[float, float] | None, robot_radius_m: float, epsilon_m: float,
               xi_m: float, terminal_clearance_m: float) -> tuple[float, bool]:
    """(epsilon in force, terminal?) for an obstacle given the target (see the module docstring)."""
    if target is None:
        return epsilon_m, False
    r = _radius(shape)
    d_t = _dist(shape, target[0], target[1])
    if d_t >= r + robot_radius_m + epsilon_m:
        return epsilon_m, False
    eps = max(d_t - r - robot_radius_m - 0.5 * xi_m, terminal_clearance_m + xi_m)
    return min(eps, epsilon_m), True


def _clip(wall: Shape, x: float, y: float, half_m: float) -> Shape | None:
    """The piece of a wall within ``half_m`` (along it) of (x, y)'s projection on it."""
    (ax, ay), (bx, by) = wall.vertices[0], wall.vertices[-1]
    ex, ey = bx - ax, by - ay
    L = math.hypot(ex, ey)
    if L <= 0.0:
        return None
    t = ((x - ax) * ex + (y - ay) * ey) / L
    t0, t1 = max(0.0, t - half_m), min(L, t + half_m)
    if t1 <= t0:
        return None
    ux, uy = ex / L, ey / L
    return Shape(((ax + t0 * ux, ay + t0 * uy), (ax + t1 * ux, ay + t1 * uy)), wall.radius_m)


@cython.locals(rr=cython.double, epsilon_m=cython.double, floor=cython.double, far=cython.double,
               n=cython.Py_ssize_t, i=cython.Py_ssize_t, j=cython.Py_ssize_t, dx=cython.double, dy=cython.double,
               dist=cython.double, gap=cython.double, e=cython.double, circ_i=cython.bint)
def _passages(shp: list, rad: list[float], skel: list, rr: float, epsilon_m: float, floor: float
              ) -> tuple[list[float], list[tuple[int, int]]]:
    """Each obstacle's margin after its narrow passages, and the closed pairs (see ``build``)."""
    n = len(shp)
    eps = [epsilon_m] * n
    closed: list[tuple[int, int]] = []
    far = 2.0 * (rr + epsilon_m)
    for i in range(n):
        si = shp[i]
        circ_i = isinstance(si, Circle)
        for j in range(i + 1, n):
            sj = shp[j]
            if circ_i and isinstance(sj, Circle):
                dx, dy = si.x - sj.x, si.y - sj.y
                dist = sqrt(dx * dx + dy * dy)
            else:
                dist = shapes.skeleton_distance(skel[i], skel[j])
            gap = dist - rad[i] - rad[j]
            if gap >= far:
                continue
            e = 0.5 * gap - rr
            if e < floor:
                closed.append((i, j))
            else:
                eps[i], eps[j] = min(eps[i], e), min(eps[j], e)
    return eps, closed


def build(tracks, robot_radius_m: float, epsilon_m: float, xi_m: float, terminal_clearance_m: float,
          target: tuple[float, float] | None, mover_epsilon_m: float | None = None) -> tuple[Obstacle, ...]:
    """The obstacles of these tracks: each static track with its margin, each mover (its own margin
    ``mover_epsilon_m``, its velocity; never in a passage, a group or a terminal margin: where a
    person walks past a post is no lasting passage), then each group."""
    movers = [t for t in tracks if getattr(t, "motion", None) is not None]
    if movers:
        statics = build([t for t in tracks if getattr(t, "motion", None) is None], robot_radius_m, epsilon_m, xi_m,
                        terminal_clearance_m, target)
        eps_mover = epsilon_m if mover_epsilon_m is None else mover_epsilon_m
        moving = tuple(Obstacle(t.id, t.shape, t.circle.radius + robot_radius_m + eps_mover, eps_mover, (t.id,), -1, False,
                                t.motion.vx, t.motion.vy) for t in movers)
        n = sum(1 for o in statics if o.id < GROUP_ID_BASE)
        return statics[:n] + moving + statics[n:]
    rr = robot_radius_m
    floor = terminal_clearance_m + xi_m
    shp = [t.shape for t in tracks]
    rad = [_radius(s) for s in shp]
    skel = [_skeleton(s) for s in shp]
    wall = [not isinstance(s, Circle) and len(s.vertices) == 2 for s in shp]
    n = len(shp)
    # narrow passages: a pair the robot fits between only with a smaller margin shrinks both
    # margins so that their R_cl regions no longer overlap: eps = gap / 2 - R_r; below the floor the
    # pair is closed (a group, when both are circles)
    eps, closed = _passages(shp, rad, skel, rr, epsilon_m, floor)
    out: list[Obstacle] = []
    for i, t in enumerate(tracks):
        e, term = margin_for(shp[i], target, rr, eps[i], xi_m, terminal_clearance_m)
        out.append(Obstacle(t.id, shp[i], rad[i] + rr + e, e, (t.id,), -1, term))
    if not closed:
        return tuple(out)
    # groups: circles connected by closed pairs; a wall next to a group's circle adds the piece of
    # it beside that circle to the hull (never the whole wall: the walls of a room would make the
    # room one group with the robot inside), and stays an obstacle of its own
    parent = list(range(n))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i, j in closed:
        if not wall[i] and not wall[j]:
            ri, rj = find(i), find(j)
            if ri != rj:
                parent[max(ri, rj)] = min(ri, rj)
    comps: dict[int, list[int]] = {}
    for i in range(n):
        if not wall[i]:
            comps.setdefault(find(i), []).append(i)
    pieces: dict[int, list[Shape]] = {}
    for i, j in closed:
        if wall[i] != wall[j]:
            w, c = (i, j) if wall[i] else (j, i)
            cx, cy = skel[c][0]
            piece = _clip(shp[w], cx, cy, rad[c] + 2.0 * (rr + epsilon_m))   # type: ignore[arg-type]
            if piece is not None:
                pieces.setdefault(find(c), []).append(piece)
    for root, idx in sorted(comps.items(), key=lambda kv: min(out[i].id for i in kv[1])):
        if len(idx) < 2 and root not in pieces:
            continue
        gid = GROUP_ID_BASE + min(out[i].id for i in idx)
        hull = shapes.enclosing([shapes.as_shape(shp[i]) for i in idx] + pieces.get(root, []))
        e = min(eps[i] for i in idx)
        e, term = margin_for(hull, target, rr, e, xi_m, terminal_clearance_m)
        for i in idx:
            o = out[i]
            out[i] = Obstacle(o.id, o.shape, o.r_cl, o.epsilon_m, o.members, gid, o.terminal)
        out.append(Obstacle(gid, hull, hull.radius_m + rr + e, e, tuple(sorted(out[i].id for i in idx)), -1, term))
    return tuple(out)


def usable(o: Obstacle, x: float, y: float, target: tuple[float, float], robot_radius_m: float) -> bool:
    """Is this obstacle a candidate here? A group only while the robot is outside its hull's
    physical extent (not in a pocket) and the target is not inside its R_cl (then: its members);
    a member of a group only when its group is not."""
    if o.id < GROUP_ID_BASE:
        return True
    sk = _skeleton(o.shape)
    r = _radius(o.shape)
    return (shapes.distance(sk, x, y) > r + robot_radius_m
            and shapes.distance(sk, target[0], target[1]) >= o.r_cl and not o.terminal)


def find(obstacles: tuple[Obstacle, ...], oid: int) -> Obstacle | None:
    for o in obstacles:
        if o.id == oid:
            return o
    return None
