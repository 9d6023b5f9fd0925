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

import dataclasses
import math

try:
    import cython
except ImportError:  # without Cython: its pure-Python mode's names, doing nothing
    from firmware_py.core import _cython as cython  # type: ignore[no-redef]
if cython.compiled:
    from cython.cimports.libc.math import sqrt
else:
    from math import sqrt

from typing import TYPE_CHECKING

from firmware_py.core import motion as motion_mod
from firmware_py.core.avoidance.shapes import Shape
from firmware_py.core.motion import Motion
from firmware_py.core.geometry import Circle, Pose, wrap_angle
from firmware_py.params import ControllerParams, RobotGeometry

if TYPE_CHECKING:
    from firmware_py.core.control_law import Continuations

_PRIOR_WEIGHT = 1e-3   # in units of "one hit point"; regularises only the degenerate short-arc case
_DEDUP_M = 0.005       # a new hit this close to a stored one adds nothing
_GN_ITERATIONS = 6
_ALGEBRAIC_MIN_POINTS = 8   # below this the geometric fit is cheap anyway
_GN_TOL_M = 1e-6     # stop when the update is below a micrometre


@cython.dataclasses.dataclass(frozen=True)
@cython.cclass
class Track:
    id: int
    circle: Circle
    points: tuple[tuple[float, float], ...]
    last_seen_tick: int
    cells: tuple[tuple[int, int], ...] = ()   #: 5 mm grid cell of each point (for de-duplication)
    sums: tuple[float, ...] = ()              #: the points' fit statistics (see point_sums)
    #: (x1, y1, x2, y2) when the points lie on a line: a wall (avoided as a segment, not a circle)
    segment: tuple[float, float, float, float] | None = None
    #: the tick each point was seen at (parallel to ``points``): the history a velocity is fitted to
    ticks: tuple[int, ...] = ()
    #: a mover's constant-velocity estimate (``motion.Motion``), None for a static track
    motion: Motion | None = None
    #: the last tick its history was tested for motion (``_motion_check``); -1: never
    checked_tick: int = -1
    #: the beam that saw each point (parallel to ``points``): one beam's hits on a line along itself
    #: are something that moved along it, not a wall
    beams: tuple[int, ...] = ()
    #: the last tick this young static track's new hits lay where a beam had passed freely before
    #: (something came in: possibly a mover not yet known as one; the supervisor's brake zone
    #: treats it as one at ``mover_max_speed_m_s``); -1: never
    suspect_tick: int = -1
    #: scans in a row in which a beam saw free deep inside this static circle (``refute_depth_m``):
    #: evidence against the fit (a circle bulging into free space where a wall meets an obstacle)
    refuted: int = 0
    #: ``shape``'s cache: not state (eq, hash and replace() ignore it; ``hash=False`` said, since
    #: Cython's dataclass hashes a compare=False field where the standard library's does not)
    _shape: Circle | Shape | None = cython.dataclasses.field(default=None, init=False, compare=False, hash=False,
                                                             repr=False)

    @property
    def moving(self) -> bool:
        """A mover: walls and fitted segments never are."""
        return self.motion is not None

    @property
    def velocity(self) -> tuple[float, float]:
        """(vx, vy) in m/s: (0, 0) for a static track."""
        m = self.motion
        return (0.0, 0.0) if m is None else (m.vx, m.vy)

    @property
    def shape(self) -> Circle | Shape:
        """What avoidance goes around: the circle, or the capsule of radius 0 around the segment
        (made once per track and kept in ``_shape``: compiled, the class's own code may write its
        frozen field; as plain Python, object.__setattr__ gets past the frozen __setattr__)."""
        sh = self._shape
        if sh is None:
            s = self.segment
            sh = self.circle if s is None else Shape(((s[0], s[1]), (s[2], s[3])), 0.0)
            if cython.compiled:
                self._shape = sh     # type: ignore[misc]  # the class's own C code may write its field
            else:
                object.__setattr__(self, "_shape", sh)
        return sh


@cython.dataclasses.dataclass(frozen=True)
@cython.cclass
class PerceptionState:
    """What the perception keeps between ticks (``ControllerState.perception``)."""

    tracks: tuple[Track, ...] = ()
    next_track_id: int = 0
    #: the hits near the robot (``near_points``, refreshed with each scan): the speed cap's raw
    #: evidence, kept while in reach even when their track has let them go
    near: tuple[tuple[float, float], ...] = ()
    near_cells: tuple[tuple[int, int], ...] = ()   #: the 5 mm cell of each of ``near`` (de-duplication)
    #: the beams of the last two scans (``free_rays``): where both saw through a straight run's
    #: assumed continuation, the speed cap's ``unseen_end_m`` stops there
    free: tuple = ()
    #: the beams of the scans of the last ``mover_window_s`` as (tick, heading, free_rays): what a
    #: motion is checked against (a beam cannot have passed through where a mover is said to have
    #: been; one beam sweeping with the robot's turn is no evidence of motion)
    rays_hist: tuple = ()
    #: the straight-run continuations of ``near`` (``control_law.Continuations``): a cache, not state
    #: (``hash=False`` on each field out of eq: Cython's dataclass would hash it, the standard library's not)
    conts: Continuations | None = cython.dataclasses.field(default=None, compare=False, hash=False, repr=False)


@cython.locals(t=Track)
def find_track(tracks: tuple[Track, ...], track_id: int) -> Track | None:
    """The track with ``track_id``, or None (a plain loop: this runs every tick)."""
    for t in tracks:
        if t.id == track_id:
            return t
    return None


@cython.locals(c=cython.double, s=cython.double, r_max=cython.double, rng=cython.double, mx=cython.double,
               my=cython.double, cy=cython.double, sy=cython.double, ux=cython.double, uy=cython.double,
               x=cython.double, y=cython.double, pose=Pose)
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
               y=cython.double, pose=Pose)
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
                new: list[tuple[float, float]], cap: int, old_ticks: tuple[int, ...] = (),
                new_ticks: int | tuple[int, ...] = 0, old_beams: tuple[int, ...] = (),
                new_beams: tuple[int, ...] = ()) -> tuple[tuple, tuple, list, list, tuple, tuple]:
    """Append the hits that fall in a 5 mm grid cell not yet occupied; keep the most recent ``cap``.
    ``old_ticks`` / ``new_ticks``: when each was seen (one tick for all new ones, or one each);
    ``old_beams`` / ``new_beams``: by which beam (-1: not known). Returns (points, cells, added,
    evicted, ticks, beams)."""
    seen = set(old_cells)
    pts, cells = list(old), list(old_cells)
    ticks = list(old_ticks) if len(old_ticks) == len(old) else [0] * len(old)
    beams = list(old_beams) if len(old_beams) == len(old) else [-1] * len(old)
    added = []
    for i, p in enumerate(new):
        c = _cell(p)
        if c not in seen:
            seen.add(c)
            pts.append(p)
            cells.append(c)
            ticks.append(new_ticks if isinstance(new_ticks, int) else new_ticks[i])
            beams.append(new_beams[i] if len(new_beams) == len(new) else -1)
            added.append(p)
    if len(pts) > cap:
        return tuple(pts[-cap:]), tuple(cells[-cap:]), added, pts[:-cap], tuple(ticks[-cap:]), tuple(beams[-cap:])
    return tuple(pts), tuple(cells), added, [], tuple(ticks), tuple(beams)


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


@cython.locals(x=cython.double, y=cython.double, reach=cython.double, px=cython.double, py=cython.double, t=Track)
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


#: a hit this near a mover's trail (beyond its radius) is taken as the mover's
TRAIL_MARGIN_M = 0.03


