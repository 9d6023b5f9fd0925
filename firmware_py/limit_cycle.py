"""Limit-cycle (orbital) obstacle avoidance (eq. 7 and the 4-step algorithm of sec. II-B / ref. [13]).

Eq. 7 as printed, x_dot = a*y + x*(R_c^2 - x^2 - y^2), mixes metres (a*y) with cubic metres (the
radial term), so the shape of the field, and how sharply the robot is pulled onto the circle,
changes with the obstacle's size. We evaluate it in coordinates normalised by R_c,
x_n = x_r / R_c, y_n = y_r / R_c:

    x_n' = a*y_n + x_n*(1 - x_n^2 - y_n^2)
    y_n' = -a*x_n + y_n*(1 - x_n^2 - y_n^2)

which has the same limit cycle (the circle of radius R_c), the same direction of rotation, and a
radial-to-tangential ratio (1 - rho^2) that depends only on rho = r/R_c. Only the direction of the
field is used (theta_d = atan2(y_n', x_n')), so the overall scale does not matter.

a = +1 turns clockwise, a = -1 counter-clockwise (as in eq. 7: at (0, R_c) the field points +x).
"""

from __future__ import annotations

import math

from firmware_py.geometry import Circle, Pose, segment_distance, wrap_angle


def r_cl(obstacle: Circle, robot_radius_m: float, epsilon_m: float) -> float:
    """R_cl = R_o + R_r + epsilon: the circle the robot must not enter."""
    return obstacle.radius + robot_radius_m + epsilon_m


def field(xn: float, yn: float, a: int) -> tuple[float, float]:
    """Normalised eq. 7 at (x_n, y_n)."""
    s = 1.0 - xn * xn - yn * yn
    return a * yn + xn * s, -a * xn + yn * s


def setpoint(pose: Pose, obstacle: Circle, r_c: float, a: int) -> tuple[float, float, float]:
    """(theta_d, theta_tilde, omega_r per unit v) for following the limit cycle of radius ``r_c``.

    omega_r = d(theta_d)/dt is analytic and linear in the robot's speed v: theta_d = atan2(g, f)
    with (f, g) = field(x_n, y_n), so d(theta_d)/dt = (f*g' - g*f') / (f^2 + g^2), with f' and g'
    from the Jacobian of the field and the robot's velocity v (cos theta, sin theta) / R_c (the
    obstacle is static). f^2 + g^2 = rho^2 (1 + s^2) vanishes only at the obstacle's centre.
    Multiply the third value by the commanded v to get omega_r.
    """
    xn = (pose.x - obstacle.x) / r_c
    yn = (pose.y - obstacle.y) / r_c
    s = 1.0 - xn * xn - yn * yn
    f = a * yn + xn * s
    g = -a * xn + yn * s
    theta_d = math.atan2(g, f)
    xd = math.cos(pose.theta) / r_c
    yd = math.sin(pose.theta) / r_c
    fd = (s - 2.0 * xn * xn) * xd + (a - 2.0 * xn * yn) * yd
    gd = (-a - 2.0 * xn * yn) * xd + (s - 2.0 * yn * yn) * yd
    n2 = f * f + g * g
    omega_r_per_v = (f * gd - g * fd) / n2 if n2 > 1e-18 else 0.0
    return theta_d, wrap_angle(theta_d - pose.theta), omega_r_per_v


def hinders(pose: Pose, x_t: float, y_t: float, obstacle: Circle, r_cl_m: float, margin_m: float = 0.0) -> bool:
    """Does ``obstacle`` hinder the straight path robot -> target?

    The segment robot -> target crosses the R_cl circle (by more than ``margin_m``) and the obstacle
    lies ahead along it (its projection on the segment is past the robot). An obstacle behind the
    robot never hinders, so leaving an orbit towards the target cannot re-trigger it.
    """
    dist, t = segment_distance(pose.x, pose.y, x_t, y_t, obstacle.x, obstacle.y)
    return t > 0.0 and dist < r_cl_m - margin_m


def intrudes(pose: Pose, obstacle: Circle, r_cl_m: float) -> bool:
    """The robot is inside R_cl and heading towards the obstacle centre.

    Not in the paper: its rule only looks at the line to the target, so the orbit around one
    obstacle can run into a neighbour that does not hinder that line. Treating such a neighbour as
    hindering engages it before its R_o + R_r circle is reached (the robot is still >= R_cl - R_o - R_r
    - (travel in one period) away).
    """
    dx, dy = obstacle.x - pose.x, obstacle.y - pose.y
    return math.hypot(dx, dy) < r_cl_m and dx * math.cos(pose.theta) + dy * math.sin(pose.theta) > 0.0


def direction_from_side(pose: Pose, x_t: float, y_t: float, obstacle: Circle) -> int:
    """a = +/-1 from the side of the line robot -> target the obstacle centre lies on.

    Obstacle left of the line -> pass it on the right -> counter-clockwise (a = -1), and vice versa.
    A centre exactly on the line goes clockwise (a = +1): a fixed tie-break keeps the step deterministic.
    """
    cross = (x_t - pose.x) * (obstacle.y - pose.y) - (y_t - pose.y) * (obstacle.x - pose.x)
    return -1 if cross > 0.0 else 1


def passed_axis(pose: Pose, x_t: float, y_t: float, obstacle: Circle) -> bool:
    """True once the robot is past the obstacle's axis perpendicular to the obstacle -> target line."""
    return (pose.x - obstacle.x) * (x_t - obstacle.x) + (pose.y - obstacle.y) * (y_t - obstacle.y) > 0.0


def can_pass_between(o1: Circle, r_cl1: float, o2: Circle, r_cl2: float) -> bool:
    """The robot fits between two obstacles only if their R_cl circles do not overlap."""
    return math.hypot(o1.x - o2.x, o1.y - o2.y) > r_cl1 + r_cl2
