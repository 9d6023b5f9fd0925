"""Obstacle shapes for avoidance: the points within ``radius_m`` of a convex skeleton.

The paper models every obstacle as a circle. A room also has walls (long, thin) and clutter whose
circles overlap so that the robot fits between none of them. Each of these is described here as a
*rounded convex polygon*: a convex skeleton (one vertex: a circle's centre; two: a wall segment;
more: the hull of a group) and a radius around it (R_o for a circle, 0 for a thin wall). Its R_cl
is ``radius_m + R_r + epsilon`` around the skeleton, exactly as for a circle, and its limit cycle
is the curve at distance R_c from the skeleton (``avoidance.limit_cycle``).

All geometry here is plain floats and tuples: it runs every tick.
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

from firmware_py.core.geometry import Circle

Point = tuple[float, float]


@cython.dataclasses.dataclass(frozen=True)
@cython.cclass
class Shape:
    """Points within ``radius_m`` of the convex polygon ``vertices`` (counter-clockwise; 1 vertex:
    a disc, 2: a capsule around a segment)."""

    vertices: tuple[Point, ...]
    radius_m: float

    @property
    def is_circle(self) -> bool:
        return len(self.vertices) == 1


def from_circle(c: Circle) -> Shape:
    return Shape(((c.x, c.y),), c.radius)


def from_segment(x1: float, y1: float, x2: float, y2: float, radius_m: float = 0.0) -> Shape:
    return Shape(((x1, y1), (x2, y2)), radius_m)


def as_shape(o: Shape | Circle) -> Shape:
    return o if isinstance(o, Shape) else from_circle(o)


@cython.locals(x=cython.double, y=cython.double, n=cython.Py_ssize_t, m=cython.Py_ssize_t, i=cython.Py_ssize_t,
               best=cython.double, ax=cython.double, ay=cython.double, bx=cython.double, by=cython.double,
               ex=cython.double, ey=cython.double, l2=cython.double, wx=cython.double, wy=cython.double,
               t=cython.double, qx=cython.double, qy=cython.double, d2=cython.double, ln=cython.double,
               bqx=cython.double, bqy=cython.double, bex=cython.double, bey=cython.double, inside=cython.bint,
               edge=cython.bint, vx=cython.double, vy=cython.double)
def closest(vertices: tuple[Point, ...], x: float, y: float) -> tuple[float, float, float, float, bool]:
    """(qx, qy, ex, ey, inside): the skeleton's point nearest to (x, y); (ex, ey) the unit direction of
    the edge it lies on, or (0, 0) when it is a vertex (where the nearest point does not move as
    (x, y) moves along the edge's normal: the derivative of the limit cycle needs to know which);
    ``inside``: (x, y) is inside the polygon (3+ vertices), where the nearest point is (x, y) itself."""
    n = len(vertices)
    if n == 1:
        vx, vy = vertices[0]
        return vx, vy, 0.0, 0.0, False
    best = math.inf
    bqx = bqy = bex = bey = 0.0
    inside = n >= 3
    m = n if n >= 3 else 1
    for i in range(m):
        ax, ay = vertices[i]
        bx, by = vertices[(i + 1) % n]
        ex, ey = bx - ax, by - ay
        l2 = ex * ex + ey * ey
        wx, wy = x - ax, y - ay
        if inside and ex * wy - ey * wx < 0.0:
            inside = False
        if l2 <= 0.0:
            t = 0.0
        else:
            t = (wx * ex + wy * ey) / l2
        if t <= 0.0:
            qx, qy, edge = ax, ay, False
        elif t >= 1.0:
            qx, qy, edge = bx, by, False
        else:
            qx, qy, edge = ax + t * ex, ay + t * ey, True
        d2 = (x - qx) * (x - qx) + (y - qy) * (y - qy)
        if d2 < best:
            best = d2
            if edge:
                ln = sqrt(l2)
                bqx, bqy, bex, bey = qx, qy, ex / ln, ey / ln
            else:
                bqx, bqy, bex, bey = qx, qy, 0.0, 0.0
    if inside:
        return x, y, 0.0, 0.0, True
    return bqx, bqy, bex, bey, False


@cython.locals(x=cython.double, y=cython.double, qx=cython.double, qy=cython.double)
def distance(vertices: tuple[Point, ...], x: float, y: float) -> float:
    """Distance from (x, y) to the skeleton (0 inside a polygon)."""
    qx, qy, _, _, inside = closest(vertices, x, y)
    return 0.0 if inside else sqrt((x - qx) * (x - qx) + (y - qy) * (y - qy))


@cython.locals(p1x=cython.double, p1y=cython.double, q1x=cython.double, q1y=cython.double, p2x=cython.double,
               p2y=cython.double, q2x=cython.double, q2y=cython.double, d1x=cython.double, d1y=cython.double,
               d2x=cython.double, d2y=cython.double, rx=cython.double, ry=cython.double, a=cython.double,
               e=cython.double, f=cython.double, c=cython.double, b=cython.double, den=cython.double,
               s=cython.double, t=cython.double, cx=cython.double, cy=cython.double)
def _seg_seg(p1x: float, p1y: float, q1x: float, q1y: float, p2x: float, p2y: float, q2x: float,
             q2y: float) -> tuple[float, float]:
    """(distance, s): the closest approach of segments P1Q1 and P2Q2, s in [0, 1] along P1Q1."""
    d1x, d1y = q1x - p1x, q1y - p1y
    d2x, d2y = q2x - p2x, q2y - p2y
    rx, ry = p1x - p2x, p1y - p2y
    a = d1x * d1x + d1y * d1y
    e = d2x * d2x + d2y * d2y
    f = d2x * rx + d2y * ry
    if a <= 1e-18 and e <= 1e-18:
        return sqrt(rx * rx + ry * ry), 0.0
    if a <= 1e-18:
        s, t = 0.0, min(max(f / e, 0.0), 1.0)
    else:
        c = d1x * rx + d1y * ry
        if e <= 1e-18:
            t, s = 0.0, min(max(-c / a, 0.0), 1.0)
        else:
            b = d1x * d2x + d1y * d2y
            den = a * e - b * b
            s = min(max((b * f - c * e) / den, 0.0), 1.0) if den > 1e-18 else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                t, s = 0.0, min(max(-c / a, 0.0), 1.0)
            elif t > 1.0:
                t, s = 1.0, min(max((b - c) / a, 0.0), 1.0)
    cx, cy = p1x + d1x * s - (p2x + d2x * t), p1y + d1y * s - (p2y + d2y * t)
    return sqrt(cx * cx + cy * cy), s


@cython.locals(px=cython.double, py=cython.double, tx=cython.double, ty=cython.double, n=cython.Py_ssize_t,
               m=cython.Py_ssize_t, i=cython.Py_ssize_t, best=cython.double, best_s=cython.double,
               ax=cython.double, ay=cython.double, bx=cython.double, by=cython.double, d=cython.double,
               s=cython.double, vx=cython.double, vy=cython.double)
def path_distance(px: float, py: float, tx: float, ty: float, vertices: tuple[Point, ...]) -> tuple[float, float]:
    """(distance, s): how close the path P -> T comes to the skeleton, and where along it (s in [0, 1]).
    s > 0 means the closest approach is ahead of P (for a circle: its centre projects past P)."""
    n = len(vertices)
    if n == 1:
        vx, vy = vertices[0]
        return _seg_seg(px, py, tx, ty, vx, vy, vx, vy)
    best, best_s = math.inf, 0.0
    m = n if n >= 3 else 1
    for i in range(m):
        ax, ay = vertices[i]
        bx, by = vertices[(i + 1) % n]
        d, s = _seg_seg(px, py, tx, ty, ax, ay, bx, by)
        if d < best:
            best, best_s = d, s
    if n >= 3 and best > 0.0 and distance(vertices, px, py) == 0.0:
        return 0.0, 0.0
    return best, best_s


def skeleton_distance(a: tuple[Point, ...], b: tuple[Point, ...]) -> float:
    """Distance between two skeletons (0 when they touch or one is inside the other)."""
    best = math.inf
    na, nb = len(a), len(b)
    ea = [(a[i], a[(i + 1) % na]) for i in range(na if na >= 3 else 1)] if na > 1 else [(a[0], a[0])]
    eb = [(b[i], b[(i + 1) % nb]) for i in range(nb if nb >= 3 else 1)] if nb > 1 else [(b[0], b[0])]
    for (p1, q1) in ea:
        for (p2, q2) in eb:
            d, _ = _seg_seg(p1[0], p1[1], q1[0], q1[1], p2[0], p2[1], q2[0], q2[1])
            if d < best:
                best = d
    if best > 0.0 and ((nb >= 3 and distance(b, *a[0]) == 0.0) or (na >= 3 and distance(a, *b[0]) == 0.0)):
        return 0.0
    return best


@cython.locals(px=cython.double, py=cython.double, ox=cython.double, oy=cython.double, ax=cython.double,
               ay=cython.double)
def convex_hull(points: list[Point]) -> tuple[Point, ...]:
    """Counter-clockwise convex hull (Andrew's monotone chain); collinear points dropped.

    The cross product (a - o) x (b - o) is written out in the loops (it runs every tick for every
    group's hull): the same arithmetic, in the same order, as a helper function."""
    pts = sorted(set(points))
    if len(pts) <= 2:
        return tuple(pts)
    lower: list[Point] = []
    for p in pts:
        px, py = p
        while len(lower) >= 2:
            (ox, oy), (ax, ay) = lower[-2], lower[-1]
            if not (ax - ox) * (py - oy) - (ay - oy) * (px - ox) <= 0.0:
                break
            lower.pop()
        lower.append(p)
    upper: list[Point] = []
    for p in reversed(pts):
        px, py = p
        while len(upper) >= 2:
            (ox, oy), (ax, ay) = upper[-2], upper[-1]
            if not (ax - ox) * (py - oy) - (ay - oy) * (px - ox) <= 0.0:
                break
            upper.pop()
        upper.append(p)
    return tuple(lower[:-1] + upper[:-1])


_HULL_SIDES = 8
_HULL_SCALE = 1.0 / math.cos(math.pi / _HULL_SIDES)
#: the octagon's unit vertices (cos, sin of 2 pi k / 8), computed once
_HULL_UNIT = tuple((math.cos(2.0 * math.pi * k / _HULL_SIDES), math.sin(2.0 * math.pi * k / _HULL_SIDES))
                   for k in range(_HULL_SIDES))


def enclosing(shapes: list[Shape]) -> Shape:
    """One rounded convex polygon that contains every shape: its radius is the smallest member's,
    and a member with a larger radius r contributes a regular octagon of circumradius
    (r - radius) / cos(pi / 8) around each of its vertices, which the rounding then covers."""
    rho = min(s.radius_m for s in shapes)
    pts: list[Point] = []
    for s in shapes:
        extra = s.radius_m - rho
        for vx, vy in s.vertices:
            if extra <= 1e-9:
                pts.append((vx, vy))
            else:
                rr = extra * _HULL_SCALE
                pts.extend([(vx + rr * cu, vy + rr * su) for cu, su in _HULL_UNIT])
    return Shape(convex_hull(pts), rho)


def reference_point(vertices: tuple[Point, ...], tx: float, ty: float) -> Point:
    """The skeleton point nearest the target: a circle's centre; the axis of the attractive /
    repulsive phase change (sec. II-B) passes through it, perpendicular to the line to the target."""
    qx, qy, _, _, _ = closest(vertices, tx, ty)
    return qx, qy
