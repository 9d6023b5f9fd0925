"""Obstacles from range beams: hit points -> clusters -> circle fits, with a short memory (tracks).

Each track keeps the most recent hit points attributed to it (world frame) and refits its circle
whenever new points arrive, so an obstacle first seen by one or two beams gets an exact circle as
the robot moves and more of its surface is seen. A track that is not seen for ``obstacle_memory_s``
is dropped, except the one being orbited, which must not be forgotten when it leaves the beams, and
any with a hit within ``near_reach_m`` of the robot: that close, a surface leaves the beams only by
falling between them (a wall's end beside a robot the speed cap had stopped went unseen for the
memory time, was forgotten, and the robot drove into it: hard world 107 at 20 Hz). The world is
static; a track is forgotten for being out of sight, not for being close.

The fit is geometric least squares (Gauss-Newton on centre and radius) with a weak prior on the
radius: with few points on a short arc the radius is ill-determined and the prior keeps it sane,
with many points the data decide. The result is clamped to [obstacle_radius_min_m, _max_m].

Walls. Points on a line (RMS distance from their principal axis <= ``wall_tolerance_m``, spanning
>= ``wall_min_length_m``) are a wall, not a circle: a circle fitted to them clamps at the largest
radius and curves away from the wall beyond the points, where the robot then cuts into the wall.
Three ways in: a scan's consecutive beams whose hits line up (a wall seen at range, where the
beams are farther apart than the cluster gap, would otherwise start one circle per beam); a
track whose points come to line up; collinear tracks within a closed gap of each other (merged).
A wall track keeps the extent it has seen (the union, while its line holds), since the points it
keeps are only the most recent ``track_points_max``.
"""

from __future__ import annotations

import functools
import math

try:
    import cython
except ImportError:  # without Cython: its pure-Python mode's names, doing nothing
    from firmware_py.core import _cython as cython
if cython.compiled:
    from cython.cimports.libc.math import sqrt
else:
    from math import sqrt

from firmware_py.core.avoidance.shapes import Shape
from firmware_py.core.frozen import frozen
from firmware_py.core.geometry import Circle, Pose
from firmware_py.params import ControllerParams, RobotGeometry

_PRIOR_WEIGHT = 1e-3   # in units of "one hit point"; regularises only the degenerate short-arc case
_DEDUP_M = 0.005       # a new hit this close to a stored one adds nothing
_GN_ITERATIONS = 6
_ALGEBRAIC_MIN_POINTS = 8   # below this the geometric fit is cheap anyway
_GN_TOL_M = 1e-6     # stop when the update is below a micrometre


@frozen
class Track:
    id: int
    circle: Circle
    points: tuple[tuple[float, float], ...]
    last_seen_tick: int
    cells: tuple[tuple[int, int], ...] = ()   #: 5 mm grid cell of each point (for de-duplication)
    sums: tuple[float, ...] = ()              #: the points' fit statistics (see point_sums)
    #: (x1, y1, x2, y2) when the points lie on a line: a wall (avoided as a segment, not a circle)
    segment: tuple[float, float, float, float] | None = None

    @functools.cached_property
    def shape(self) -> Circle | Shape:
        """What avoidance goes around: the circle, or the capsule of radius 0 around the segment
        (made once per track: cached_property fills the instance's dict, which frozen allows; not a
        field, so eq, hash and replace() ignore it)."""
        s = self.segment
        return self.circle if s is None else Shape(((s[0], s[1]), (s[2], s[3])), 0.0)


def find_track(tracks: tuple[Track, ...], track_id: int) -> Track | None:
    """The track with ``track_id``, or None (a plain loop: this runs every tick)."""
    for t in tracks:
        if t.id == track_id:
            return t
    return None


@cython.locals(c=cython.double, s=cython.double, r_max=cython.double, rng=cython.double, mx=cython.double,
               my=cython.double, cy=cython.double, sy=cython.double, ux=cython.double, uy=cython.double,
               x=cython.double, y=cython.double)
