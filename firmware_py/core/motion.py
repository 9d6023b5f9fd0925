"""Moving obstacles in the perception: free space that contradicts a hit, and a velocity per mover.

A static surface never moves: a beam that passed freely through a place where a hit was (the
*vacated* test), or a hit where a beam passed freely a scan earlier (the *occupied* test), is
evidence that what the hit belonged to has moved. Both tests ask that the beam crossed the surface
at the hit at a real angle (not edge-on: ``GRAZING_COS``), since a beam that grazes a surface passes
next to its points without touching them.

A circle track with such evidence gets a velocity from a constant-velocity least-squares fit over
its time-stamped hits (``cv_fit``: centre, velocity and radius at once, so a radius guessed wrong
is not read as motion); when the speed is clear of the noise the track is a mover and a
constant-velocity Kalman filter (``Motion``) follows it from then on, one scalar update per hit:
a hit says the surface passes there, |hit - centre| = r, which constrains the centre along the
beam only. A mover seen by one beam therefore has a well-known range rate and an uncertain
lateral speed (its covariance says so), which is what a 16-beam ring can tell.

Pure functions of plain values: no clock, no randomness, no I/O.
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


#: a beam counts as having crossed a surface (not grazed it) when |cos| of the angle between the
#: beam and the surface's normal at the point is at least this (30 degrees off the surface or more)
GRAZING_COS = 0.5
#: Gauss-Newton iterations of a constant-velocity fit (its work: points x this)
CV_ITERATIONS = 6
#: the fit's damping of the centre's step (against one point's squared residual, per m^2)
CV_DAMPING = 1e-6
#: a point within this of a beam's line lies on the beam (range noise is along the beam)
VACATE_LATERAL_M = 0.01
#: ... and is free when it lies this far inside the beam's free length (beyond FREE_MARGIN_M)
VACATE_ALONG_M = 0.03


#: the filter's state: centre x, y (m), velocity vx, vy (m/s), radius r (m)
N_STATE = 5
#: (i, j) of each element of P's upper triangle, in its storage order
_UT = tuple((i, j) for i in range(N_STATE) for j in range(i, N_STATE))
_IDX = {ij: n for n, ij in enumerate(_UT)}


def _at(P, i: int, j: int) -> float:
    return P[_IDX[(i, j) if i <= j else (j, i)]]


@cython.dataclasses.dataclass(frozen=True)
@cython.cclass
class Motion:
    """A mover's constant-velocity estimate: centre (m), velocity (m/s) and radius (m) at ``tick``,
    with the covariance P (the upper triangle of the 5x5 over x, y, vx, vy, r, row by row), where it
    was when it was first seen to move (its trail starts there), when that was, since when it has
    been still (-1: it is moving) and where its centre was then (``still_x``, ``still_y``: a still
    stretch lasts while the centre stays near there, ``perception._follow``)."""

    x: float
    y: float
    vx: float
    vy: float
    r: float
    P: tuple[float, ...]
    tick: int
    x0: float
    y0: float
    since_tick: int
    still_tick: int = -1
    still_x: float = 0.0
    still_y: float = 0.0
    #: since when its recent hits have stood at every standing test (``perception._standing``); -1: not
    standing_tick: int = -1

    @property
    def speed(self) -> float:
        return math.hypot(self.vx, self.vy)


def initial_P(pos_sigma_m: float, vel_sigma_m_s: float, radius_sigma_m: float) -> tuple[float, ...]:
    """A diagonal covariance for a new estimate."""
    d = (pos_sigma_m ** 2, pos_sigma_m ** 2, vel_sigma_m_s ** 2, vel_sigma_m_s ** 2, radius_sigma_m ** 2)
    return tuple(d[i] if i == j else 0.0 for i, j in _UT)


def predict(m: Motion, tick: int, period_s: float, sigma_a: float) -> Motion:
    """The estimate carried to ``tick`` (constant velocity; white acceleration of sigma_a m/s^2; the
    radius constant)."""
    dt = (tick - m.tick) * period_s
    if dt <= 0.0:
        return m
    # P' = F P F^T + Q with F = I + dt (e_x e_vx^T + e_y e_vy^T)
    P = [[_at(m.P, i, j) for j in range(N_STATE)] for i in range(N_STATE)]
    for i in range(N_STATE):          # F P: row x += dt row vx, row y += dt row vy
        P[0][i] += dt * P[2][i]
        P[1][i] += dt * P[3][i]
    for i in range(N_STATE):          # (F P) F^T: column x += dt column vx, ...
        P[i][0] += dt * P[i][2]
        P[i][1] += dt * P[i][3]
    q = sigma_a * sigma_a
    q4, q3, q2 = 0.25 * q * dt ** 4, 0.5 * q * dt ** 3, q * dt * dt
    P[0][0] += q4
    P[1][1] += q4
    P[0][2] += q3
    P[2][0] += q3
    P[1][3] += q3
    P[3][1] += q3
    P[2][2] += q2
    P[3][3] += q2
    return Motion(m.x + m.vx * dt, m.y + m.vy * dt, m.vx, m.vy, m.r, tuple(P[i][j] for i, j in _UT),
                  tick, m.x0, m.y0, m.since_tick, m.still_tick, m.still_x, m.still_y, m.standing_tick)


def update(m: Motion, hx: float, hy: float, sigma_m: float, gate: float = 2.5) -> Motion | None:
    """One hit's scalar update, h = |hit - centre| - r = 0 (linearised at the estimate); None when the
    hit is outside ``gate`` standard deviations of the innovation (another surface). H = (-ex, -ey,
    0, 0, -1): a hit fixes the centre along its direction from the centre and the radius together,
    so hits from two directions at once tell the radius, and one beam alone the range only."""
    dx, dy = hx - m.x, hy - m.y
    rho = math.hypot(dx, dy)
    if rho < 1e-9:
        return None
    H = (-dx / rho, -dy / rho, 0.0, 0.0, -1.0)
    y = m.r - rho                     # innovation: 0 - h(x)
    PH = [sum(_at(m.P, i, j) * H[j] for j in (0, 1, 4)) for i in range(N_STATE)]
    s = PH[0] * H[0] + PH[1] * H[1] + PH[4] * H[4] + sigma_m * sigma_m
    if y * y > gate * gate * s:
        return None
    K = [v / s for v in PH]
    P = tuple(_at(m.P, i, j) - K[i] * PH[j] for i, j in _UT)
    r = m.r + K[4] * y
    return Motion(m.x + K[0] * y, m.y + K[1] * y, m.vx + K[2] * y, m.vy + K[3] * y, r, P, m.tick, m.x0, m.y0,
                  m.since_tick, m.still_tick, m.still_x, m.still_y, m.standing_tick)


def position_sigma(m: Motion) -> float:
    """The standard deviation of the position estimate along its most uncertain direction (m)."""
    p00, p01, p11 = _at(m.P, 0, 0), _at(m.P, 0, 1), _at(m.P, 1, 1)
    half = 0.5 * (p00 - p11)
    return math.sqrt(max(0.0, 0.5 * (p00 + p11) + math.sqrt(half * half + p01 * p01)))


def with_velocity_across(P: tuple[float, ...], ux: float, uy: float, sigma_m_s: float) -> tuple[float, ...]:
    """P with the velocity's variance across the direction (ux, uy) raised to sigma^2 (added)."""
    nx, ny = -uy, ux
    q = sigma_m_s * sigma_m_s
    add = {(2, 2): q * nx * nx, (2, 3): q * nx * ny, (3, 3): q * ny * ny}
    return tuple(p + add.get(ij, 0.0) for p, ij in zip(P, _UT))


