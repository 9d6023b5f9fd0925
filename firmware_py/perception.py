"""Obstacles from range beams: hit points -> clusters -> circle fits, with a short memory (tracks).

Each track keeps the most recent hit points attributed to it (world frame) and refits its circle
whenever new points arrive, so an obstacle first seen by one or two beams gets an exact circle as
the robot moves and more of its surface is seen. A track that is not seen for ``obstacle_memory_s``
is dropped, except the one being orbited, which must not be forgotten when it leaves the beams.

The fit is geometric least squares (Gauss-Newton on centre and radius) with a weak prior on the
radius: with few points on a short arc the radius is ill-determined and the prior keeps it sane,
with many points the data decide. The result is clamped to [obstacle_radius_min_m, _max_m].
"""

from __future__ import annotations

import math

from firmware_py.avoidance.shapes import Shape
from firmware_py.frozen import frozen
from firmware_py.geometry import Circle, Pose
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

    @property
    def shape(self) -> Circle | Shape:
        """What avoidance goes around: the circle, or the capsule of radius 0 around the segment."""
        s = self.segment
        return self.circle if s is None else Shape(((s[0], s[1]), (s[2], s[3])), 0.0)


def find_track(tracks: tuple[Track, ...], track_id: int) -> Track | None:
    """The track with ``track_id``, or None (a plain loop: this runs every tick)."""
    for t in tracks:
        if t.id == track_id:
            return t
    return None


def hit_points(pose: Pose, ranges_m: tuple[float, ...], robot: RobotGeometry) -> list[tuple[int, float, float]]:
    """(beam index, x, y) in the world frame for every beam that reports an echo (< max range)."""
    c, s = math.cos(pose.theta), math.sin(pose.theta)
    out = []
    r_max = robot.beam_max_range_m
    for i, (rng, (mx, my, cy, sy)) in enumerate(zip(ranges_m, robot.sensor_frames)):
        if not (0.0 <= rng < r_max):
            continue
        # beam direction: rotate the sensor's (cos, sin) of yaw by theta (no per-beam trig)
        ux, uy = c * cy - s * sy, s * cy + c * sy
        out.append((i, pose.x + c * mx - s * my + rng * ux, pose.y + s * mx + c * my + rng * uy))
    return out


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


def _fit_geometric(points: tuple[tuple[float, float], ...], guess: Circle, c: ControllerParams) -> Circle:
    """Geometric circle fit with a weak radius prior, started from ``guess``; radius clamped."""
    cx, cy, r = guess.x, guess.y, guess.radius
    r_prior = c.obstacle_radius_default_m
    if len(points) >= 3:
        for _ in range(_GN_ITERATIONS):
            a00 = a01 = a02 = a11 = a12 = a22 = 0.0
            b0 = b1 = b2 = 0.0
            hypot = math.hypot
            for px, py in points:
                dx, dy = px - cx, py - cy
                rho = hypot(dx, dy)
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


def update_tracks(tracks: tuple[Track, ...], next_id: int, pose: Pose, ranges_m: tuple[float, ...],
                  robot: RobotGeometry, c: ControllerParams, tick: int, period_s: float,
                  keep_id: int | tuple[int, ...] = -1) -> tuple[tuple[Track, ...], int]:
    """One perception update: associate hits to tracks, start tracks from new clusters, merge, expire.
    ``keep_id``: the track(s) being orbited (a group's members), never forgotten."""
    keep = (keep_id,) if isinstance(keep_id, int) else keep_id
    hits = hit_points(pose, ranges_m, robot)
    assigned: dict[int, list[tuple[float, float]]] = {}
    free: list[tuple[int, float, float]] = []
    circles = [(t.id, t.circle.x, t.circle.y, t.circle.radius) for t in tracks]
    hypot, gate = math.hypot, c.associate_gate_m
    for h in hits:
        _, hx, hy = h
        best, best_err = -1, gate
        for tid, cx, cy, cr in circles:
            err = abs(hypot(hx - cx, hy - cy) - cr)
            if err < best_err:
                best, best_err = tid, err
        if best >= 0:
            assigned.setdefault(best, []).append((hx, hy))
        else:
            free.append(h)
    out: list[Track] = []
    for t in tracks:
        new = assigned.get(t.id)
        if new:
            pts, cells, added, evicted = _add_points(t.points, t.cells, new, c.track_points_max)
            if not added:   # seen again, nothing new: no refit
                out.append(Track(t.id, t.circle, t.points, tick, t.cells, t.sums))
                continue
            sums = add_sums(add_sums(t.sums, added, 1.0), evicted, -1.0) if t.sums else point_sums(pts, pts[0])
            out.append(Track(t.id, fit_circle(pts, t.circle, c, sums), pts, tick, cells, sums))
        else:
            out.append(t)
    viewer = (pose.x, pose.y)
    for cluster in _clusters(free, len(robot.sensor_poses), c.cluster_gap_m):
        pts, cells, _, _ = _add_points((), (), cluster, c.track_points_max)
        guess = initial_circle(pts, viewer, c.obstacle_radius_default_m)
        sums = point_sums(pts, pts[0])
        out.append(Track(next_id, fit_circle(pts, guess, c, sums), pts, tick, cells, sums))
        next_id += 1
    out = _merge(out, c, keep)
    memory_ticks = c.obstacle_memory_s / period_s
    return tuple(t for t in out if t.id in keep or tick - t.last_seen_tick <= memory_ticks), next_id


def _merge(tracks: list[Track], c: ControllerParams, keep: tuple[int, ...]) -> list[Track]:
    """Merge tracks whose circles describe the same obstacle (centre inside the other circle)."""
    merged = True
    while merged:
        merged = False
        for i in range(len(tracks)):
            for j in range(i + 1, len(tracks)):
                a, b = tracks[i], tracks[j]
                if math.hypot(a.circle.x - b.circle.x, a.circle.y - b.circle.y) < max(a.circle.radius, b.circle.radius):
                    kept, drop = (b, a) if b.id in keep else (a, b)
                    pts, cells, _, _ = _add_points(kept.points, kept.cells, list(drop.points), c.track_points_max)
                    sums = point_sums(pts, pts[0])
                    tracks[i] = Track(kept.id, fit_circle(pts, kept.circle, c, sums), pts,
                                      max(a.last_seen_tick, b.last_seen_tick), cells, sums)
                    del tracks[j]
                    merged = True
                    break
            if merged:
                break
    return tracks


def oracle_tracks(obstacles: tuple[Circle, ...], tick: int) -> tuple[Track, ...]:
    """The scenario's true circles as tracks (ids = their index), for comparison with perception."""
    return tuple(Track(i, o, (), tick) for i, o in enumerate(obstacles))