def outside_trails(points: tuple[tuple[float, float], ...], cells: tuple[tuple[int, int], ...], movers,
                   robot_radius_m: float = 0.0) -> tuple[tuple[tuple[float, float], ...], tuple[tuple[int, int], ...]]:
    """The points (and their cells) that lie on no mover's trail: the band its disc swept from where it
    was first seen to move to where it is now. A static surface cannot be where a mover walked, so
    what lies there was the mover (hits kept from before it was known to move)."""
    segs = [(t.motion.x0, t.motion.y0, t.circle.x, t.circle.y, t.circle.radius + TRAIL_MARGIN_M) for t in movers]
    keep_p, keep_c = [], []
    for p, cl in zip(points, cells):
        px, py = p
        on = False
        for x0, y0, x1, y1, r in segs:
            ex, ey = x1 - x0, y1 - y0
            l2 = ex * ex + ey * ey
            u = 0.0 if l2 <= 0.0 else max(0.0, min(1.0, ((px - x0) * ex + (py - y0) * ey) / l2))
            dx, dy = px - (x0 + u * ex), py - (y0 + u * ey)
            if dx * dx + dy * dy < r * r:
                on = True
                break
        if not on:
            keep_p.append(p)
            keep_c.append(cl)
    if len(keep_p) == len(points):
        return points, cells
    return tuple(keep_p), tuple(keep_c)


@cython.locals(x=cython.double, y=cython.double, reach=cython.double, px=cython.double, py=cython.double)
def _is_near(t: Track, x: float, y: float, reach: float) -> bool:
    for px, py in t.points:
        if -reach < px - x < reach and -reach < py - y < reach:
            return True
    return False


@cython.locals(hx=cython.double, hy=cython.double, gate=cython.double, extend_m=cython.double,
               best_err=cython.double, cx=cython.double, cy=cython.double, cr=cython.double, dx=cython.double,
               dy=cython.double, err=cython.double)
def _associate(hx: float, hy: float, circles, walls, gate: float, extend_m: float, movers=()) -> int:
    """The track a hit belongs to (the one nearest it, within ``gate``), or -1. ``movers``: (id, x, y,
    radius, slack) of the movers at their predicted places, the slack (m) their estimate's
    uncertainty: a hit that far off a mover's predicted surface is still as near as one on it."""
    best, best_err = -1, gate
    for tid, cx, cy, cr in circles:
        dx, dy = hx - cx, hy - cy
        err = abs(sqrt(dx * dx + dy * dy) - cr)
        if err < best_err:
            best, best_err = tid, err
    for tid, cx, cy, cr, slack in movers:
        dx, dy = hx - cx, hy - cy
        err = max(0.0, abs(sqrt(dx * dx + dy * dy) - cr) - slack)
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
    """One perception update (``perceive``) as (tracks, next id)."""
    p = perceive(tracks, next_id, pose, ranges_m, robot, c, tick, period_s, keep_id, work)
    return p.tracks, p.next_id


@cython.dataclasses.dataclass(frozen=True)
@cython.cclass
class Perceived:
    """What one scan made of the world: the tracks, the next track id, the hits that belong to no
    mover (what the route memory may keep: a mover's hits are no lasting obstacle), and the points
    free space refuted (their cells leave the route memory)."""

    tracks: tuple[Track, ...]
    next_id: int
    static_hits: tuple[tuple[float, float], ...]
    vacated: tuple[tuple[float, float], ...] = ()


def perceive(tracks: tuple[Track, ...], next_id: int, pose: Pose, ranges_m: tuple[float, ...],
             robot: RobotGeometry, c: ControllerParams, tick: int, period_s: float,
             keep_id: int | tuple[int, ...] = -1, work=None, history=(), rays=None) -> Perceived:
    """One perception update: associate hits to tracks (a mover's at its predicted place, first),
    follow the movers, start tracks from new clusters, test static circle tracks for motion (a
    mover found drops the static fragments of its trail), merge, expire. ``keep_id``: the track(s)
    being orbited (a group's members), never forgotten. ``history``: the recent scans' beams (a
    motion must agree with them: ``motion.contradictions``). With ``c.movers`` off nothing of the motion
    runs and the static perception is what it always was. ``rays``: this scan's ``free_rays`` when
    the caller has them (the step does), else made here for the refutation."""
    keep = (keep_id,) if isinstance(keep_id, int) else keep_id
    hits = hit_points(pose, ranges_m, robot)
    movers_on = c.movers
    if movers_on and rays is None:
        rays = free_rays(pose, ranges_m, robot)
    assigned: dict[int, list[tuple[int, float, float]]] = {}
    free: list[tuple[int, float, float]] = []
    preds: dict[int, Motion] = {}
    mcircles = []
    circles = []
    for t in tracks:
        if t.segment is not None:
            continue
        if t.motion is not None:
            m = motion_mod.predict(t.motion, tick, period_s, c.mover_accel_m_s2)
            preds[t.id] = m
            mcircles.append((t.id, m.x, m.y, t.circle.radius, min(MOVER_SLACK_MAX_M, 2.0 * motion_mod.position_sigma(m))))
        else:
            circles.append((t.id, t.circle.x, t.circle.y, t.circle.radius))
    walls = [(t.id, t.segment) for t in tracks if t.segment is not None]
    units = len(hits) * (len(circles) + len(walls) + len(mcircles))        # each hit against each track
    for h in hits:
        # a mover at its predicted place with the slack of its uncertainty: the nearest surface wins
        best = _associate(h[1], h[2], circles, walls, c.associate_gate_m, c.wall_extend_m, mcircles)
        if best >= 0:
            assigned.setdefault(best, []).append(h)
        else:
            free.append(h)
    out: list[Track] = []
    viewer = (pose.x, pose.y)
    mover_hits: set[int] = set()
    gone: list[tuple[float, float]] = []
    started: list[Track] = []
    for t in tracks:
        new_h = assigned.get(t.id)
        if t.id in preds:
            if new_h:
                mover_hits.update(h[0] for h in new_h)
            cost = [0]
            nt = _follow(t, preds[t.id], new_h, tick, c, period_s, history,
                         robot.beam_max_range_m, cost)
            units += (len(new_h) if new_h else 0) + cost[0]
            if nt is not None:
                out.append(nt)
            continue
        if new_h and movers_on and t.segment is None:
            # an established circle (many hits over a second, fitting it to a centimetre) takes only
            # hits on its surface: one 3 cm or more off it is another surface (a person brushing past
            # a pillar), which starts its own track instead of bending the pillar's circle
            off = [h for h in new_h if _residual(t.circle, h[1], h[2]) > ESTABLISHED_GATE_M]
            if off and _established(t, tick, period_s):
                free.extend(off)
                new_h = [h for h in new_h if h not in off]
        if new_h:
            new = [(hx, hy) for _, hx, hy in new_h]
            pts, cells, added, evicted, ticks, beams = _add_points(t.points, t.cells, new, c.track_points_max,
                                                                   t.ticks, tick, t.beams, tuple(h[0] for h in new_h))
            if not added:   # seen again, nothing new: no refit
                out.append(Track(t.id, t.circle, t.points, tick, t.cells, t.sums, t.segment, t.ticks, None,
                                 t.checked_tick, t.beams, t.suspect_tick))
                continue
            sums = add_sums(add_sums(t.sums, added, 1.0), evicted, -1.0) if t.sums else point_sums(pts, pts[0])
            fit = _refit(t.id, pts, cells, sums, t, tick, c, viewer, ticks, beams=beams,
                         rays=rays if movers_on else ())
            units += len(pts) * _GN_ITERATIONS       # a refit: at most a fit's iterations over its points
            if movers_on and rays:
                units += len(rays)                   # the trail test of a line fit
            if (_round(fit, viewer) and not _round(t, viewer)) or \
                    (c.concave_split and fit.segment is None and _facing(fit.circle, sums, viewer) and
                     not (t.segment is None and _facing(t.circle, t.sums, viewer))):
                # these hits would bend the track's circle round the robot, or turn its arc towards
                # the robot: they are another surface (start their own tracks); the track keeps its
                # fit. The concave arc is two surfaces side by side (a post before a larger
                # obstacle, hard 10940 at 20 Hz: fitted as one, a 0.7 m circle round the target
                # that covered the free space the beams crossed, and whose cap held the robot at
                # its edge for 70 s): a surface a beam meets curves away from it.
                free.extend(new_h)
                out.append(Track(t.id, t.circle, t.points, tick, t.cells, t.sums, t.segment, t.ticks, None,
                                 t.checked_tick, t.beams, t.suspect_tick))
                continue
            young = len(fit.ticks) == len(fit.points) and fit.ticks and (tick - min(fit.ticks)) * period_s < 1.0
            if movers_on and fit.segment is None and (young or (tick - fit.checked_tick) * period_s >= MOTION_CHECK_S):
                mv = _motion_check(fit, tick, c, period_s, viewer, history, robot.sensor_frames)
                units += len(fit.points) * motion_mod.CV_ITERATIONS * 2 + sum(len(r) for _, _, r in history)
                if mv.motion is not None:
                    mover_hits.update(h[0] for h in new_h)
                    gone.extend(p for p in fit.points if p not in mv.points)
                    started.append(mv)
                fit = mv
            out.append(fit)
        else:
            out.append(t)
    free.sort()     # beam order, for clustering neighbouring beams
    pending = list(_line_runs(_clusters(free, len(robot.sensor_poses), c.cluster_gap_m), c, viewer))
    beam_of = {(hx, hy): i for i, hx, hy in free}
    while pending:
        cluster = pending.pop(0)
        pts, cells, _, _, ticks, beams = _add_points((), (), cluster, c.track_points_max, (), tick, (),
                                                     tuple(beam_of.get(p, -1) for p in cluster))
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
        link = _young_suspect_near(out, circle, tick, period_s, c) if movers_on and seg is None else None
        if link is not None:
            # the same mover seen by the next beam: it joins the young suspect it came from, so its
            # history spans two directions (one beam alone cannot tell a crossing motion)
            i, t = link
            pts2, cells2, _, _, ticks2, beams2 = _add_points(t.points, t.cells, list(pts), c.track_points_max, t.ticks,
                                                             ticks, t.beams, beams)
            fit = _refit(t.id, pts2, cells2, point_sums(pts2, pts2[0]), t, tick, c, viewer, ticks2, beams=beams2)
            mv = _motion_check(fit, tick, c, period_s, viewer, history, robot.sensor_frames)
            units += len(pts2) * (motion_mod.CV_ITERATIONS * 2 + _GN_ITERATIONS)
            if mv.motion is not None:
                gone.extend(p for p in fit.points if p not in mv.points)
                started.append(mv)
            out[i] = mv
            continue
        out.append(Track(next_id, circle, pts, tick, cells, sums, seg, ticks, None, tick, beams))
        next_id += 1
    if movers_on and history:
        out = [_suspected(t, tick, period_s, history, robot.sensor_frames) for t in out]
    if started:
        # the static fragments of a new mover's trail (its hits that started tracks of their own
        # before it was known to move) go with it
        out, frag = _drop_fragments(out, started)
        gone.extend(frag)
        units += len(out) * len(started)
    units += len(out) * len(out) * 2                    # the merge's pair tests (at least one pass)
    out = _merge(out, c, keep, viewer)
    if c.refute_depth_m > 0.0 and not any(t.motion is not None for t in out):
        if rays is None:
            rays = free_rays(pose, ranges_m, robot)
        units += len(out) * len(rays)
        out = _refuted(out, tracks, rays, c, tick, period_s, pose, robot.robot_radius_m + c.epsilon_m)
    if work is not None:
        work.perception += units
    memory_ticks = c.obstacle_memory_s / period_s
    mover_ticks = c.mover_memory_s / period_s
    reach = near_reach_m(robot, c)
    kept = tuple(t for t in out if ((tick - t.last_seen_tick <= mover_ticks) if t.motion is not None else (
        t.id in keep or tick - t.last_seen_tick <= memory_ticks or _is_near(t, pose.x, pose.y, reach))))
    static_hits = tuple((hx, hy) for i, hx, hy in hits if i not in mover_hits) if mover_hits else \
        tuple((hx, hy) for _, hx, hy in hits)
    return Perceived(kept, next_id, static_hits, tuple(gone))