def widened(m: Motion, pos_sigma_m: float, vel_sigma_m_s: float) -> Motion:
    """The estimate with its position and velocity uncertainty widened (a manoeuvre: the mover
    turned or stopped where the constant velocity said it would not)."""
    add = (pos_sigma_m ** 2, pos_sigma_m ** 2, vel_sigma_m_s ** 2, vel_sigma_m_s ** 2, 0.0)
    P = tuple(p + (add[i] if i == j else 0.0) for p, (i, j) in zip(m.P, _UT))
    return Motion(m.x, m.y, m.vx, m.vy, m.r, P, m.tick, m.x0, m.y0, m.since_tick, m.still_tick, m.still_x, m.still_y,
                  m.standing_tick)


def speed_sigma(m: Motion) -> float:
    """The standard deviation of the speed estimate (the larger axis of the velocity covariance)."""
    p22, p23, p33 = _at(m.P, 2, 2), _at(m.P, 2, 3), _at(m.P, 3, 3)
    half = 0.5 * (p22 - p33)
    return math.sqrt(max(0.0, 0.5 * (p22 + p33) + math.sqrt(half * half + p23 * p23)))


def _solve(A: list[list[float]], b: list[float]) -> list[float] | None:
    """Gaussian elimination with partial pivoting (the 5x5 normal equations of ``cv_fit``)."""
    n = len(b)
    M = [row[:] + [b[i]] for i, row in enumerate(A)]
    for col in range(n):
        piv = max(range(col, n), key=lambda i: abs(M[i][col]))
        if abs(M[piv][col]) < 1e-12:
            return None
        M[col], M[piv] = M[piv], M[col]
        for i in range(col + 1, n):
            f = M[i][col] / M[col][col]
            if f != 0.0:
                for j in range(col, n + 1):
                    M[i][j] -= f * M[col][j]
    out = [0.0] * n
    for i in range(n - 1, -1, -1):
        out[i] = (M[i][n] - sum(M[i][j] * out[j] for j in range(i + 1, n))) / M[i][i]
    return out


