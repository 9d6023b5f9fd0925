"""Dead reckoning from cumulative wheel-encoder ticks (unsigned counters that wrap; 32-bit by default,
24-bit as the ENCODERS frame carries them).

The pose is integrated with the exact arc of the unicycle model (eq. 1) under the assumption that
v and omega were constant over the period: a straight segment when dtheta == 0, a circular arc
otherwise. This is exact for constant wheel speeds, unlike Euler integration.
"""

from __future__ import annotations

try:
    import cython
except ImportError:  # without Cython: its pure-Python mode's names, doing nothing
    from firmware_py.core import _cython as cython  # type: ignore[no-redef]

if cython.compiled:     # the C library's, as Python's math calls them (for the finite values here)
    from cython.cimports.libc.math import cos, sin
else:
    from math import cos, sin
import math

from firmware_py.core.geometry import Pose, wrap_angle
from firmware_py.params import RobotGeometry

COUNTER_MODULUS = 1 << 32


@cython.dataclasses.dataclass(frozen=True)
@cython.cclass
class Odometry:
    """The controller's state of dead reckoning (``ControllerState.odometry``; ``sample`` updates it)."""

    pose: Pose
    #: the counters of the last accepted sample, modulo the base's counter width; None until the
    #: first real sample (the start pose is where the robot is then)
    last_ticks: tuple[int, int] | None = None


@cython.locals(odo=Odometry)
def sample(odo: Odometry, ticks_left: int, ticks_right: int, valid: bool, robot: RobotGeometry) -> Odometry:
    """``odo`` after an encoder sample: the pose moved by the arc since the last one (``valid`` False:
    the ticks are placeholders, nothing moves)."""
    if not valid:
        return odo
    m = 1 << robot.encoder_counter_bits
    ticks = (ticks_left % m, ticks_right % m)
    pose = odo.pose if odo.last_ticks is None else update_odometry(odo.pose, odo.last_ticks, ticks, robot)[0]
    return Odometry(pose, ticks)


def tick_delta(new: int, old: int, modulus: int = COUNTER_MODULUS) -> int:
    """Signed difference of two counter readings modulo ``modulus``, correct across wrap (|delta| < modulus/2)."""
    d = (new - old) % modulus
    return d - modulus if d >= modulus >> 1 else d


@cython.locals(pose=Pose, ds_m=cython.double, dtheta_rad=cython.double, th=cython.double, mid=cython.double,
               r=cython.double, th1=cython.double)
def integrate_arc(pose: Pose, ds_m: float, dtheta_rad: float) -> Pose:
    """Advance ``pose`` by arc length ``ds_m`` while turning by ``dtheta_rad`` (exact for a circle arc)."""
    th = pose.theta
    if abs(dtheta_rad) < 1e-9:
        # Second-order expansion of the arc; exact in the limit and free of 0/0.
        mid = th + 0.5 * dtheta_rad
        return Pose(pose.x + ds_m * cos(mid), pose.y + ds_m * sin(mid), wrap_angle(th + dtheta_rad))
    r = ds_m / dtheta_rad
    th1 = th + dtheta_rad
    return Pose(pose.x + r * (sin(th1) - sin(th)),
                pose.y - r * (cos(th1) - cos(th)),
                wrap_angle(th1))


def wheel_travel(ticks_left: int, ticks_right: int, robot: RobotGeometry) -> tuple[float, float]:
    """(ds_m, dtheta_rad) of the axle centre for signed tick increments of each wheel."""
    k = 2.0 * math.pi * robot.wheel_radius_m / robot.ticks_per_rev
    dl, dr = ticks_left * k, ticks_right * k
    return 0.5 * (dl + dr), (dr - dl) / robot.track_width_m


@cython.locals(pose=Pose)
def update_odometry(pose: Pose, last_ticks: tuple[int, int], ticks: tuple[int, int],
                    robot: RobotGeometry) -> tuple[Pose, float, float]:
    """New pose and the (ds_m, dtheta_rad) travelled since the previous encoder sample."""
    m = 1 << robot.encoder_counter_bits
    half = m >> 1
    dl = (ticks[0] - last_ticks[0]) % m   # tick_delta, inlined: this runs every tick
    dr = (ticks[1] - last_ticks[1]) % m
    ds, dth = wheel_travel(dl - m if dl >= half else dl, dr - m if dr >= half else dr, robot)
    return integrate_arc(pose, ds, dth), ds, dth
