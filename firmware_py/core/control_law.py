"""The single control law of eq. 8, shared by attraction and avoidance (only the set-point changes).

Angular law (eq. 8b with the OCR fixed): omega = omega_r + k1 * theta_tilde, which with eq. 6 gives
d(theta_tilde)/dt = -k1 * theta_tilde and V = theta_tilde^2 / 2 decreasing (eqs. 9-10).

Linear law: the printed v = v_max * exp(-cos(theta_tilde) / d) exceeds v_max whenever
cos(theta_tilde) < 0 (it is e^{1/d} v_max when facing away), and near the target it stalls
(exp(-1/d) -> 0). It is kept as ``"paper"`` (clamped to [0, v_max]). The default ``"bounded"`` law is

    v = v_max * h(theta_tilde) * g(d),  h = max(0, cos theta_tilde),  g = clamp(d / d_slow, floor, 1)

so 0 <= v <= v_max always (which t_min = epsilon / v_max needs); the robot's progress along the
set-point direction, v cos(theta_tilde), is never negative, and it turns on the spot when
|theta_tilde| >= pi/2 (after a large switch jump it does not drive on along the old heading); near
the target v >= floor * v_max * h: once aligned the robot reaches d <= R_T in finite time.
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
from firmware_py.core.geometry import Circle
from firmware_py.params import ControllerParams


def velocity_paper(theta_tilde: float, d_m: float, v_max_m_s: float) -> float:
    """Eq. 8a as printed, clamped to [0, v_max]."""
    if d_m <= 0.0:
        return 0.0
    e = -math.cos(theta_tilde) / d_m
    return v_max_m_s if e >= 0.0 else v_max_m_s * math.exp(e)


def velocity_paper_unclamped(theta_tilde: float, d_m: float, v_max_m_s: float) -> float:
    """Eq. 8a exactly as printed (for documentation and tests: it can exceed v_max)."""
    return v_max_m_s * math.exp(-math.cos(theta_tilde) / d_m)


def velocity_bounded(theta_tilde: float, d_m: float, c: ControllerParams) -> float:
    """The default law: never above v_max, never stalling short of the target."""
    h = math.cos(theta_tilde)
    if h <= 0.0:
        return 0.0
    g = d_m / c.d_slow_m
    g = c.v_floor_ratio if g < c.v_floor_ratio else (1.0 if g > 1.0 else g)
    return c.v_max_m_s * h * g


def linear_velocity(theta_tilde: float, d_m: float, c: ControllerParams) -> float:
    if c.velocity_law == "paper":
        return velocity_paper(theta_tilde, d_m, c.v_max_m_s)
    return velocity_bounded(theta_tilde, d_m, c)


def angular_velocity(omega_r: float, k1: float, theta_tilde: float) -> float:
    """Eq. 8b: omega = omega_r + k1 * theta_tilde."""
    return omega_r + k1 * theta_tilde


@cython.locals(x=cython.double, y=cython.double, theta=cython.double, robot_radius_m=cython.double,
               epsilon_m=cython.double, v_max_m_s=cython.double, cap=cython.double, ct=cython.double,
               st=cython.double, dx=cython.double, dy=cython.double, r=cython.double, qx=cython.double,
               qy=cython.double, dist=cython.double, clearance=cython.double, cos_phi=cython.double,
               limit=cython.double)
def clearance_speed_cap(x: float, y: float, theta: float, circles, robot_radius_m: float, epsilon_m: float,
                        v_max_m_s: float) -> float:
    """Largest v whose approach speed towards any obstacle (circles, or shapes: towards the nearest
    point of the skeleton) is <= v_max * clearance / epsilon.

    Not in the paper. Its safety argument (d_max <= epsilon within t_min) is void whenever a switch's
    recovery is cut by saturation, and a robot that is still turning then drives on along its old
    heading. Capping only the inward component, v cos(phi) <= v_max c / epsilon (phi: heading vs.
    direction to the centre, c: clearance R_o + R_r away), gives dc/dt >= -v_max c / epsilon, so the
    clearance decays at most exponentially and never reaches zero. Tangential and outward motion is
    not limited, so the limit cycle still carries the robot around. omega_r is computed with the
    capped v, so eq. 9 and the Lyapunov argument are unchanged.
    """
    cap = v_max_m_s
    ct, st = math.cos(theta), math.sin(theta)
    for o in circles:
        if isinstance(o, Circle):
            dx, dy = o.x - x, o.y - y
            r = o.radius
        else:   # a wall or other shape: towards its nearest skeleton point
            qx, qy, _, _, inside = shapes.closest(o.vertices, x, y)
            if inside:
                return 0.0
            dx, dy = qx - x, qy - y
            r = o.radius_m
        dist = sqrt(dx * dx + dy * dy)
        clearance = dist - r - robot_radius_m
        if clearance >= epsilon_m or dist <= 0.0:
            continue
        cos_phi = (dx * ct + dy * st) / dist
        if cos_phi <= 0.0:
            continue
        limit = v_max_m_s * max(clearance, 0.0) / (epsilon_m * cos_phi)
        if limit < cap:
            cap = limit
    return cap


@cython.locals(x=cython.double, y=cython.double, theta=cython.double, robot_radius_m=cython.double,
               epsilon_m=cython.double, v_max_m_s=cython.double, unseen_m=cython.double, end_m=cython.double,
               cap=cython.double, ct=cython.double, st=cython.double, rr=cython.double, lim_c=cython.double,
               close_r=cython.double, behind=cython.double, px=cython.double, py=cython.double, dx=cython.double,
               dy=cython.double, dist=cython.double, ahead=cython.double, cos_phi=cython.double,
               limit=cython.double, qx=cython.double, qy=cython.double)
def point_speed_cap(x: float, y: float, theta: float, points, robot_radius_m: float, epsilon_m: float,
                    v_max_m_s: float, unseen_m: float = 0.0, end_m: float = 0.0, free=(),
                    conts: "Continuations | None" = None, work=None) -> float:
    """``clearance_speed_cap`` against measured surface points instead of fitted shapes.

    The fitted circles and walls are a model: two obstacles merged into one circle, or a circle
    fitted to a short arc, can put the model's surface behind the real one (a collision measured
    in a hard world, the robot orbiting a clamped 1 m circle drawn over two real ones). The hits
    themselves are where the surfaces are: capping the approach speed towards each stored hit the
    same way keeps dc/dt >= -v_max c / epsilon for every surface point seen, whatever the fit says.
    ``unseen_m``: the clearance counted from ``R_r + unseen_m``, for the surface between and beyond
    the hits (a wall's end 3 cm past the last hit, measured in a hard world, is where it was hit).
    ``end_m``: within ``R_r + unseen_m + end_m`` of the robot, a hit at the end of a straight run of
    hits (``line_end``) counts as the run going on for ``end_m`` beyond it: a thin wall's end met
    edge-on falls between two beams' mount points (7.9 cm apart on the default ring), and in hard
    world 18308 at 20 Hz the robot, creeping under this cap, touched an end 4.2 cm beyond the last hit.
    ``free``: the beams of the latest scans (``perception.free_rays``, one tuple per scan); where a
    beam of every one of them passed through an extension, the run ends there (``free_cut``).
    Without it a robot stopped beside a wall's true end by the extension stayed stopped: the
    control law aimed past the end, the cap held v at 0, and nothing turned it (hard world 10031
    at 20 Hz, 100 s at one pose; 34 of the 40 such timeouts in the 10,000 were reached before).
    ``conts``: the continuations of these points and scans (``Continuations``), kept from tick to
    tick by the step; without it they are found afresh.
    """
    cap = v_max_m_s
    ct, st = math.cos(theta), math.sin(theta)
    rr = robot_radius_m + unseen_m
    lim_c = epsilon_m + rr
    close_r = rr + end_m if end_m > 0.0 else 0.0
    close = []
    behind = -end_m - 1e-9      # the margin covers rounding in q = p + t u
    for px, py in points:
        dx, dy = px - x, py - y
        if not (-lim_c < dx < lim_c and -lim_c < dy < lim_c):    # hypot >= |dx|, |dy|: out of reach
            continue
        dist = sqrt(dx * dx + dy * dy)
        if dist >= lim_c or dist <= 0.0:
            continue
        ahead = dx * ct + dy * st
        # a continuation ends within end_m of its hit: one behind by more than that stays behind
        # (cos_phi <= 0 below), whatever line_end finds, so it is not looked for
        if dist < close_r and ahead > behind:
            close.append((px, py))
        cos_phi = ahead / dist
        if cos_phi <= 0.0:
            continue
        limit = v_max_m_s * max(dist - rr, 0.0) / (epsilon_m * cos_phi)
        if limit < cap:
            cap = limit
    if work is not None:
        work.caps += len(points)
    if cap == 0.0 or not close:  # nothing lowers it further (and a continuation at the robot gives 0.0 too)
        return cap
    if conts is None:
        conts = Continuations(points, free, end_m)
    for qx, qy in conts.nearest(x, y, close, work):
        dx, dy = qx - x, qy - y
        dist = sqrt(dx * dx + dy * dy)
        if dist <= 0.0:
            return 0.0
        cos_phi = (dx * ct + dy * st) / dist
        if cos_phi <= 0.0:
            continue
        limit = v_max_m_s * max(dist - rr, 0.0) / (epsilon_m * cos_phi)
        if limit < cap:
            cap = limit
    return cap


def _continuations(x: float, y: float, close, points, close_r: float, end_m: float, free):
    """For each of ``close`` that ends a straight run of ``points``: the nearest point to (x, y) of
    the run's assumed continuation (``end_m`` beyond it, cut where both latest scans saw through)."""
    return Continuations(points, free, end_m).nearest(x, y, close) if close else []


class Continuations:
    """The straight-run continuations of the speed cap's hits: for a hit, the direction its run goes
    on in (``line_end`` over its neighbours within ``END_NEIGHBOURS_M``) and how far (``end_m``, cut by
    ``free_cut`` where both latest scans saw through).

    Each is found when the cap first needs it and kept from tick to tick (``follow``): a direction
    while no hit within ``END_NEIGHBOURS_M`` of it came or went, a length while the scans are the
    same. What a hit's run is depends on its neighbours, not on where the robot is, so nothing needs
    finding again between scans, and on a scan only where the hits changed (before, every near
    hit's run was found again every tick: most of a hard world's worst ticks). The neighbours are
    summed cell by cell in a fixed order and, within a cell, in the hits' own order, which the near
    set keeps from scan to scan (``perception.near_points``): a kept value is the one found afresh
    would be, a memo of a pure function.
    """

    __slots__ = ("points", "free", "end_m", "_ends", "_lens", "_grid", "_set")

    def __init__(self, points, free, end_m: float):
        self.points, self.free, self.end_m = points, free, end_m
        self._ends: dict[tuple[float, float], tuple[float, float] | None] = {}
        self._lens: dict[tuple[float, float], float] = {}
        self._grid: dict[tuple[int, int], list[tuple[float, float]]] | None = None
        self._set: frozenset | None = None

    @staticmethod
    def follow(prev: "Continuations | None", points, free, end_m: float, work=None) -> "Continuations":
        """The continuations for these hits and scans, keeping what ``prev`` found that still holds."""
        if prev is not None and prev.points is points and prev.free is free and prev.end_m == end_m:
            return prev
        new = Continuations(points, free, end_m)
        if prev is None or prev.end_m != end_m or not prev._ends:
            return new
        if prev.points is points:
            new._ends, new._set, new._grid = prev._ends, prev._set, prev._grid
        else:
            now = new.point_set()
            changed = now ^ prev.point_set()
            if work is not None:
                work.caps += len(points) + len(prev.points) + len(prev._ends)
            new._ends = _still_valid(prev._ends, now, changed)
        if prev.free is free:
            new._lens = {p: ln for p, ln in prev._lens.items() if p in new._ends}
        return new

    def point_set(self) -> frozenset:
        if self._set is None:
            self._set = frozenset(self.points)
        return self._set

    def _neighbour_grid(self) -> dict[tuple[int, int], list[tuple[float, float]]]:
        if self._grid is None:
            inv = _CONT_INV
            grid: dict[tuple[int, int], list[tuple[float, float]]] = {}
            for q in self.points:
                grid.setdefault((math.floor(q[0] * inv), math.floor(q[1] * inv)), []).append(q)
            self._grid = grid
        return self._grid

    def end(self, p: tuple[float, float], work=None) -> tuple[float, float] | None:
        """The direction the straight run ``p`` ends goes on in, or None (``line_end``)."""
        ends = self._ends
        if p in ends:
            return ends[p]
        grid = self._neighbour_grid()
        inv = _CONT_INV
        gx, gy = math.floor(p[0] * inv), math.floor(p[1] * inv)
        pool: list[tuple[float, float]] = []
        for kx in (gx - 1, gx, gx + 1):
            for ky in (gy - 1, gy, gy + 1):
                cell = grid.get((kx, ky))
                if cell:
                    pool.extend(cell)
        if work is not None:
            work.caps += len(pool)
        e = ends[p] = line_end(p[0], p[1], pool)
        return e

    def length(self, p: tuple[float, float], u: tuple[float, float], work=None) -> float:
        """How far the run goes on beyond ``p``: ``end_m``, cut where a beam of both scans saw through."""
        lens = self._lens
        if p in lens:
            return lens[p]
        free = self.free
        if len(free) >= 2:
            ln = max(free_cut(p[0], p[1], u[0], u[1], self.end_m, scan) for scan in free)
            if work is not None:
                work.caps += sum(len(scan) for scan in free)
        else:
            ln = self.end_m
        lens[p] = ln
        return ln

    def nearest(self, x: float, y: float, close, work=None) -> list[tuple[float, float]]:
        """For each of ``close`` that ends a straight run: the point of its continuation nearest (x, y)."""
        out = []
        for p in close:
            u = self.end(p, work)
            if u is None:
                continue
            ln = self.length(p, u, work)
            ux, uy = u
            px, py = p
            t = min(max((x - px) * ux + (y - py) * uy, 0.0), ln)
            out.append((px + t * ux, py + t * uy))
        return out


def stall_turn(x: float, y: float, theta: float, points, robot_radius_m: float, unseen_m: float = 0.0,
               end_m: float = 0.0, free=(), margin_rad: float = 0.2, epsilon_m: float = 0.15,
               v_max_m_s: float = 0.4, free_ratio: float = 0.5, slack_m: float = 0.0,
               conts: Continuations | None = None, work=None) -> float | None:
    """The smallest turn on the spot (rad, + left) after which every hit, or straight run's assumed
    continuation, that ``point_speed_cap`` stops the robot for (within R_r + ``unseen_m``, ahead)
    lies at least ``margin_rad`` behind abeam; None when none stops it or no heading frees it.

    Not in the paper. The cap holds v at 0 while such a point lies ahead; the control law turns only
    towards its set-point, and where the set-point's heading has the point just ahead (a model that
    misses the hits: a circle misfitted beside them, a wall's end met beside its continuation) the
    robot stood still until the time limit (hard worlds 14547, 12111 at 20 Hz). Abeam, it can move
    on along the surface and the control law takes over again.
    Only a heading the point cap leaves at least ``free_ratio`` v_max (nothing else close ahead):
    wedged at the mouth of a gap narrower than the robot, a turn to a heading that other hits
    barely leave open was undone by the control law tick after tick (hard 10033 at 20 Hz, a
    timeout); standing still, the dead-end timer routes it out instead.
    ``slack_m``: points up to this beyond R_r + ``unseen_m`` count too. The cap falls linearly to 0
    there, so a robot closing in on them creeps ever slower and never reaches v = 0 (hard 10535 at
    20 Hz: 2.0 cm from a circle, facing the way out, at a few um/s for 80 s).
    ``conts``: as for ``point_speed_cap``.
    """
    if conts is None:
        conts = Continuations(points, free, end_m)
    return _stall_turn(x, y, theta, points, robot_radius_m, unseen_m, end_m, free, margin_rad, epsilon_m,
                       v_max_m_s, free_ratio, slack_m, conts, work)


@cython.locals(x=cython.double, y=cython.double, theta=cython.double, robot_radius_m=cython.double,
               unseen_m=cython.double, end_m=cython.double, margin_rad=cython.double, epsilon_m=cython.double,
               v_max_m_s=cython.double, free_ratio=cython.double, slack_m=cython.double, rr=cython.double,
               ct=cython.double, st=cython.double, close_r=cython.double, px=cython.double, py=cython.double,
               dx=cython.double, dy=cython.double, dist=cython.double, qx=cython.double, qy=cython.double,
               stopped=cython.bint, need=cython.double, clear=cython.bint)
def _stall_turn(x, y, theta, points, robot_radius_m, unseen_m, end_m, free, margin_rad, epsilon_m, v_max_m_s,
                free_ratio, slack_m, conts, work):
    rr = robot_radius_m + unseen_m + slack_m
    ct, st = math.cos(theta), math.sin(theta)
    close_r = rr + end_m if end_m > 0.0 else 0.0
    within: list[float] = []        # bearings of the points within R_r + unseen_m
    stopped = False                 # ... one of them ahead
    close = []
    for px, py in points:
        dx, dy = px - x, py - y
        if not (-rr - end_m < dx < rr + end_m and -rr - end_m < dy < rr + end_m):
            continue
        dist = sqrt(dx * dx + dy * dy)
        if dist < close_r:
            close.append((px, py))
        if 0.0 < dist <= rr:
            within.append(math.atan2(dy, dx))
            stopped = stopped or dx * ct + dy * st > 0.0
    if work is not None:
        work.caps += len(points)
    for qx, qy in conts.nearest(x, y, close, work):
        dx, dy = qx - x, qy - y
        if 0.0 < sqrt(dx * dx + dy * dy) <= rr:
            within.append(math.atan2(dy, dx))
            stopped = stopped or dx * ct + dy * st > 0.0
    if not stopped:
        return None
    # every such point behind abeam at the new heading, not only those ahead now
    need = math.cos(0.5 * math.pi + margin_rad) + 1e-9
    turns = []
    for b in within:
        for heading in (b + 0.5 * math.pi + margin_rad, b - 0.5 * math.pi - margin_rad):
            # a loop, not all(<genexpr>): Cython gives a generator its own, unset copy of a name typed by
            # @cython.locals (cython/cython#5732); compiled, every heading passed (hard world 10011)
            clear = True
            for a in within:
                if math.cos(a - heading) > need:
                    clear = False
                    break
            if clear:
                turns.append(_wrap(heading - theta))
    for turn in sorted(turns, key=abs):
        if point_speed_cap(x, y, theta + turn, points, robot_radius_m, epsilon_m, v_max_m_s, unseen_m, end_m,
                           free, conts, work) >= free_ratio * v_max_m_s:
            return turn
    return None


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


@cython.locals(px=cython.double, py=cython.double, ux=cython.double, uy=cython.double, length_m=cython.double,
               cut=cython.double, ox=cython.double, oy=cython.double, wx=cython.double, wy=cython.double,
               free_m=cython.double, den=cython.double, rx=cython.double, ry=cython.double, t=cython.double,
               s=cython.double)
def free_cut(px: float, py: float, ux: float, uy: float, length_m: float, rays) -> float:
    """How far the segment (px, py) + t (ux, uy), 0 <= t <= length_m, goes before a ray of ``rays``
    ((x, y, wx, wy, free_m): unit direction w, free over 0 <= s <= free_m) crosses it: a thin
    wall's run cannot go on past a point a beam saw through."""
    cut = length_m
    for ox, oy, wx, wy, free_m in rays:
        den = ux * wy - uy * wx                 # u x w
        if -1e-9 < den < 1e-9:                  # parallel: no single crossing
            continue
        rx, ry = ox - px, oy - py
        t = (rx * wy - ry * wx) / den           # (r x w) / (u x w)
        if not 0.0 <= t < cut:
            continue
        s = (rx * uy - ry * ux) / den           # (r x u) / (u x w)
        if 0.0 <= s <= free_m:
            cut = t
    return cut


@cython.locals(r2=cython.double, px=cython.double, py=cython.double, qx=cython.double, qy=cython.double,
               dx=cython.double, dy=cython.double, d2=cython.double, inv=cython.double, gx=cython.long,
               gy=cython.long, i=cython.long, j=cython.long, hit=cython.bint)
def _still_valid(ends: dict, now: frozenset, changed) -> dict:
    """The entries of ``ends`` whose hit is still there and had no neighbour come or go."""
    inv = _CONT_INV
    r2 = END_NEIGHBOURS_M * END_NEIGHBOURS_M
    moved: dict[tuple[int, int], list[tuple[float, float]]] = {}
    for q in changed:
        moved.setdefault((math.floor(q[0] * inv), math.floor(q[1] * inv)), []).append(q)
    out = {}
    for p, e in ends.items():
        if p not in now:
            continue
        px, py = p
        gx, gy = math.floor(px * inv), math.floor(py * inv)
        hit = False
        for i in range(-1, 2):
            for j in range(-1, 2):
                near = moved.get((gx + i, gy + j))
                if near is None:
                    continue
                for qx, qy in near:
                    dx, dy = qx - px, qy - py
                    d2 = dx * dx + dy * dy
                    if d2 <= r2:
                        hit = True
        if not hit:
            out[p] = e
    return out


#: the hits within this of a hit decide whether it ends a straight run (``line_end``)
END_NEIGHBOURS_M = 0.1
#: 1 / the neighbour grid's cell (a little wider than END_NEIGHBOURS_M, so rounding cannot push a
#: neighbour two cells away): a hit's neighbours are all in the 3 x 3 cells round its own
_CONT_INV = 1.0 / (1.01 * END_NEIGHBOURS_M)
_END_LINE_RMS_M = 0.005     # the run is straight: RMS distance from its principal axis
_END_SPAN_M = 0.03          # ... and spans at least this (two hits 5 mm apart say nothing)
_END_SLACK_M = 0.005        # the hit is the run's end: no neighbour lies farther along the axis


@cython.locals(px=cython.double, py=cython.double, r2=cython.double, qx=cython.double, qy=cython.double,
               dx=cython.double, dy=cython.double, d2=cython.double, sx=cython.double, sy=cython.double,
               sxx=cython.double, syy=cython.double, sxy=cython.double, k=cython.Py_ssize_t, n=cython.double,
               mx=cython.double, my=cython.double, cxx=cython.double, cyy=cython.double, cxy=cython.double,
               half=cython.double, root=cython.double, phi=cython.double, ux=cython.double, uy=cython.double,
               t=cython.double, lo=cython.double, hi=cython.double)
def line_end(px: float, py: float, pool) -> tuple[float, float] | None:
    """The unit direction beyond (px, py) if it ends a straight run of the hits in ``pool`` (its
    neighbours within ``END_NEIGHBOURS_M`` all lie on one side of it along their line), else None.
    Two passes over the pool, sums accumulated in its order (no lists: compiled, no allocation)."""
    r2 = END_NEIGHBOURS_M * END_NEIGHBOURS_M
    sx = sy = sxx = syy = sxy = 0.0
    k = 0
    for qx, qy in pool:
        dx, dy = qx - px, qy - py
        d2 = dx * dx + dy * dy
        if 0.0 < d2 <= r2:
            sx += dx
            sy += dy
            sxx += dx * dx
            syy += dy * dy
            sxy += dx * dy
            k += 1
    if k < 2:
        return None
    n = k + 1                       # the neighbours and the hit itself (at the origin)
    mx, my = sx / n, sy / n
    cxx = sxx / n - mx * mx
    cyy = syy / n - my * my
    cxy = sxy / n - mx * my
    half = 0.5 * (cxx - cyy)
    root = math.sqrt(half * half + cxy * cxy)
    if math.sqrt(max(0.0, 0.5 * (cxx + cyy) - root)) > _END_LINE_RMS_M:
        return None
    phi = 0.5 * math.atan2(2.0 * cxy, cxx - cyy)
    ux, uy = math.cos(phi), math.sin(phi)
    lo, hi = math.inf, -math.inf
    for qx, qy in pool:
        dx, dy = qx - px, qy - py
        d2 = dx * dx + dy * dy
        if 0.0 < d2 <= r2:
            t = dx * ux + dy * uy
            if t < lo:
                lo = t
            if t > hi:
                hi = t
    if hi - lo < _END_SPAN_M:
        return None
    if hi <= _END_SLACK_M:
        return (ux, uy)
    if lo >= -_END_SLACK_M:
        return (-ux, -uy)
    return None