def centroid_velocity(points, taus) -> tuple[float, float]:
    """A first guess of a mover's velocity: the least-squares rate of the centroid of each time's hits
    (the centroid of the hits one scan sees moves with the surface they lie on)."""
    groups: dict[float, list[tuple[float, float]]] = {}
    for p, tau in zip(points, taus):
        groups.setdefault(tau, []).append(p)
    if len(groups) < 2:
        return 0.0, 0.0
    ts = list(groups)
    cs = [(sum(p[0] for p in g) / len(g), sum(p[1] for p in g) / len(g)) for g in groups.values()]
    tm = sum(ts) / len(ts)
    xm = sum(c[0] for c in cs) / len(cs)
    ym = sum(c[1] for c in cs) / len(cs)
    stt = sum((t - tm) ** 2 for t in ts)
    if stt <= 0.0:
        return 0.0, 0.0
    return (sum((t - tm) * (c[0] - xm) for t, c in zip(ts, cs)) / stt,
            sum((t - tm) * (c[1] - ym) for t, c in zip(ts, cs)) / stt)


#: the constant-velocity fit's priors, as weights against one hit's squared residual: a hit's error
#: of about 5 mm against a prior sigma of 1 m/s on the speed and 0.1 m on the radius
W_V, W_R = (0.005 / 1.0) ** 2, (0.005 / 0.1) ** 2
#: the radius's prior when a mover is started: 5 cm about the default obstacle's radius
W_R_MOVER = (0.005 / 0.05) ** 2


@cython.locals(cx=cython.double, cy=cython.double, vx=cython.double, vy=cython.double, r=cython.double,
               r0=cython.double, w_v=cython.double, w_r=cython.double, px=cython.double, py=cython.double,
               tau=cython.double, dx=cython.double, dy=cython.double, rho=cython.double, ex=cython.double,
               ey=cython.double, res=cython.double, sse=cython.double, i=cython.Py_ssize_t, n=cython.Py_ssize_t,
               it=cython.Py_ssize_t, j2=cython.double, j3=cython.double,
               a00=cython.double, a01=cython.double, a02=cython.double, a03=cython.double, a04=cython.double,
               a11=cython.double, a12=cython.double, a13=cython.double, a14=cython.double, a22=cython.double,
               a23=cython.double, a24=cython.double, a33=cython.double, a34=cython.double, a44=cython.double,
               b0=cython.double, b1=cython.double, b2=cython.double, b3=cython.double, b4=cython.double)
