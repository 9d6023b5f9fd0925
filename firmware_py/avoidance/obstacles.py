"""What the action selection chooses from: perceived tracks as obstacles, groups, terminal margins.

- Every track is an obstacle: a circle, or a wall (a capsule around a segment).
- **Groups.** Obstacles whose R_cl regions overlap (the robot fits between none of them) form a
  group, enclosed by one rounded convex polygon (``shapes.enclosing``) and orbited as one obstacle:
  the robot goes round the group instead of orbiting into its pockets and chattering between
  members. A group is offered only while the robot is outside it (not in a pocket, where the
  hull's cycle is not defined) and the target is outside its R_cl (a target in a pocket needs the
  members); then its members are offered one by one, with the paper's rule of keeping ``a`` on a
  switch between obstacles the robot cannot pass between.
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

from firmware_py.avoidance import shapes
from firmware_py.avoidance.shapes import Shape
from firmware_py.frozen import frozen
from firmware_py.geometry import Circle

#: a group's id: this plus its smallest member's track id (ids below it are tracks)
GROUP_ID_BASE = 1 << 20


@frozen
class Obstacle:
    """One thing to go around: ``shape`` (a Circle for a plain circle track: the fast path)."""

    id: int
    shape: Circle | Shape
    r_cl: float                  #: R_cl in force: radius + R_r + epsilon_m
    epsilon_m: float             #: the margin in force (epsilon, or the terminal one)
    members: tuple[int, ...]     #: track ids (one for a track)
    group: int = -1              #: for a member of a group: the group's id
    terminal: bool = False       #: the margin is shrunk for a target inside the nominal R_cl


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


def build(tracks, robot_radius_m: float, epsilon_m: float, xi_m: float, terminal_clearance_m: float,
          target: tuple[float, float] | None) -> tuple[Obstacle, ...]:
    """The obstacles of these tracks: each track, then each group (members first, in track order)."""
    out: list[Obstacle] = []
    for t in tracks:
        shape = t.shape
        eps, term = margin_for(shape, target, robot_radius_m, epsilon_m, xi_m, terminal_clearance_m)
        out.append(Obstacle(t.id, shape, _radius(shape) + robot_radius_m + eps, eps, (t.id,), -1, term))
    n = len(out)
    if n < 2:
        return tuple(out)
    # groups: connected components of "R_cl regions overlap" (nominal margins: a terminal margin
    # must not open a passage that is not there)
    nominal = [_radius(o.shape) + robot_radius_m + epsilon_m for o in out]
    skel = [_skeleton(o.shape) for o in out]
    parent = list(range(n))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i in range(n):
        oi = out[i].shape
        for j in range(i + 1, n):
            oj = out[j].shape
            if isinstance(oi, Circle) and isinstance(oj, Circle):
                dx, dy = oi.x - oj.x, oi.y - oj.y
                apart = dx * dx + dy * dy > (nominal[i] + nominal[j]) ** 2
            else:
                apart = shapes.skeleton_distance(skel[i], skel[j]) > nominal[i] + nominal[j]
            if not apart:
                ri, rj = find(i), find(j)
                if ri != rj:
                    parent[max(ri, rj)] = min(ri, rj)
    comps: dict[int, list[int]] = {}
    for i in range(n):
        comps.setdefault(find(i), []).append(i)
    groups = [idx for idx in comps.values() if len(idx) > 1]
    if not groups:
        return tuple(out)
    for idx in sorted(groups, key=lambda g: min(out[i].id for i in g)):
        gid = GROUP_ID_BASE + min(out[i].id for i in idx)
        hull = shapes.enclosing([shapes.as_shape(out[i].shape) for i in idx])
        eps, term = margin_for(hull, target, robot_radius_m, epsilon_m, xi_m, terminal_clearance_m)
        for i in idx:
            o = out[i]
            out[i] = Obstacle(o.id, o.shape, o.r_cl, o.epsilon_m, o.members, gid, o.terminal)
        out.append(Obstacle(gid, hull, hull.radius_m + robot_radius_m + eps, eps,
                            tuple(sorted(out[i].id for i in idx)), -1, term))
    return tuple(out)


def usable(o: Obstacle, x: float, y: float, target: tuple[float, float], robot_radius_m: float) -> bool:
    """Is this obstacle a candidate here? A group only while the robot is outside its hull's
    physical extent (not in a pocket) and the target is not inside its R_cl (then: its members);
    a member of a group only when its group is not."""
    if len(o.members) == 1:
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