@cython.locals(d_in=cython.double, dx=cython.double, dy=cython.double, s=cython.double, ex=cython.double,
               ey=cython.double, r=cython.double)
def _deep_pass(circle: Circle, rays, depth_m: float) -> bool:
    """A beam saw free closer to the circle's centre than its radius less the depth (the greater of
    ``depth_m`` and a third of the radius: a fit a little too large is no contradiction)."""
    r = circle.radius
    d_in = r - max(depth_m, r / 3.0)
    if d_in <= 0.0:
        return False
    for x, y, ux, uy, free in rays:
        dx, dy = circle.x - x, circle.y - y
        s = dx * ux + dy * uy
        if s < 0.0:
            s = 0.0
        elif s > free:
            s = free
        ex, ey = dx - s * ux, dy - s * uy
        if ex * ex + ey * ey < d_in * d_in:
            return True
    return False


#: a circle fitted to fewer hits has the prior's radius (``obstacle_radius_default_m``), not the
#: data's: a beam beside it says the radius is wrong, not that nothing is there
REFUTE_MIN_POINTS = 6
#: ... and one no hit has renewed for this long (s): a person who stood and walks on leaves free space
#: where its track was, and the track's history is what the motion check needs
REFUTE_AGE_S = 2.0
#: ... and for a track once a suspect (a person, perhaps, who stood there), this long (s)
REFUTE_SUSPECT_AGE_S = 10.0


@cython.locals(t=Track)
def suspect_of_late(t: Track, tick: int, period_s: float) -> bool:
    """Marked a suspect within ``SUSPECT_HOLD_S``: what the supervisor treats as a possible mover."""
    return t.suspect_tick >= 0 and (tick - t.suspect_tick) * period_s <= SUSPECT_HOLD_S


def _within(circle: Circle, pose: Pose | None, reach_m: float) -> bool:
    """The circle's surface is within ``reach_m`` of the robot's centre (None: anywhere)."""
    return pose is None or math.hypot(circle.x - pose.x, circle.y - pose.y) - circle.radius < reach_m