def hit_points(pose: Pose, ranges_m: tuple[float, ...], robot: RobotGeometry) -> list[tuple[int, float, float]]:
    """(beam index, x, y) in the world frame for every beam that reports an echo (< max range)."""
    c, s = math.cos(pose.theta), math.sin(pose.theta)
    x, y = pose.x, pose.y
    out = []
    r_max = robot.beam_max_range_m
    for i, (rng, (mx, my, cy, sy)) in enumerate(zip(ranges_m, robot.sensor_frames)):
        if not (0.0 <= rng < r_max):
            continue
        # beam direction: rotate the sensor's (cos, sin) of yaw by theta (no per-beam trig)
        ux, uy = c * cy - s * sy, s * cy + c * sy
        out.append((i, x + c * mx - s * my + rng * ux, y + s * mx + c * my + rng * uy))
    return out


#: a beam's echo less this is what it saw free (range noise; the hit's own surface is not free)
FREE_MARGIN_M = 0.02


@cython.locals(c=cython.double, s=cython.double, r_max=cython.double, rng=cython.double, mx=cython.double,
               my=cython.double, cy=cython.double, sy=cython.double, free=cython.double, x=cython.double,
               y=cython.double)
def free_rays(pose: Pose, ranges_m: tuple[float, ...], robot: RobotGeometry
              ) -> tuple[tuple[float, float, float, float, float], ...]:
    """Each beam of a scan as (x, y, ux, uy, free_m) in the world frame: its mount point, its
    direction, and the length it saw free (its echo less ``FREE_MARGIN_M``; the full range when it
    had no echo). A reading that is neither (negative, NaN) says nothing and is left out."""
    c, s = math.cos(pose.theta), math.sin(pose.theta)
    x, y = pose.x, pose.y
    out = []
    r_max = robot.beam_max_range_m
    for rng, (mx, my, cy, sy) in zip(ranges_m, robot.sensor_frames):
        if 0.0 <= rng < r_max:
            free = rng - FREE_MARGIN_M
        elif rng >= r_max:
            free = r_max
        else:
            continue
        if free <= 0.0:
            continue
        out.append((x + c * mx - s * my, y + s * mx + c * my, c * cy - s * sy, s * cy + c * sy, free))
    return tuple(out)


def solve_sym3(a: float, b: float, c: float, d: float, e: float, f: float,
               r0: float, r1: float, r2: float) -> tuple[float, float, float] | None:
    """Solve [[a, b, c], [b, d, e], [c, e, f]] x = r for a symmetric positive (semi)definite matrix.

    Closed form by cofactors: both fits solve 3x3 normal equations every refit, and a general
    elimination in Python loops cost ~10 µs of a ~50 µs scan tick. None when the matrix is singular
    to working precision (|det| <= 1e-12 of the product of the diagonal, which bounds det for these
    matrices by Hadamard's inequality).
    """
    c00 = d * f - e * e
    c01 = c * e - b * f
    c02 = b * e - c * d
    det = a * c00 + b * c01 + c * c02
    if not abs(det) > 1e-12 * abs(a * d * f):
        return None
    c11 = a * f - c * c
    c12 = b * c - a * e
    c22 = a * d - b * b
    return ((c00 * r0 + c01 * r1 + c02 * r2) / det,
            (c01 * r0 + c11 * r1 + c12 * r2) / det,
            (c02 * r0 + c12 * r1 + c22 * r2) / det)


def initial_circle(points: tuple[tuple[float, float], ...], viewer: tuple[float, float], r: float) -> Circle:
    """A circle of radius ``r`` behind the points as seen from ``viewer`` (first guess, 1-2 points)."""
    mx = sum(p[0] for p in points) / len(points)
    my = sum(p[1] for p in points) / len(points)
    dx, dy = mx - viewer[0], my - viewer[1]
    n = math.hypot(dx, dy) or 1.0
    return Circle(mx + r * dx / n, my + r * dy / n, r)


def point_sums(points, origin: tuple[float, float]) -> tuple[float, ...]:
    """Sufficient statistics of the Kasa fit, relative to ``origin`` (for conditioning):
    (ox, oy, n, sx, sy, sxx, syy, sxy, sxz, syz, sz) with z = x^2 + y^2."""
    return add_sums((origin[0], origin[1]) + (0.0,) * 9, points, 1.0)


@cython.locals(ox=cython.double, oy=cython.double, n=cython.double, sx=cython.double, sy=cython.double,
               sxx=cython.double, syy=cython.double, sxy=cython.double, sxz=cython.double, syz=cython.double,
               sz=cython.double, px=cython.double, py=cython.double, x=cython.double, y=cython.double,
               z=cython.double, sign=cython.double)