def cv_fit(points, taus, cx: float, cy: float, r: float, w_v: float = W_V, w_r: float = W_R,
           iterations: int = CV_ITERATIONS, v0: tuple[float, float] = (0.0, 0.0)
           ) -> tuple[float, float, float, float, float, float] | None:
    """A circle of radius r whose centre moves at a constant velocity through the points p_i seen at
    times tau_i (s, relative to now): (cx, cy, vx, vy, r, rms) by Gauss-Newton from (cx, cy, v0, r),
    with weak priors (``w_v`` on the velocity towards 0, ``w_r`` on r towards its start, as weights
    against one point's squared residual) for the directions one beam cannot see. None when it does not converge. The work is
    len(points) x ``iterations`` point terms (the caller counts it)."""
    n = len(points)
    if n < 4:
        return None
    r0 = r
    vx, vy = v0
    for it in range(iterations):
        a00 = a01 = a02 = a03 = a04 = a11 = a12 = a13 = a14 = a22 = a23 = a24 = a33 = a34 = a44 = 0.0
        b0 = b1 = b2 = b3 = b4 = 0.0
        for i in range(n):
            px, py = points[i]
            tau = taus[i]
            dx, dy = px - (cx + vx * tau), py - (cy + vy * tau)
            rho = sqrt(dx * dx + dy * dy)
            if rho < 1e-9:
                continue
            ex, ey = dx / rho, dy / rho
            res = rho - r
            # J = -(ex, ey, ex tau, ey tau, 1); A += J^T J, b -= J^T res
            j2, j3 = ex * tau, ey * tau
            a00 += ex * ex
            a01 += ex * ey
            a02 += ex * j2
            a03 += ex * j3
            a04 += ex
            a11 += ey * ey
            a12 += ey * j2
            a13 += ey * j3
            a14 += ey
            a22 += j2 * j2
            a23 += j2 * j3
            a24 += j2
            a33 += j3 * j3
            a34 += j3
            a44 += 1.0
            b0 += ex * res
            b1 += ey * res
            b2 += j2 * res
            b3 += j3 * res
            b4 += res
        a22 += w_v
        a33 += w_v
        b2 -= w_v * vx
        b3 -= w_v * vy
        a44 += w_r
        b4 -= w_r * (r - r0)
        # a little damping (Levenberg-Marquardt): one beam's hits all lie on its line and leave the
        # centre's position across it undetermined; there the step stays where it started
        a00 += CV_DAMPING
        a11 += CV_DAMPING
        d = _solve([[a00, a01, a02, a03, a04], [a01, a11, a12, a13, a14], [a02, a12, a22, a23, a24],
                    [a03, a13, a23, a33, a34], [a04, a14, a24, a34, a44]], [b0, b1, b2, b3, b4])
        if d is None:
            return None
        cx, cy, vx, vy, r = cx + d[0], cy + d[1], vx + d[2], vy + d[3], r + d[4]
        if not (math.isfinite(cx) and math.isfinite(cy) and math.isfinite(vx) and math.isfinite(vy)):
            return None
        if abs(d[0]) + abs(d[1]) + abs(d[2]) * 0.1 + abs(d[3]) * 0.1 + abs(d[4]) < 1e-6:
            break
    sse = 0.0
    for i in range(n):
        px, py = points[i]
        tau = taus[i]
        dx, dy = px - (cx + vx * tau), py - (cy + vy * tau)
        res = sqrt(dx * dx + dy * dy) - r
        sse += res * res
    return cx, cy, vx, vy, r, math.sqrt(sse / n)


@cython.locals(px=cython.double, py=cython.double, nx=cython.double, ny=cython.double, ox=cython.double,
               oy=cython.double, ux=cython.double, uy=cython.double, free=cython.double, qx=cython.double,
               qy=cython.double, along=cython.double, lateral=cython.double)