def _refuted(out: list[Track], before: tuple[Track, ...], rays, c: ControllerParams, tick: int,
             period_s: float, pose: Pose | None = None, reach_m: float = math.inf) -> list[Track]:
    """The tracks without the static circles free space has refuted for ``refute_scans`` scans in a
    row; each one's count carried over (by id). Only a remembered shape that could hold the robot
    is tested: its surface within ``reach_m`` of the robot (R_r + epsilon: where the speed cap acts),
    no hit has renewed it for ``REFUTE_AGE_S`` (``REFUTE_SUSPECT_AGE_S`` if it was ever a suspect),
    fitted to ``REFUTE_MIN_POINTS`` hits or more, not a suspect of late (``SUSPECT_HOLD_S``: while
    the supervisor keeps its brake zone). A track once a suspect was kept from refutation for good
    before: hard 11810, a circle fitted between two posts and marked a suspect at the run's start,
    the robot inside its margin, held at v = 0 for 122.7 s while the beams saw through it; with the
    2 s age of the others instead, 5 of 1,000 crowd worlds changed and 3 fewer were reached. And
    none while a mover is followed (``perceive``: near people, free space through a
    shape is no evidence that nothing was there). Anywhere in the beams' reach, it also dropped the
    ghosts people leave as they walk and changed how the robot met them (crowd 559 at 20 Hz: a
    contact at 4 cm/s with a 0.79 m/s person; crowd 271, refuting beside people: one at 5.7 cm/s with
    a 1.2 m/s person).
    A circle first fitted to a hit or two on a short arc sits at the default radius behind them and
    the beams beside pass through it until more of the surface is seen (tried on every track: 8 more
    stalls in 1,000 hard worlds and 6 mm least clearance). A person who stood and walks on leaves free
    space where its track was: refuted at once, the track and the history the motion check needs went
    with it (crowd 601 and 171 at 20 Hz: walked into the stopped robot), and a suspect's brake zone
    with a suspect (crowd 176: a 1.33 m/s person met the robot braking at 2.1 cm/s). Walls and movers
    are not tested: a beam along a wall's line is no evidence against it, and a mover is where its
    estimate puts it. The hits stay in the near points and the route memory (the speed cap on them
    still holds): only the fitted shape goes, and the next scans' hits make what they show. A circle
    of fewer hits that the beams see through is not dropped but put behind its hits (``_behind``)."""
    counts = {t.id: t.refuted for t in before if t.refuted}
    age = max(1, int(round(REFUTE_AGE_S / period_s)))
    once_age = max(1, int(round(REFUTE_SUSPECT_AGE_S / period_s)))
    kept: list[Track] = []
    for t in out:
        if t.segment is None and t.motion is None and not suspect_of_late(t, tick, period_s) \
                and t.last_seen_tick <= tick - (age if t.suspect_tick < 0 else once_age) \
                and _within(t.circle, pose, reach_m) and _deep_pass(t.circle, rays, c.refute_depth_m):
            if len(t.points) < REFUTE_MIN_POINTS:
                # too few hits to judge the fit: the circle goes behind them instead (as seen now)
                n = 0
                behind = _behind(t, pose)
                if behind is not None:
                    t = dataclasses.replace(t, circle=behind)
            else:
                n = counts.get(t.id, 0) + 1
                if n >= c.refute_scans:
                    continue
        else:
            n = 0
        if n != t.refuted:
            t = dataclasses.replace(t, refuted=n)
        kept.append(t)
    return kept


def _behind(t: Track, pose: Pose | None) -> Circle | None:
    """A few-hit track's circle, placed behind its hits as seen from ``pose`` (its radius kept, its
    centre that far beyond the hits' centroid along the line of sight), when its centre is not at
    least half a radius behind them now; else None. A circle at the default radius made from a hit
    or two sits where the beam that made it pointed: a grazing beam put it along a surface, not
    behind it (box 148 at 20 Hz: a 0.25 m circle centred on a 0.63 m obstacle's surface, its two
    hits, bulging 0.25 m into free space next to the robot, whose shape cap held it at v = 0 for 50 s
    while the beams saw through it; too few hits to be refuted)."""
    if pose is None or not t.points:
        return None
    n = len(t.points)
    mx = sum(p[0] for p in t.points) / n
    my = sum(p[1] for p in t.points) / n
    lx, ly = mx - pose.x, my - pose.y
    d = math.hypot(lx, ly)
    if d < 1e-9:
        return None
    ux, uy = lx / d, ly / d
    c = t.circle
    if (c.x - mx) * ux + (c.y - my) * uy >= 0.5 * c.radius:
        return None
    return Circle(mx + c.radius * ux, my + c.radius * uy, c.radius)


#: an established circle track takes hits this near its surface only (m); see ``_established``
ESTABLISHED_GATE_M = 0.03


@cython.locals(circle=Circle)
def _residual(circle: Circle, x: float, y: float) -> float:
    return abs(math.hypot(x - circle.x, y - circle.y) - circle.radius)


def _established(t: Track, tick: int, period_s: float) -> bool:
    """A static circle track seen for a second or more, with a dozen hits or more that its circle
    fits to 1 cm RMS: its surface is known, and a hit several centimetres off it is not on it."""
    n = len(t.points)
    if t.segment is not None or n < 12 or len(t.ticks) != n or (tick - min(t.ticks)) * period_s < 1.0:
        return False
    return _rms(t) <= 0.01


def _rms(t: Track) -> float:
    """The RMS distance of a circle track's points from its circle."""
    if not t.points:
        return 0.0
    return math.sqrt(sum(_residual(t.circle, px, py) ** 2 for px, py in t.points) / len(t.points))


#: how long a mover's hits stay its points (s): its recent surface, not its trail
MOVER_POINTS_S = 0.1
#: a mover's starting uncertainty: position (m), velocity (m/s), radius (m)
_P0_POS_M, _P0_VEL_M_S, _P0_R_M = 0.03, 0.15, 0.05
#: ... and its velocity across the beam when one beam alone saw it (m/s)
_P0_VEL_ACROSS_M_S = 0.7
#: a static circle track's history is tested for motion at most this often (s)
MOTION_CHECK_S = 0.1
#: a mover takes hits this far (at most) beyond its predicted surface, for its uncertainty (m)
MOVER_SLACK_MAX_M = 0.4
#: a manoeuvre widens a mover's estimate by these (position m, velocity m/s)
MANOEUVRE_POS_M, MANOEUVRE_VEL_M_S = 0.1, 1.0
#: the motion test: a constant velocity must explain the window's hits to this RMS (m), and the
#: static circle must explain them markedly worse (twice the RMS, plus this)
MOVER_FIT_RMS_M = 0.015
MOVER_STATIC_EXCESS_M = 0.005
#: ... over at least this many hits spanning at least this long (s)
MOVER_MIN_POINTS, MOVER_MIN_SPAN_S = 6, 0.12
#: a motion so plain that free space need not confirm it: this many hits, fitted by the moving circle
#: to this rms (m) and by a standing one this many times worse (a person walking at the robot along
#: its beams leaves no beam passing freely where it then is: crowd 171 was seen to move 0.35 s late,
#: 0.09 m from the robot, and walked into it at rest)
MOVER_PLAIN_POINTS, MOVER_PLAIN_RMS_M, MOVER_PLAIN_RATIO = 12, 0.002, 10.0
#: one beam's hits are evidence of motion only while the robot turned less than this (rad)
ONE_BEAM_TURN_RAD = 0.15
#: a mover's radius is kept within these (a person, a trolley, a small robot)
MOVER_RADIUS_MIN_M, MOVER_RADIUS_MAX_M = 0.2, 0.6


#: the standing test: at most this many scans of the history, evenly spread over it
STANDING_SCANS = 12
#: ... takes the hits within this of the mover's surface where its motion put it then (m), widened by
#: what its speed moves it over the scan's age, up to ``MOVER_SLACK_MAX_M``
STANDING_GATE_M = 0.05
#: ... and finds it standing when a standing circle explains them to ``MOVER_FIT_RMS_M`` and the
#: motion improves on that by no more than this (m)
STANDING_EXCESS_M = 0.002