def add_sums(s: tuple[float, ...], points, sign: float) -> tuple[float, ...]:
    """``s`` with ``points`` added (sign = 1) or removed (sign = -1): O(len(points)), not O(track)."""
    ox, oy, n, sx, sy, sxx, syy, sxy, sxz, syz, sz = s
    for px, py in points:
        x, y = px - ox, py - oy
        z = x * x + y * y
        n += sign
        sx += sign * x
        sy += sign * y
        sxx += sign * x * x
        syy += sign * y * y
        sxy += sign * x * y
        sxz += sign * x * z
        syz += sign * y * z
        sz += sign * z
    return (ox, oy, n, sx, sy, sxx, syy, sxy, sxz, syz, sz)


def _fit_algebraic(s: tuple[float, ...]) -> tuple[float, float, float, float] | None:
    """Kasa fit (x^2 + y^2 + D x + E y + F = 0, linear least squares) from the sums.

    Returns (cx, cy, r, rms) with ``rms`` the points' RMS distance from their centroid, or None when
    singular. Exact for noiseless points; biased only when the arc is short and the points noisy,
    which the caller hands to the geometric fit instead.
    """
    ox, oy, n, sx, sy, sxx, syy, sxy, sxz, syz, sz = s
    if n < 3:
        return None
    sol = solve_sym3(sxx, sxy, sx, syy, sy, n, -sxz, -syz, -sz)
    if sol is None:
        return None
    cx, cy = -0.5 * sol[0], -0.5 * sol[1]
    r2 = cx * cx + cy * cy - sol[2]
    var = (sxx + syy) / n - (sx / n) ** 2 - (sy / n) ** 2
    if not r2 > 0.0:
        return None
    return cx + ox, cy + oy, math.sqrt(r2), math.sqrt(var) if var > 0.0 else 0.0


def fit_circle(points: tuple[tuple[float, float], ...], guess: Circle, c: ControllerParams,
               sums: tuple[float, ...] | None = None) -> Circle:
    """Circle through the hits: the algebraic fit when the points span a wide arc (RMS spread >=
    0.23 r, about 45 degrees of arc), else the geometric fit with the radius prior; radius clamped.
    ``sums`` (kept per track, updated with each hit) saves the pass over the points."""
    if len(points) >= _ALGEBRAIC_MIN_POINTS:
        a = _fit_algebraic(sums if sums is not None else point_sums(points, points[0]))
        if a is not None and a[3] >= 0.23 * a[2] and c.obstacle_radius_min_m <= a[2] <= c.obstacle_radius_max_m:
            return Circle(a[0], a[1], a[2])
    return _fit_geometric(points, guess, c)


@cython.locals(cx=cython.double, cy=cython.double, r=cython.double, r_prior=cython.double, a00=cython.double,
               a01=cython.double, a02=cython.double, a11=cython.double, a12=cython.double, a22=cython.double,
               b0=cython.double, b1=cython.double, b2=cython.double, px=cython.double, py=cython.double,
               dx=cython.double, dy=cython.double, rho=cython.double, j0=cython.double, j1=cython.double,
               res=cython.double, r_c=cython.double, mx=cython.double, my=cython.double, n=cython.double)
def _fit_geometric(points: tuple[tuple[float, float], ...], guess: Circle, c: ControllerParams) -> Circle:
    """Geometric circle fit with a weak radius prior, started from ``guess``; radius clamped."""
    cx, cy, r = guess.x, guess.y, guess.radius
    r_prior = c.obstacle_radius_default_m
    if len(points) >= 3:
        for _ in range(_GN_ITERATIONS):
            a00 = a01 = a02 = a11 = a12 = a22 = 0.0
            b0 = b1 = b2 = 0.0
            for px, py in points:
                dx, dy = px - cx, py - cy
                rho = sqrt(dx * dx + dy * dy)
                if rho < 1e-9:
                    continue
                j0, j1 = -dx / rho, -dy / rho      # d(residual)/d(cx, cy); d/dr = -1
                res = rho - r
                a00 += j0 * j0
                a01 += j0 * j1
                a02 -= j0
                a11 += j1 * j1
                a12 -= j1
                a22 += 1.0
                b0 -= j0 * res
                b1 -= j1 * res
                b2 += res
            a22 += _PRIOR_WEIGHT
            b2 -= _PRIOR_WEIGHT * (r - r_prior)
            step = solve_sym3(a00, a01, a02, a11, a12, a22, b0, b1, b2)
            if step is None:
                break
            cx, cy, r = cx + step[0], cy + step[1], r + step[2]
            if not (math.isfinite(cx) and math.isfinite(cy) and math.isfinite(r)):
                return guess
            if abs(step[0]) + abs(step[1]) + abs(step[2]) < _GN_TOL_M:
                break
    r_c = min(max(r, c.obstacle_radius_min_m), c.obstacle_radius_max_m)
    if r_c != r:
        # Keep the points on the (clamped) circle: slide the centre along its line to the points.
        mx = sum(p[0] for p in points) / len(points)
        my = sum(p[1] for p in points) / len(points)
        dx, dy = cx - mx, cy - my
        n = math.hypot(dx, dy) or 1.0
        cx, cy = mx + r_c * dx / n, my + r_c * dy / n
    return Circle(cx, cy, r_c)