def passes_through(px: float, py: float, nx: float, ny: float, rays) -> bool:
    """Did a beam of ``rays`` (``perception.free_rays``: x, y, ux, uy, free_m) pass freely through
    (px, py), crossing the surface of normal (nx, ny) there (unit; (0, 0): any angle) at a real angle?"""
    for ox, oy, ux, uy, free in rays:
        qx, qy = px - ox, py - oy
        along = qx * ux + qy * uy
        if along <= 0.0 or along > free - VACATE_ALONG_M:
            continue
        lateral = qx * uy - qy * ux
        if -VACATE_LATERAL_M < lateral < VACATE_LATERAL_M:
            if (nx == 0.0 and ny == 0.0) or abs(ux * nx + uy * ny) >= GRAZING_COS:
                return True
    return False


def contradictions(cx: float, cy: float, vx: float, vy: float, r: float, now: int, period_s: float, history,
                   depth_m: float = 0.03, limit: int = 2) -> int:
    """How many beams of the recent scans (``history``: (tick, heading, rays), rays as
    ``perception.free_rays``) passed freely through the disc a mover at (cx, cy) now, moving at
    (vx, vy), with radius r would have filled when they were taken (deeper than ``depth_m`` inside
    it): a beam cannot pass through a body. Stops counting at ``limit``."""
    n = 0
    rin = r - depth_m
    if rin <= 0.0:
        return 0
    for tk, _, rays in history:
        tau = (tk - now) * period_s
        px, py = cx + vx * tau, cy + vy * tau
        for ox, oy, ux, uy, free in rays:
            qx, qy = px - ox, py - oy
            along = qx * ux + qy * uy
            lat2 = qx * qx + qy * qy - along * along
            if lat2 >= rin * rin:
                continue
            # the chord of the inner disc along the beam starts at along - half; free beyond it?
            if along - math.sqrt(rin * rin - lat2) < free and along + math.sqrt(rin * rin - lat2) > 0.0:
                n += 1
                if n >= limit:
                    return n
    return n


#: the beam that saw free space and the one that saw the hit must look the same way (|cos| of the
#: angle between them at least this): then neither can have grazed the surface past the other
SAME_VIEW_COS = math.cos(math.radians(30.0))


def conflicts(points, ticks, dirs, history, limit: int = 1) -> int:
    """Evidence of motion in free space: how many of ``points`` (hit at ``ticks`` by beams of world
    directions ``dirs``) lie where a beam looking the same way passed freely at another time of
    ``history`` ((tick, heading, free_rays)): before the hit, something came in (occupied); after
    it, what was hit has gone (vacated). A standing surface gives neither. Stops at ``limit``."""
    n = 0
    for (px, py), tk, (hx, hy) in zip(points, ticks, dirs):
        for tr, _, rays in history:
            if tr == tk:
                continue
            for ox, oy, ux, uy, free in rays:
                if ux * hx + uy * hy < SAME_VIEW_COS:
                    continue
                qx, qy = px - ox, py - oy
                along = qx * ux + qy * uy
                if along <= 0.0 or along > free - VACATE_ALONG_M:
                    continue
                lateral = qx * uy - qy * ux
                if -VACATE_LATERAL_M < lateral < VACATE_LATERAL_M:
                    n += 1
                    if n >= limit:
                        return n
                    break
    return n


def normal(px: float, py: float, cx: float, cy: float) -> tuple[float, float]:
    """The outward normal at (px, py) of a circle centred at (cx, cy) ((0, 0) at the centre)."""
    dx, dy = px - cx, py - cy
    n = math.hypot(dx, dy)
    return (dx / n, dy / n) if n > 1e-9 else (0.0, 0.0)


def ray_box(rays) -> tuple[float, float, float, float]:
    """(x_min, y_min, x_max, y_max) of every beam's free part: a point outside cannot be vacated."""
    xs = [o for ox, oy, ux, uy, f in rays for o in (ox, ox + ux * f)]
    ys = [o for ox, oy, ux, uy, f in rays for o in (oy, oy + uy * f)]
    return (min(xs), min(ys), max(xs), max(ys)) if xs else (math.inf, math.inf, -math.inf, -math.inf)