def _standing(m: Motion, tick: int, period_s: float, history, r_max: float, cost=None) -> Circle | None:
    """The motion test the other way round, on the hits of the recent scans (``history``) at the
    mover's surface where its estimate put it then: a circle standing still explains them to
    ``MOVER_FIT_RMS_M``, and the motion no better (by ``STANDING_EXCESS_M``): that standing circle,
    else None. Why: a mover seen by one to three beams of a robot at rest has its motion across those
    beams unobserved, and its filter keeps a drift of 0.05-0.2 m/s that the still rule never sees
    (hard 10801 at 20 Hz: the robot yielded 8.75 s to an obstacle that stood; box 601, 775, 801).
    The hits say it: they stand. A real mover's hits move with it and fit a standing circle markedly
    worse (the motion test's own criterion), or lie where a beam looking the same way passed freely
    at the window's newest or oldest scan. One beam on a person crossing it can still look standing
    for a while (its range changes by the curvature only; crowd 601 at 20 Hz, found standing at once,
    was walked into the robot): hence the caller asks it to hold for ``mover_standing_s``, in which
    the person leaves that beam or changes its range. Bounded: ``STANDING_SCANS`` scans,
    their beams each, and two fits of the hits kept (added to ``cost[0]``)."""
    n = len(history)
    if n < 3:
        return None
    stride = max(1, (n + STANDING_SCANS - 1) // STANDING_SCANS)
    speed = m.speed
    pts: list[tuple[float, float]] = []
    taus: list[float] = []
    tks: list[int] = []
    dirs: list[tuple[float, float]] = []
    seen = 0
    for j in range(n - 1, -1, -stride):
        tk, _, rays = history[j]
        tau = (tk - tick) * period_s
        cx, cy = m.x + m.vx * tau, m.y + m.vy * tau
        gate = min(MOVER_SLACK_MAX_M, STANDING_GATE_M + speed * -tau)
        got = False
        for ox, oy, ux, uy, free in rays:
            if free >= r_max:
                continue
            d = free + FREE_MARGIN_M
            hx, hy = ox + ux * d, oy + uy * d
            if abs(math.hypot(hx - cx, hy - cy) - m.r) <= gate:
                pts.append((hx, hy))
                taus.append(tau)
                tks.append(tk)
                dirs.append((ux, uy))
                got = True
        seen += 1 if got else 0
        if cost is not None:
            cost[0] += len(rays)
    if cost is not None:
        cost[0] += 2 * motion_mod.CV_ITERATIONS * len(pts)
    if len(pts) < MOVER_MIN_POINTS or seen < 3 or -min(taus) < MOVER_MIN_SPAN_S:
        return None
    # free space first: a hit where the newest or the oldest scan's beam looking the same way passed
    # freely is motion, whatever a circle fits (one beam on a person crossing it: the hits lie along
    # the beam, and a standing circle grazing the beam explains them)
    ends = (history[n - 1], history[(n - 1) % stride])
    if cost is not None:
        cost[0] += 2 * len(pts) * (len(ends[0][2]) + len(ends[1][2]))
    if motion_mod.conflicts(pts, tks, dirs, ends) > 0:
        return None
    static = motion_mod.cv_fit(pts, taus, m.x, m.y, m.r, w_v=1e9)
    if static is None or static[5] > MOVER_FIT_RMS_M:
        return None
    moving = motion_mod.cv_fit(pts, taus, m.x, m.y, m.r, v0=(m.vx, m.vy), w_r=motion_mod.W_R_MOVER)
    if moving is not None and static[5] > moving[5] + STANDING_EXCESS_M:
        return None
    return Circle(static[0], static[1], min(max(static[4], MOVER_RADIUS_MIN_M), MOVER_RADIUS_MAX_M))


def _follow(t: Track, m: Motion, new_h, tick: int, c: ControllerParams, period_s: float,
            history=(), r_max: float = math.inf, cost=None) -> Track | None:
    """A mover's track after this scan: its estimate updated by each hit (the prediction when none
    fits), static again after ``mover_still_s`` still (slower than ``mover_still_m_s``, or gone no
    farther than that speed allows), or when its recent hits have stood (``_standing``, tested every
    ``MOTION_CHECK_S``) for ``mover_standing_s``."""
    used: list[tuple[float, float]] = []
    rejected = []
    for _, hx, hy in new_h or ():
        u = motion_mod.update(m, hx, hy, c.mover_sigma_m)
        if u is not None:
            m = u
            used.append((hx, hy))
        else:
            rejected.append((hx, hy))
    if rejected and not used:
        # its hits are where its surface is, not where the constant velocity put it: a manoeuvre
        # (a turn, a stop, a step back); the estimate is widened and the hits tried again, so the
        # track follows the person instead of coasting on and leaving its hits to a new static track
        m = motion_mod.widened(m, MANOEUVRE_POS_M, MANOEUVRE_VEL_M_S)
        for hx, hy in rejected:
            u = motion_mod.update(m, hx, hy, c.mover_sigma_m)
            if u is not None:
                m = u
                used.append((hx, hy))
    if m.r < MOVER_RADIUS_MIN_M or m.r > MOVER_RADIUS_MAX_M:
        m = Motion(m.x, m.y, m.vx, m.vy, min(max(m.r, MOVER_RADIUS_MIN_M), MOVER_RADIUS_MAX_M), m.P, m.tick,
                   m.x0, m.y0, m.since_tick, m.still_tick, m.still_x, m.still_y, m.standing_tick)
    r = m.r
    if not used:
        return Track(t.id, Circle(m.x, m.y, r), t.points, t.last_seen_tick, t.cells, t.sums, None, t.ticks, m,
                     t.checked_tick, t.beams)
    # still: slower than mover_still_m_s, or, once still, its centre within what that speed covers in
    # mover_still_s of where the stretch began. The estimate's speed alone flickers about the threshold
    # on a phantom (box 68 at 20 Hz: a "mover" fitted to a standing obstacle's edge beside the robot,
    # 0.03-0.11 m/s, its centre within 4 cm for 60 s; the robot stood cornered by it to the time limit)
    still, sx, sy = m.still_tick, m.still_x, m.still_y
    if m.speed < c.mover_still_m_s:
        if still < 0:
            still, sx, sy = tick, m.x, m.y
    elif still < 0 or math.hypot(m.x - sx, m.y - sy) > c.mover_still_m_s * c.mover_still_s:
        still = -1
    keep_t = tick - MOVER_POINTS_S / period_s
    keep_i = [i for i, k in enumerate(t.ticks) if k >= keep_t]
    pts = tuple(t.points[i] for i in keep_i)
    tks = tuple(t.ticks[i] for i in keep_i)
    bms = tuple(t.beams[i] for i in keep_i) if len(t.beams) == len(t.points) else ()
    pts_t, cells, _, _, ticks, beams = _add_points(pts, tuple(_cell(p) for p in pts), used, c.track_points_max,
                                                   tks, tick, bms)
    sums = point_sums(pts_t, pts_t[0])
    circle = Circle(m.x, m.y, r)
    if still >= 0 and (tick - still) * period_s >= c.mover_still_s:
        return Track(t.id, circle, pts_t, tick, cells, sums, None, ticks, None, tick, beams)   # it stopped
    checked, standing = t.checked_tick, m.standing_tick
    if history and c.mover_standing_s > 0.0 and (tick - checked) * period_s >= MOTION_CHECK_S:
        # a standing test every MOTION_CHECK_S; standing at each for mover_standing_s, it stopped (or
        # never moved): over that time a real mover leaves the beams that see it or changes their ranges
        checked = tick
        stood = _standing(m, tick, period_s, history, r_max, cost)
        if stood is None:
            standing = -1
        elif standing < 0:
            standing = tick
        elif (tick - standing) * period_s >= c.mover_standing_s:
            return Track(t.id, stood, pts_t, tick, cells, sums, None, ticks, None, tick, beams)
    m = Motion(m.x, m.y, m.vx, m.vy, m.r, m.P, m.tick, m.x0, m.y0, m.since_tick, still, sx, sy, standing)
    return Track(t.id, circle, pts_t, tick, cells, sums, None, ticks, m, checked, beams)


@cython.locals(j=cython.Py_ssize_t, n=cython.Py_ssize_t, k=cython.long, k_min=cython.long, now=cython.long,
               T=cython.double, window=cython.double)
def _window(ticks: tuple[int, ...], tick: int, period_s: float, window_s: float) -> tuple[list[int], int]:
    """The indices of the ticks within ``window_s`` (s) of ``tick``, and the oldest of those ticks
    (``tick`` when none is): the motion test's window, as a loop the compiled build runs in C (every
    static circle track is tested, a long-seen one with hundreds of hits)."""
    idx: list[int] = []
    now, T, window = tick, period_s, window_s
    k_min = now
    n = len(ticks)
    for j in range(n):
        k = ticks[j]
        if (now - k) * T <= window:
            idx.append(j)
            if k < k_min:
                k_min = k
    return idx, k_min


@cython.locals(s=cython.double, d=cython.double, cx=cython.double, cy=cython.double, r=cython.double)
def _circle_sq_error(pts: list[tuple[float, float]], cx: float, cy: float, r: float) -> float:
    """The sum of the squared distances of ``pts`` from the circle (cx, cy, r), m^2."""
    s = 0.0
    for p in pts:
        d = math.hypot(p[0] - cx, p[1] - cy) - r
        s += d ** 2      # pow(d, 2), as Python's float ** does: d * d differs in the last bit at times
    return s


def _motion_check(t: Track, tick: int, c: ControllerParams, period_s: float,
                  viewer: tuple[float, float] = (0.0, 0.0), history=(), sensor_frames=None) -> Track:
    """A static circle track tested for motion: its hits of the last ``mover_window_s`` fitted by a
    circle whose centre moves at a constant velocity (``motion.cv_fit``: centre, velocity and radius
    together, so a radius guessed wrong is not read as motion) and by a static one. A mover when the
    moving circle explains the hits to ``MOVER_FIT_RMS_M``, the static one markedly worse, and the
    speed is at least ``mover_min_speed_m_s``: then its Kalman filter starts from that fit and its
    points are its latest hits. Otherwise the track, with the test's tick noted."""
    same = Track(t.id, t.circle, t.points, t.last_seen_tick, t.cells, t.sums, None, t.ticks, None, tick, t.beams,
                 t.suspect_tick)   # a test that finds no motion does not clear a suspect
    if len(t.ticks) != len(t.points):
        return same
    idx, k_min = _window(t.ticks, tick, period_s, c.mover_window_s)
    if len(idx) < MOVER_MIN_POINTS:
        return same
    tau0 = (k_min - tick) * period_s       # the oldest hit's: (k - tick) T grows with k
    if -tau0 < MOVER_MIN_SPAN_S:
        return same
    pts = [t.points[i] for i in idx]
    # first the cheap test: a circle that fits the window's hits to MOVER_STATIC_EXCESS_M already
    # (the track's own) leaves no room for a motion to explain them markedly better
    if _circle_sq_error(pts, t.circle.x, t.circle.y, t.circle.radius) < \
            len(pts) * MOVER_STATIC_EXCESS_M * MOVER_STATIC_EXCESS_M:
        return same
    taus = [(t.ticks[i] - tick) * period_s for i in idx]
    if len(t.beams) == len(t.points) and len({t.beams[i] for i in idx}) == 1 and history:
        # one beam's hits: a motion only if that beam kept its direction (a turning robot sweeps one
        # beam along standing surfaces, which looks like a surface sliding along the beam)
        heads = {tk: th for tk, th, _ in history}
        seen = [heads[t.ticks[i]] for i in idx if t.ticks[i] in heads]
        if seen and max(abs(wrap_angle(a - seen[0])) for a in seen) > ONE_BEAM_TURN_RAD:
            return same
    # the radius's prior: the default obstacle's (a short arc, or one beam's hits, say little of it;
    # the smeared static fit of a mover's history less)
    r0 = min(max(c.obstacle_radius_default_m, MOVER_RADIUS_MIN_M), MOVER_RADIUS_MAX_M)
    # from the centroids' velocity, the centre behind the newest hits (a static fit of a smeared
    # history is no place to start from): Gauss-Newton from v = 0 stalls on a fast mover
    v0 = motion_mod.centroid_velocity(pts, taus)
    newest = [p for p, tau in zip(pts, taus) if tau == 0.0] or pts[-1:]
    start = initial_circle(tuple(newest), viewer, r0)
    moving = motion_mod.cv_fit(pts, taus, start.x, start.y, r0, v0=v0, w_r=motion_mod.W_R_MOVER)
    if moving is None:
        return same
    x, y, vx, vy, r, rms = moving
    if math.hypot(vx, vy) < c.mover_min_speed_m_s or rms > MOVER_FIT_RMS_M or \
            not MOVER_RADIUS_MIN_M * 0.5 <= r <= MOVER_RADIUS_MAX_M * 1.5:
        return same
    static = motion_mod.cv_fit(pts, taus, t.circle.x, t.circle.y, min(max(t.circle.radius, MOVER_RADIUS_MIN_M),
                                                                     MOVER_RADIUS_MAX_M), w_v=1e9)
    if static is not None and static[5] < 2.0 * rms + MOVER_STATIC_EXCESS_M:
        return same
    if history and motion_mod.contradictions(x, y, vx, vy, r, tick, period_s, history) >= 2:
        # beams passed freely where that motion puts it: the hits are of surfaces that stand (two
        # obstacles swept by the beams of a turning robot, one after the other), not one that moves
        return same
    plain = len(idx) >= MOVER_PLAIN_POINTS and rms <= MOVER_PLAIN_RMS_M and static is not None and \
        static[5] >= MOVER_PLAIN_RATIO * max(rms, MOVER_PLAIN_RMS_M * 0.1)
    if history and sensor_frames is not None and not plain:
        # and free space must say it moved: a beam looking the same way passed freely where one of
        # its hits is, before it (something came in) or after it (what was hit has gone). Hits of
        # two standing surfaces that no one circle explains fit a moving circle as well, never this
        sel, dirs = _hit_dirs(t, idx, history, sensor_frames)
        if motion_mod.conflicts([t.points[i] for i in sel], [t.ticks[i] for i in sel], dirs, history) < 1:
            return same
    # a short arc tells the radius poorly, and too small a radius is the unsafe error: it starts at
    # no less than the default obstacle's (the filter refines it from hits seen from two sides)
    r = min(max(r, c.obstacle_radius_default_m, MOVER_RADIUS_MIN_M), MOVER_RADIUS_MAX_M)
    P0 = motion_mod.initial_P(_P0_POS_M, _P0_VEL_M_S, _P0_R_M)
    if len(t.beams) == len(t.points) and len({t.beams[i] for i in idx}) == 1:
        # one beam saw it: where it is across the beam, and how it moves across it, are unknown (a
        # person crossing the beam and one coming along it give the same ranges for a while). The
        # centre goes behind the newest hit along the beam (the nearest surface faces the robot), the
        # motion along the beam stays, the motion across it is zero with the filter told how little
        # that is known, and the next beam that finds the person corrects it
        hx, hy = newest[-1]
        ux, uy = hx - viewer[0], hy - viewer[1]
        n = math.hypot(ux, uy) or 1.0
        ux, uy = ux / n, uy / n
        x, y = hx + r * ux, hy + r * uy
        along = vx * ux + vy * uy
        vx, vy = along * ux, along * uy
        P0 = motion_mod.with_velocity_across(P0, ux, uy, _P0_VEL_ACROSS_M_S)
    m = Motion(x, y, vx, vy, r, P0, tick, x + vx * tau0, y + vy * tau0, tick)
    keep_t = tick - MOVER_POINTS_S / period_s
    keep_i = [i for i, k in enumerate(t.ticks) if k >= keep_t]
    pts_t = tuple(t.points[i] for i in keep_i)
    return Track(t.id, Circle(x, y, r), pts_t, tick, tuple(_cell(p) for p in pts_t), point_sums(pts_t, pts_t[0]),
                 None, tuple(t.ticks[i] for i in keep_i), m, tick,
                 tuple(t.beams[i] for i in keep_i) if len(t.beams) == len(t.points) else ())


#: a static track younger than this (s), with no more hits than this (a long-known obstacle being
#: orbited keeps renewing its hits, and is no young track), whose new hits came into free space is a
#: suspect
SUSPECT_AGE_S = 0.6
SUSPECT_MAX_POINTS = 16
#: how long a track's arrival in free space keeps it a suspect (s); a suspect marked within it is
#: renewed by new hits in free space without the age and size gates
SUSPECT_HOLD_S = 0.3


#: a new cluster joins a young suspect it could be (s since the suspect was last seen, at most)
LINK_S = 0.5


def _young_suspect_near(tracks: list[Track], circle: Circle, tick: int, period_s: float,
                        c: ControllerParams) -> tuple[int, Track] | None:
    """(index, track) of the young static circle track, marked a suspect of late, that a mover as
    fast as ``mover_max_speed_m_s`` could have carried to ``circle`` since it was last seen; None."""
    best = None
    for i, t in enumerate(tracks):
        if t.motion is not None or t.segment is not None or t.suspect_tick < 0 or \
                (tick - t.suspect_tick) * period_s > LINK_S or (tick - t.last_seen_tick) * period_s > LINK_S or \
                t.last_seen_tick == tick or len(t.ticks) != len(t.points) or not t.ticks or \
                (tick - min(t.ticks)) * period_s >= SUSPECT_AGE_S:
            continue
        d = math.hypot(circle.x - t.circle.x, circle.y - t.circle.y)
        reach = circle.radius + t.circle.radius + c.mover_max_speed_m_s * (tick - t.last_seen_tick) * period_s
        if d <= reach and (best is None or d < best[0]):
            best = (d, i, t)
    return None if best is None else (best[1], best[2])


def _hit_dirs(t: Track, idx, history, sensor_frames) -> tuple[list[int], list[tuple[float, float]]]:
    """The points of ``idx`` whose beam direction the history knows, and those directions (world)."""
    heads = {tk: th for tk, th, _ in history}
    sel, dirs = [], []
    for i in idx:
        th = heads.get(t.ticks[i])
        b = t.beams[i] if len(t.beams) == len(t.points) else -1
        if th is None or not 0 <= b < len(sensor_frames):
            continue
        cy_, sy_ = sensor_frames[b][2], sensor_frames[b][3]
        ct, st = math.cos(th), math.sin(th)
        dirs.append((ct * cy_ - st * sy_, st * cy_ + ct * sy_))
        sel.append(i)
    return sel, dirs


@cython.locals(t=Track)
def _suspected(t: Track, tick: int, period_s: float, history, sensor_frames) -> Track:
    """``t`` marked a suspect (``suspect_tick``) when it is a young static track (a circle, or a wall:
    a mover swept by a turning robot's beams lines up like one) whose hits of this scan lie where a
    beam looking the same way passed freely before: something came in."""
    if t.motion is not None or len(t.ticks) != len(t.points) or not t.ticks or t.last_seen_tick != tick:
        return t
    # a suspect of late stays one while its new hits keep coming into free space, however old and
    # many its points (a mover that walked into a static obstacle's track merges with it)
    recent = suspect_of_late(t, tick, period_s)
    if not recent and (len(t.points) > SUSPECT_MAX_POINTS or (tick - min(t.ticks)) * period_s >= SUSPECT_AGE_S):
        return t
    idx = [i for i, k in enumerate(t.ticks) if k == tick]
    sel, dirs = _hit_dirs(t, idx, history, sensor_frames)
    if not sel or motion_mod.conflicts([t.points[i] for i in sel], [t.ticks[i] for i in sel], dirs, history) < 1:
        return t
    return Track(t.id, t.circle, t.points, t.last_seen_tick, t.cells, t.sums, t.segment, t.ticks, None,
                 t.checked_tick, t.beams, tick)


def _on_trail(px: float, py: float, m: Motion, r: float) -> bool:
    """Is (px, py) within r of the segment from where the mover was first seen to move to where it is?"""
    ex, ey = m.x - m.x0, m.y - m.y0
    l2 = ex * ex + ey * ey
    u = 0.0 if l2 <= 0.0 else max(0.0, min(1.0, ((px - m.x0) * ex + (py - m.y0) * ey) / l2))
    dx, dy = px - (m.x0 + u * ex), py - (m.y0 + u * ey)
    return dx * dx + dy * dy < r * r


def _drop_fragments(tracks: list[Track], movers: list[Track]) -> tuple[list[Track], list[tuple[float, float]]]:
    """The tracks without the static circle tracks every point of which lies on a new mover's trail,
    and those points."""
    out: list[Track] = []
    gone: list[tuple[float, float]] = []
    for t in tracks:
        if t.motion is None and t.segment is None and t.points and any(
                all(_on_trail(px, py, mv.motion, mv.circle.radius + TRAIL_MARGIN_M) for px, py in t.points)  # type: ignore[arg-type]
                for mv in movers):
            gone.extend(t.points)
            continue
        out.append(t)
    return out, gone


def predicted(tracks: tuple[Track, ...], tick: int, period_s: float) -> tuple[Track, ...]:
    """The tracks with each mover's circle where its estimate puts it at ``tick`` (between scans)."""
    if not any(t.motion is not None for t in tracks):
        return tracks
    out = []
    for t in tracks:
        m = t.motion
        if m is None or m.tick == tick:
            out.append(t)
            continue
        dt = (tick - m.tick) * period_s
        out.append(Track(t.id, Circle(m.x + m.vx * dt, m.y + m.vy * dt, t.circle.radius), t.points,
                         t.last_seen_tick, t.cells, t.sums, None, t.ticks, m, t.checked_tick, t.beams))
    return tuple(out)


@cython.locals(a=Track, b=Track)
def _same(a: Track, b: Track, c: ControllerParams) -> bool:
    """Do two tracks describe one obstacle? Circles: a centre inside the other circle. A wall and
    another track: all the other's points on the wall's line, within a closed gap of its extent."""
    if (a.motion is None) != (b.motion is None):
        return False     # a mover passing a static obstacle is not part of it
    if a.motion is not None and b.motion is not None and \
            math.hypot(a.motion.vx - b.motion.vx, a.motion.vy - b.motion.vy) > MERGE_MOVER_DV_M_S:
        # two people passing each other, not one followed twice: merged, the faster one's estimate
        # went (crowd 396 at 20 Hz: a 1.38 m/s person the robot stood cornered by became part of a
        # 0.7 m/s one beside it; the robot, no longer cornered, set off and was walked into)
        return False
    if a.segment is None and b.segment is None:
        return math.hypot(a.circle.x - b.circle.x, a.circle.y - b.circle.y) < max(a.circle.radius, b.circle.radius)
    w, o = (a, b) if a.segment is not None else (b, a)
    if not o.points:
        return False
    return all(_wall_error(w.segment, px, py, c.wall_join_m) <= c.wall_tolerance_m * 2.0  # type: ignore[arg-type]
               for px, py in o.points)


#: two mover tracks whose velocities differ by more than this (m/s) are two movers, never merged
MERGE_MOVER_DV_M_S = 1.0
#: two circle tracks are not merged when the merged circle fits their points this much worse (RMS, m)
MERGE_RMS_EXCESS_M = 0.02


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
                    if a.motion is not None:
                        # one mover followed twice: the older estimate stays
                        kept, drop = (a, b) if a.motion.since_tick <= b.motion.since_tick else (b, a)  # type: ignore[union-attr]
                        tracks[i] = kept
                        del tracks[j]
                        merged = True
                        break
                    pts, cells, _, _, ticks, beams = _add_points(
                        kept.points, kept.cells, list(drop.points), c.track_points_max, kept.ticks,
                        drop.ticks if len(drop.ticks) == len(drop.points) else 0, kept.beams, drop.beams)
                    sums = point_sums(pts, pts[0])
                    prev = kept if kept.segment is not None else drop if drop.segment is not None else kept
                    t = _refit(kept.id, pts, cells, sums, prev, max(a.last_seen_tick, b.last_seen_tick), c, viewer,
                               ticks, max(a.checked_tick, b.checked_tick), beams)
                    if c.movers and t.segment is None and a.segment is None and b.segment is None and \
                            _rms(t) > max(_rms(a), _rms(b)) + MERGE_RMS_EXCESS_M:
                        continue    # one circle fits the two far worse than each its own: two surfaces
                    if _round(t, viewer) and not (_round(a, viewer) or _round(b, viewer)):
                        continue    # one circle round the robot: two surfaces, not one obstacle
                    if t.segment is not None and drop.segment is not None and kept.segment is not None:
                        t = Track(t.id, t.circle, t.points, t.last_seen_tick, t.cells, t.sums,
                                  _union(t.segment, drop.segment), t.ticks, None, t.checked_tick, t.beams)
                    sus = max(a.suspect_tick, b.suspect_tick)
                    if t.suspect_tick < sus:   # a suspect merged into a known obstacle is still one
                        t = Track(t.id, t.circle, t.points, t.last_seen_tick, t.cells, t.sums, t.segment, t.ticks,
                                  None, t.checked_tick, t.beams, sus)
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
           viewer: tuple[float, float], ticks: tuple[int, ...] = (), checked: int | None = None,
           beams: tuple[int, ...] = (), rays=()) -> Track:
    """A track's new fit: a wall when its points line up (keeping the extent seen), else a circle.
    ``rays``: this scan's free rays; a line that one of them passes through where it was hit before
    is a mover's trail, not a wall (``_trail``), and is fitted as a circle (tested for motion)."""
    cf = prev.checked_tick if checked is None else checked
    trail = False
    if c.movers and _along_one_beam(pts, sums, beams, viewer):
        seg = None
        trail = True
    else:
        seg = _as_wall(pts, sums, c, viewer, prev.segment is not None)
        if seg is not None and rays and _trail(seg, pts, ticks, tick, rays):
            seg = None
            trail = True
    if seg is not None:
        if prev.segment is not None:
            seg = _union(seg, prev.segment)
        return Track(tid, _mid(seg), pts, tick, cells, sums, seg, ticks, None, -1, beams,   # walls never move
                     prev.suspect_tick)
    if prev.segment is not None and len(pts) >= 3 and not trail:
        # it was a wall; its newest points no longer line up (a corner, a post beside it): keep
        # the wall while the old extent explains most of the points, else become a circle
        fit = _line_fit(sums)
        if fit is not None and fit[4] <= 2.0 * c.wall_tolerance_m:
            return Track(tid, prev.circle, pts, tick, cells, sums, prev.segment, ticks, None, -1, beams,
                         prev.suspect_tick)
    guess = prev.circle if prev.segment is None else initial_circle(pts, viewer, c.obstacle_radius_default_m)
    return Track(tid, fit_circle(pts, guess, c, sums), pts, tick, cells, sums, None, ticks, None, cf, beams,
                 prev.suspect_tick)