def _cell(p: tuple[float, float]) -> tuple[int, int]:
    return (round(p[0] / _DEDUP_M), round(p[1] / _DEDUP_M))


def _add_points(old: tuple[tuple[float, float], ...], old_cells: tuple[tuple[int, int], ...],
                new: list[tuple[float, float]], cap: int) -> tuple[tuple, tuple, list, list]:
    """Append the hits that fall in a 5 mm grid cell not yet occupied; keep the most recent ``cap``.
    Returns (points, cells, added, evicted)."""
    seen = set(old_cells)
    pts, cells = list(old), list(old_cells)
    added = []
    for p in new:
        c = _cell(p)
        if c not in seen:
            seen.add(c)
            pts.append(p)
            cells.append(c)
            added.append(p)
    if len(pts) > cap:
        return tuple(pts[-cap:]), tuple(cells[-cap:]), added, pts[:-cap]
    return tuple(pts), tuple(cells), added, []


def _clusters(hits: list[tuple[int, float, float]], n_beams: int, gap_m: float) -> list[list[tuple[float, float]]]:
    """Group hits of neighbouring beams (ring order, wrapping) whose points are within ``gap_m``."""
    if not hits:
        return []
    groups: list[list[tuple[int, float, float]]] = [[hits[0]]]
    for h in hits[1:]:
        last = groups[-1][-1]
        if h[0] - last[0] == 1 and math.hypot(h[1] - last[1], h[2] - last[2]) < gap_m:
            groups[-1].append(h)
        else:
            groups.append([h])
    if len(groups) > 1:
        first, last = groups[0][0], groups[-1][-1]
        if (first[0] + n_beams - last[0]) == 1 and math.hypot(first[1] - last[1], first[2] - last[2]) < gap_m:
            groups[0] = groups.pop() + groups[0]
    return [[(h[1], h[2]) for h in g] for g in groups]


#: stored hits within R_r + unseen margin + epsilon + this of the robot (box test) feed the speed cap
#: on raw hits (more than the robot travels between two scans) and keep their track in memory
NEAR_MARGIN_M = 0.3


def near_reach_m(robot: RobotGeometry, c: ControllerParams) -> float:
    return robot.robot_radius_m + c.unseen_margin_m + c.epsilon_m + NEAR_MARGIN_M


#: at most this many hits are kept as the speed cap's evidence (the nearest; a 0.67 m box holds
#: about 2 x 1.3 m of surface at the 5 mm de-duplication grid, well under this)
NEAR_POINTS_MAX = 512


