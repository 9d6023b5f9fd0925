"""Small plane-geometry helpers shared by the core modules."""

from __future__ import annotations

import math

try:
    import cython
except ImportError:  # without Cython: its pure-Python mode's names, doing nothing
    from firmware_py.core import _cython as cython  # type: ignore[no-redef]
if cython.compiled:
    from cython.cimports.libc.math import fmod, sqrt
else:
    from math import fmod, sqrt


TWO_PI = 2.0 * math.pi
_PI = math.pi
_INF = math.inf


@cython.locals(angle_rad=cython.double, a=cython.double, two_pi=cython.double, pi=cython.double, inf=cython.double)
def wrap_angle(angle_rad: float) -> float:
    """Wrap an angle into ]-pi, pi], the interval the paper uses for theta_tilde (eq. 4). An infinite
    angle raises as Python's ``math.fmod`` does (the C library's, compiled, would give NaN)."""
    two_pi, pi, inf = TWO_PI, _PI, _INF
    if angle_rad == inf or angle_rad == -inf:
        raise ValueError("math domain error")
    a = fmod(angle_rad, two_pi)
    if a <= -pi:
        a += two_pi
    elif a > pi:
        a -= two_pi
    return a


@cython.dataclasses.dataclass(frozen=True)
@cython.cclass
class Pose:
    """Robot pose in the world frame: axle centre O_m (metres) and heading theta (rad)."""

    x: float
    y: float
    theta: float


@cython.dataclasses.dataclass(frozen=True)
@cython.cclass
class Circle:
    """An obstacle as the paper models it: centre (metres) and radius R_o (metres)."""

    x: float
    y: float
    radius: float


@cython.locals(px=cython.double, py=cython.double, qx=cython.double, qy=cython.double, ox=cython.double,
               oy=cython.double, dx=cython.double, dy=cython.double, l2=cython.double, t=cython.double,
               tc=cython.double, ex=cython.double, ey=cython.double)
def segment_distance(px: float, py: float, qx: float, qy: float, ox: float, oy: float) -> tuple[float, float]:
    """Distance from point O to segment PQ, and the projection parameter t of O on PQ (unclamped)."""
    dx, dy = qx - px, qy - py
    l2 = dx * dx + dy * dy
    if l2 == 0.0:
        return sqrt((ox - px) * (ox - px) + (oy - py) * (oy - py)), 0.0
    t = ((ox - px) * dx + (oy - py) * dy) / l2
    tc = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
    ex, ey = ox - (px + tc * dx), oy - (py + tc * dy)
    return sqrt(ex * ex + ey * ey), t