#: a beam that shows a line's trail: it crosses the line at this angle or more (rad), sees free this
#: far beyond it (m), within this distance (m) of one of its earlier hits, and this far (m) or more
#: from the line's ends (a beam past a wall's end is no evidence); this many such beams
TRAIL_ANGLE_RAD = math.radians(20.0)
TRAIL_DEPTH_M = 0.1
TRAIL_NEAR_M = 0.02
TRAIL_END_M = 0.1
TRAIL_BEAMS = 2


@cython.locals(x1=cython.double, y1=cython.double, dx=cython.double, dy=cython.double, n=cython.double,
               den=cython.double, wx=cython.double, wy=cython.double, s=cython.double, q=cython.double,
               cx=cython.double, cy=cython.double, i=cython.Py_ssize_t)
def _trail(seg: tuple[float, float, float, float], pts, ticks: tuple[int, ...], tick: int, rays) -> bool:
    """Is this line of hits a trail (something that moved along it, hit a scan at a time) rather
    than a wall? Two beams of this scan pass through the line, well beyond it, each through a hit
    of an earlier scan, away from the line's ends: a wall is still where it was hit. Crowd 605 at 20 Hz: a person walking past
    the robot at 0.95 m/s, seen side-on, left hits on a straight line that were fitted as a wall
    (walls never move); when the person turned towards the robot its hits went on that wall and the
    robot drove into the person at 0.4 m/s."""
    if len(ticks) != len(pts):
        return False
    x1, y1 = seg[0], seg[1]
    dx, dy = seg[2] - x1, seg[3] - y1
    n = math.hypot(dx, dy)
    if n <= 0.0:
        return False
    dx, dy = dx / n, dy / n
    sin_min = math.sin(TRAIL_ANGLE_RAD)
    found = 0
    for rx, ry, ux, uy, free in rays:
        den = ux * dy - uy * dx
        if abs(den) < sin_min:
            continue
        wx, wy = x1 - rx, y1 - ry
        s = (wx * dy - wy * dx) / den          # along the beam to the line
        q = (wx * uy - wy * ux) / den          # along the line from its first end
        if s <= 0.0 or s + TRAIL_DEPTH_M > free or q < TRAIL_END_M or q > n - TRAIL_END_M:
            continue
        cx, cy = x1 + q * dx, y1 + q * dy
        for i in range(len(pts)):
            if ticks[i] < tick and (pts[i][0] - cx) ** 2 + (pts[i][1] - cy) ** 2 < TRAIL_NEAR_M * TRAIL_NEAR_M:
                found += 1
                if found >= TRAIL_BEAMS:
                    return True
                break
    return False