@cython.locals(x=cython.double, y=cython.double, reach=cython.double, px=cython.double, py=cython.double)
def near_points(prev: tuple[tuple[float, float], ...], prev_cells: tuple[tuple[int, int], ...],
                tracks: tuple[Track, ...], x: float, y: float,
                reach: float, work=None) -> tuple[tuple[tuple[float, float], ...], tuple[tuple[int, int], ...]]:
    """The speed cap's evidence: the hits within ``reach`` (box) of (x, y), the ones kept from the
    last scan first, then the tracks' points, one per 5 mm cell; returned with their cells.

    Not just the tracks' points: a track keeps its most recent ``track_points_max`` and lets older
    ones go, and with them the part of a surface its circle does not cover (hard world 12527 at
    20 Hz: a wall's stub 12 cm out of a round obstacle, one track for both; the stub's end left the
    track as the robot saw more of the circle, the refitted circle passed 10 cm inside it, and the
    robot drove into it). The world is static: a hit stays evidence while it is in reach.
    """
    out: list[tuple[float, float]] = []
    out_cells: list[tuple[int, int]] = []
    cells: set[tuple[int, int]] = set()
    sources = [(prev, prev_cells)] + [(t.points, t.cells) for t in tracks]
    if work is not None:
        work.near += sum(len(pts) for pts, _ in sources)
    for pts, pcs in sources:
        if len(pcs) != len(pts):            # a track without cells (none today): derive them
            pcs = tuple(_cell(p) for p in pts)
        for p, cl in zip(pts, pcs):
            px, py = p
            if -reach < px - x < reach and -reach < py - y < reach and cl not in cells:
                cells.add(cl)
                out.append(p)
                out_cells.append(cl)
    if len(out) > NEAR_POINTS_MAX:
        # the nearest, kept in their order (the continuations' sums rely on the hits keeping theirs)
        # (squared distances first, not a key lambda over x, y: see _stall_turn on cython/cython#5732)
        d2 = [(p[0] - x) ** 2 + (p[1] - y) ** 2 for p in out]
        order = sorted(sorted(range(len(out)), key=d2.__getitem__)[:NEAR_POINTS_MAX])
        out, out_cells = [out[i] for i in order], [out_cells[i] for i in order]
    return tuple(out), tuple(out_cells)


@cython.locals(x=cython.double, y=cython.double, reach=cython.double, px=cython.double, py=cython.double)
def _is_near(t: Track, x: float, y: float, reach: float) -> bool:
    for px, py in t.points:
        if -reach < px - x < reach and -reach < py - y < reach:
            return True
    return False


@cython.locals(hx=cython.double, hy=cython.double, gate=cython.double, extend_m=cython.double,
               best_err=cython.double, cx=cython.double, cy=cython.double, cr=cython.double, dx=cython.double,
               dy=cython.double, err=cython.double)
def _associate(hx: float, hy: float, circles, walls, gate: float, extend_m: float) -> int:
    """The track a hit belongs to (the one nearest it, within ``gate``), or -1."""
    best, best_err = -1, gate
    for tid, cx, cy, cr in circles:
        dx, dy = hx - cx, hy - cy
        err = abs(sqrt(dx * dx + dy * dy) - cr)
        if err < best_err:
            best, best_err = tid, err
    for tid, sg in walls:
        err = _wall_error(sg, hx, hy, extend_m)
        if err < best_err:
            best, best_err = tid, err
    return best


def update_tracks(tracks: tuple[Track, ...], next_id: int, pose: Pose, ranges_m: tuple[float, ...],
                  robot: RobotGeometry, c: ControllerParams, tick: int, period_s: float,
                  keep_id: int | tuple[int, ...] = -1, work=None) -> tuple[tuple[Track, ...], int]:
    """One perception update: associate hits to tracks, start tracks from new clusters, merge, expire.
    ``keep_id``: the track(s) being orbited (a group's members), never forgotten."""
    keep = (keep_id,) if isinstance(keep_id, int) else keep_id
    hits = hit_points(pose, ranges_m, robot)
    assigned: dict[int, list[tuple[int, float, float]]] = {}
    free: list[tuple[int, float, float]] = []
    circles = [(t.id, t.circle.x, t.circle.y, t.circle.radius) for t in tracks if t.segment is None]
    walls = [(t.id, t.segment) for t in tracks if t.segment is not None]
    units = len(hits) * (len(circles) + len(walls))        # each hit against each track
    for h in hits:
        best = _associate(h[1], h[2], circles, walls, c.associate_gate_m, c.wall_extend_m)
        if best >= 0:
            assigned.setdefault(best, []).append(h)
        else:
            free.append(h)
    out: list[Track] = []
    viewer = (pose.x, pose.y)
    for t in tracks:
        new_h = assigned.get(t.id)
        if new_h:
            new = [(hx, hy) for _, hx, hy in new_h]
            pts, cells, added, evicted = _add_points(t.points, t.cells, new, c.track_points_max)
            if not added:   # seen again, nothing new: no refit
                out.append(Track(t.id, t.circle, t.points, tick, t.cells, t.sums, t.segment))
                continue
            sums = add_sums(add_sums(t.sums, added, 1.0), evicted, -1.0) if t.sums else point_sums(pts, pts[0])
            fit = _refit(t.id, pts, cells, sums, t, tick, c, viewer)
            units += len(pts) * _GN_ITERATIONS       # a refit: at most a fit's iterations over its points
            if _round(fit, viewer) and not _round(t, viewer):
                # these hits would bend the track's circle round the robot: they are another
                # surface (start their own tracks); the track keeps its fit
                free.extend(new_h)
                out.append(Track(t.id, t.circle, t.points, tick, t.cells, t.sums, t.segment))
                continue
            out.append(fit)
        else:
            out.append(t)
    free.sort()     # beam order, for clustering neighbouring beams
    pending = list(_line_runs(_clusters(free, len(robot.sensor_poses), c.cluster_gap_m), c, viewer))
    while pending:
        cluster = pending.pop(0)
        pts, cells, _, _ = _add_points((), (), cluster, c.track_points_max)
        guess = initial_circle(pts, viewer, c.obstacle_radius_default_m)
        sums = point_sums(pts, pts[0])
        seg = _as_wall(pts, sums, c, viewer)
        circle = fit_circle(pts, guess, c, sums) if seg is None else _mid(seg)
        if seg is None and len(cluster) >= 3 and \
                math.hypot(circle.x - viewer[0], circle.y - viewer[1]) < circle.radius:
            # a circle round the robot is no obstacle: the cluster is concave seen from here (a
            # corner, or hits all round the robot joined beam to beam); split it at its farthest hit
            pending[:0] = _split_at_farthest(cluster, viewer)
            continue
        out.append(Track(next_id, circle, pts, tick, cells, sums, seg))
        next_id += 1
    units += len(out) * len(out) * 2                    # the merge's pair tests (at least one pass)
    out = _merge(out, c, keep, viewer)
    if work is not None:
        work.perception += units
    memory_ticks = c.obstacle_memory_s / period_s
    reach = near_reach_m(robot, c)
    return tuple(t for t in out if t.id in keep or tick - t.last_seen_tick <= memory_ticks
                 or _is_near(t, pose.x, pose.y, reach)), next_id


def _same(a: Track, b: Track, c: ControllerParams) -> bool:
    """Do two tracks describe one obstacle? Circles: a centre inside the other circle. A wall and
    another track: all the other's points on the wall's line, within a closed gap of its extent."""
    if a.segment is None and b.segment is None:
        return math.hypot(a.circle.x - b.circle.x, a.circle.y - b.circle.y) < max(a.circle.radius, b.circle.radius)
    w, o = (a, b) if a.segment is not None else (b, a)
    if not o.points:
        return False
    return all(_wall_error(w.segment, px, py, c.wall_join_m) <= c.wall_tolerance_m * 2.0  # type: ignore[arg-type]
               for px, py in o.points)


def _merge(tracks: list[Track], c: ControllerParams, keep: tuple[int, ...],
           viewer: tuple[float, float] = (0.0, 0.0)) -> list[Track]:
    """Merge tracks that describe the same obstacle (``_same``)."""
    merged = True
    while merged:
        merged = False
        for i in range(len(tracks)):
            for j in range(i + 1, len(tracks)):
                a, b = tracks[i], tracks[j]
                if _same(a, b, c):
                    kept, drop = (b, a) if b.id in keep else (a, b)
                    pts, cells, _, _ = _add_points(kept.points, kept.cells, list(drop.points), c.track_points_max)
                    sums = point_sums(pts, pts[0])
                    prev = kept if kept.segment is not None else drop if drop.segment is not None else kept
                    t = _refit(kept.id, pts, cells, sums, prev, max(a.last_seen_tick, b.last_seen_tick), c, viewer)
                    if _round(t, viewer) and not (_round(a, viewer) or _round(b, viewer)):
                        continue    # one circle round the robot: two surfaces, not one obstacle
                    if t.segment is not None and drop.segment is not None and kept.segment is not None:
                        t = Track(t.id, t.circle, t.points, t.last_seen_tick, t.cells, t.sums,
                                  _union(t.segment, drop.segment))
                    tracks[i] = t
                    del tracks[j]
                    merged = True
                    break
            if merged:
                break
    return tracks


# -- walls ------------------------------------------------------------------------------------