@cython.locals(cc=Circle)
def _facing(cc: Circle, sums: tuple[float, ...], viewer: tuple[float, float]) -> bool:
    """Is the circle's centre on the viewer's side of its points' centroid (their arc concave towards
    the viewer)? Not for hits on the near side of a convex obstacle; it can be for one the robot has
    gone round (hits on its far side, seen from before), never for a fit of 7 hits or fewer."""
    if not sums:
        return False
    n = sums[2]
    if n < _ALGEBRAIC_MIN_POINTS:
        return False
    mx, my = sums[0] + sums[3] / n, sums[1] + sums[4] / n
    return (cc.x - mx) * (mx - viewer[0]) + (cc.y - my) * (my - viewer[1]) < 0.0


#: one beam's hits on a line within this angle of the beam's direction (rad) are not a wall
ALONG_BEAM_RAD = math.radians(25.0)


def _along_one_beam(pts, sums, beams: tuple[int, ...], viewer: tuple[float, float]) -> bool:
    """Do the points all come from one beam and lie on a line along it? A static surface cannot give
    that (the nearest of them would hide the others from the beam): it is something that came
    towards the robot, or went away from it, along the beam, and it is tested for motion as a circle
    instead of being taken for a wall (a wall never moves)."""
    if len(beams) != len(pts) or len(pts) < 3 or beams[0] < 0 or any(b != beams[0] for b in beams):
        return False
    fit = _line_fit(sums)
    if fit is None:
        return False
    mx, my, ux, uy, _ = fit
    dx, dy = mx - viewer[0], my - viewer[1]
    n = math.hypot(dx, dy)
    return n > 0.0 and abs(ux * dx + uy * dy) / n >= math.cos(ALONG_BEAM_RAD)


@cython.locals(t=Track, cc=Circle)
def _round(t: Track, viewer: tuple[float, float]) -> bool:
    """Is this track a circle with the robot's centre inside? (No obstacle can be: the robot is there.)"""
    if t.segment is not None:
        return False
    cc = t.circle
    return math.hypot(cc.x - viewer[0], cc.y - viewer[1]) < cc.radius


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