@cython.locals(x=cython.double, y=cython.double, extend_m=cython.double, x1=cython.double, y1=cython.double,
               x2=cython.double, y2=cython.double, ex=cython.double, ey=cython.double, L=cython.double,
               ux=cython.double, uy=cython.double, t=cython.double)
def _wall_error(seg: tuple[float, float, float, float], x: float, y: float, extend_m: float) -> float:
    """Distance of (x, y) from a wall's line if it projects within ``extend_m`` of the wall's extent,
    else infinity (a hit beyond the end of what was seen may still be the same wall)."""
    x1, y1, x2, y2 = seg
    ex, ey = x2 - x1, y2 - y1
    L = sqrt(ex * ex + ey * ey)
    if L <= 0.0:
        return sqrt((x - x1) * (x - x1) + (y - y1) * (y - y1))
    ux, uy = ex / L, ey / L
    t = (x - x1) * ux + (y - y1) * uy
    if t < -extend_m or t > L + extend_m:
        return math.inf
    return abs((x - x1) * uy - (y - y1) * ux)


def _line_fit(sums: tuple[float, ...]) -> tuple[float, float, float, float, float] | None:
    """(mx, my, ux, uy, rms): the points' centroid, principal direction and RMS distance from that
    line, from the fit statistics (O(1))."""
    ox, oy, n, sx, sy, sxx, syy, sxy = sums[:8]
    if n < 2:
        return None
    mx, my = sx / n, sy / n
    cxx, cyy, cxy = sxx / n - mx * mx, syy / n - my * my, sxy / n - mx * my
    half = 0.5 * (cxx - cyy)
    root = math.sqrt(half * half + cxy * cxy)
    lam_min = max(0.0, 0.5 * (cxx + cyy) - root)
    phi = 0.5 * math.atan2(2.0 * cxy, cxx - cyy)
    return mx + ox, my + oy, math.cos(phi), math.sin(phi), math.sqrt(lam_min)


def _as_wall(points: tuple[tuple[float, float], ...], sums: tuple[float, ...], c: ControllerParams,
             viewer: tuple[float, float], was_wall: bool = False) -> tuple[float, float, float, float] | None:
    """The wall these points describe, or None if they are not on a line long enough to be one.
    ``was_wall``: the track passed the circle test before; while its points still line up it is
    not retried (the circle fit on every scan of every wall was a third of a hard world's step)."""
    if len(points) < 3:
        return None
    fit = _line_fit(sums)
    if fit is None or fit[4] > c.wall_tolerance_m:
        return None
    mx, my, ux, uy, _ = fit
    ts = [(px - mx) * ux + (py - my) * uy for px, py in points]
    t0, t1 = min(ts), max(ts)
    if t1 - t0 < c.wall_min_length_m:
        return None
    # an arc of a circle also lines up over a short span: a wall only if no circle within the
    # radius limits explains the points markedly better than the line
    if was_wall:
        return (mx + t0 * ux, my + t0 * uy, mx + t1 * ux, my + t1 * uy)
    guess = initial_circle(points, viewer, c.obstacle_radius_default_m)
    circ = fit_circle(points, guess, c, sums)
    if circ.radius < 0.95 * c.obstacle_radius_max_m:
        res = math.sqrt(sum((math.hypot(px - circ.x, py - circ.y) - circ.radius) ** 2 for px, py in points) / len(points))
        if res < 0.5 * fit[4] or (fit[4] > 0.003 and res < 0.003):
            return None
    return (mx + t0 * ux, my + t0 * uy, mx + t1 * ux, my + t1 * uy)


def _union(seg: tuple[float, float, float, float], old: tuple[float, float, float, float]
           ) -> tuple[float, float, float, float]:
    """``seg`` extended to cover ``old``'s ends projected on it (when the two lines agree)."""
    x1, y1, x2, y2 = seg
    ex, ey = x2 - x1, y2 - y1
    L = math.hypot(ex, ey)
    if L <= 0.0:
        return seg
    ux, uy = ex / L, ey / L
    ts = [0.0, L] + [(px - x1) * ux + (py - y1) * uy for px, py in ((old[0], old[1]), (old[2], old[3]))]
    offs = [abs((px - x1) * uy - (py - y1) * ux) for px, py in ((old[0], old[1]), (old[2], old[3]))]
    ox, oy = old[2] - old[0], old[3] - old[1]
    lo = math.hypot(ox, oy)
    if max(offs) > 0.05 or (lo > 0.0 and abs(ux * oy - uy * ox) / lo > math.sin(math.radians(10.0))):
        return seg   # a different line: the new fit wins
    t0, t1 = min(ts), max(ts)
    return (x1 + t0 * ux, y1 + t0 * uy, x1 + t1 * ux, y1 + t1 * uy)


def _mid(seg: tuple[float, float, float, float]) -> Circle:
    """A wall's stand-in circle (its centre, radius 0): only for code that needs a point."""
    return Circle(0.5 * (seg[0] + seg[2]), 0.5 * (seg[1] + seg[3]), 0.0)


def _refit(tid: int, pts, cells, sums, prev: Track, tick: int, c: ControllerParams,
           viewer: tuple[float, float]) -> Track:
    """A track's new fit: a wall when its points line up (keeping the extent seen), else a circle."""
    seg = _as_wall(pts, sums, c, viewer, prev.segment is not None)
    if seg is not None:
        if prev.segment is not None:
            seg = _union(seg, prev.segment)
        return Track(tid, _mid(seg), pts, tick, cells, sums, seg)
    if prev.segment is not None and len(pts) >= 3:
        # it was a wall; its newest points no longer line up (a corner, a post beside it): keep
        # the wall while the old extent explains most of the points, else become a circle
        fit = _line_fit(sums)
        if fit is not None and fit[4] <= 2.0 * c.wall_tolerance_m:
            return Track(tid, prev.circle, pts, tick, cells, sums, prev.segment)
    guess = prev.circle if prev.segment is None else initial_circle(pts, viewer, c.obstacle_radius_default_m)
    return Track(tid, fit_circle(pts, guess, c, sums), pts, tick, cells, sums)


def _round(t: Track, viewer: tuple[float, float]) -> bool:
    """Is this track a circle with the robot's centre inside? (No obstacle can be: the robot is there.)"""
    return t.segment is None and math.hypot(t.circle.x - viewer[0], t.circle.y - viewer[1]) < t.circle.radius


def _split_at_farthest(cluster: list[tuple[float, float]],
                       viewer: tuple[float, float]) -> list[list[tuple[float, float]]]:
    """Two pieces of a cluster (>= 3 hits, beam order) that share its interior hit farthest from the
    viewer: for a corner seen from inside, the corner (hard world 69: a robot started in an arena's
    corner, all 16 beams' hits one cluster, its circle r = 0.72 m round the robot, which then turned
    on the spot for 135 s). Each piece is shorter than the cluster, so splitting ends."""
    i = max(range(1, len(cluster) - 1),
            key=lambda j: (cluster[j][0] - viewer[0]) ** 2 + (cluster[j][1] - viewer[1]) ** 2)
    return [cluster[:i + 1], cluster[i:]]


def _line_runs(clusters: list[list[tuple[float, float]]], c: ControllerParams,
               viewer: tuple[float, float]) -> list[list[tuple[float, float]]]:
    """Join neighbouring clusters (ring order) whose points line up, up to ``wall_join_m`` apart: a
    wall seen at range by beams farther apart than the cluster gap. Clusters that do not join stay."""
    if len(clusters) < 2:
        return clusters
    out: list[list[tuple[float, float]]] = [list(clusters[0])]
    for cl in clusters[1:]:
        last = out[-1]
        joined = last + cl
        if (math.hypot(cl[0][0] - last[-1][0], cl[0][1] - last[-1][1]) <= c.wall_join_m and len(joined) >= 3
                and _as_wall(tuple(joined), point_sums(joined, joined[0]), c, viewer) is not None):
            out[-1] = joined
        else:
            out.append(list(cl))
    return out


def oracle_tracks(obstacles: tuple[Circle | Shape, ...], tick: int) -> tuple[Track, ...]:
    """The scenario's true circles and walls as tracks (ids = their index), for comparison with perception."""
    out = []
    for i, o in enumerate(obstacles):
        if isinstance(o, Circle):
            out.append(Track(i, o, (), tick))
        else:
            (x1, y1), (x2, y2) = o.vertices[0], o.vertices[-1]
            out.append(Track(i, Circle(0.5 * (x1 + x2), 0.5 * (y1 + y2), 0.0), (), tick, segment=(x1, y1, x2, y2)))
    return tuple(out)
