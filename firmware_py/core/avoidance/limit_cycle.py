"""Limit-cycle (orbital) obstacle avoidance (eq. 7 and the 4-step algorithm of sec. II-B / ref. [13]),
for circles and for the rounded convex shapes of ``avoidance.shapes`` (walls, groups).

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

Shapes other than circles. The authors' follow-up (Adouane, Benzerrouk, Martinet, IFAC 2011)
encloses long obstacles and groups in *elliptic* limit cycles. An ellipse around a wall of half
length h with a margin r must bulge about sqrt(r h / 2) from the wall's middle, and the walls of a
room have no ellipse the robot is outside of. We keep the idea (one closed, attracting cycle around
the whole obstacle, the same control law and V) with a different curve: the points at distance R_c
from a convex skeleton (``shapes.Shape``). With q(p) the skeleton point nearest to the robot, the
normalised coordinates become (x_n, y_n) = (p - q(p)) / R_c and the field is eq. 7 in them. For a
circle q is the centre: exactly the field above. Along a wall the cycle is the straight line at
distance R_c (theta_d constant on it: omega_r = 0); round an end it is the circle about the end.
omega_r stays analytic: d(x_n, y_n)/dt = (I - J_q) v / R_c, with J_q = 0 where q is a vertex and
J_q = e e^T (e the edge's unit direction) where q lies inside an edge: only the velocity's
component along the normal moves the robot's normalised position. The field's direction is
continuous everywhere outside the skeleton; omega_r jumps where q changes from an edge to a vertex
(the cycle's curvature jumps from 0 to 1/R_c there), which V = theta_tilde^2 / 2 does not see:
eq. 8b makes theta_tilde decay whatever omega_r is, as long as it is the set-point's true rate.
"""

from __future__ import annotations

import math

try:
    import cython
except ImportError:  # without Cython: its pure-Python mode's names, doing nothing
    from firmware_py.core import _cython as cython  # type: ignore[no-redef]

from firmware_py.core.avoidance import shapes
from firmware_py.core.avoidance.shapes import Shape
from firmware_py.core.geometry import Circle, Pose, segment_distance, wrap_angle


def r_cl(obstacle: Circle | Shape, robot_radius_m: float, epsilon_m: float) -> float:
    """R_cl = R_o + R_r + epsilon: the circle (the distance from the skeleton) the robot must not enter."""
    return (obstacle.radius if isinstance(obstacle, Circle) else obstacle.radius_m) + robot_radius_m + epsilon_m


def field(xn: float, yn: float, a: int) -> tuple[float, float]:
    """Normalised eq. 7 at (x_n, y_n)."""
    s = 1.0 - xn * xn - yn * yn
    return a * yn + xn * s, -a * xn + yn * s


@cython.locals(r_c=cython.double, a=cython.double, qx=cython.double, qy=cython.double, ex=cython.double,
               ey=cython.double, px=cython.double, py=cython.double, theta=cython.double, xn=cython.double,
               yn=cython.double, s=cython.double, f=cython.double, g=cython.double, theta_d=cython.double,
               ct=cython.double, st=cython.double, dot=cython.double, xd=cython.double, yd=cython.double,
               fd=cython.double, gd=cython.double, n2=cython.double, omega_r_per_v=cython.double, pose=Pose)
def setpoint(pose: Pose, obstacle: Circle | Shape, r_c: float, a: int) -> tuple[float, float, float]:
    """(theta_d, theta_tilde, omega_r per unit v) for following the limit cycle at ``r_c``.

    omega_r = d(theta_d)/dt is analytic and linear in the robot's speed v: theta_d = atan2(g, f)
    with (f, g) = field(x_n, y_n), so d(theta_d)/dt = (f*g' - g*f') / (f^2 + g^2), with f' and g'
    from the Jacobian of the field and d(x_n, y_n)/dt = (I - J_q) v (cos theta, sin theta) / R_c
    (the obstacle is static; see the module docstring for J_q). f^2 + g^2 = rho^2 (1 + s^2) vanishes
    only on the skeleton. Multiply the third value by the commanded v to get omega_r.
    """
    px, py, theta = pose.x, pose.y, pose.theta
    if isinstance(obstacle, Circle):
        qx, qy, ex, ey = obstacle.x, obstacle.y, 0.0, 0.0
    else:
        qx, qy, ex, ey, _ = shapes.closest(obstacle.vertices, px, py)
    xn = (px - qx) / r_c
    yn = (py - qy) / r_c
    s = 1.0 - xn * xn - yn * yn
    f = a * yn + xn * s
    g = -a * xn + yn * s
    theta_d = math.atan2(g, f)
    ct, st = math.cos(theta), math.sin(theta)
    if ex != 0.0 or ey != 0.0:
        dot = ct * ex + st * ey
        ct, st = ct - dot * ex, st - dot * ey
    xd = ct / r_c
    yd = st / r_c
    fd = (s - 2.0 * xn * xn) * xd + (a - 2.0 * xn * yn) * yd
    gd = (-a - 2.0 * xn * yn) * xd + (s - 2.0 * yn * yn) * yd
    n2 = f * f + g * g
    omega_r_per_v = (f * gd - g * fd) / n2 if n2 > 1e-18 else 0.0
    return theta_d, wrap_angle(theta_d - theta), omega_r_per_v


@cython.locals(pose=Pose)
def hinders(pose: Pose, x_t: float, y_t: float, obstacle: Circle | Shape, r_cl_m: float,
            margin_m: float = 0.0) -> bool:
    """Does ``obstacle`` hinder the straight path robot -> target?

    The segment robot -> target comes within R_cl of the skeleton (by more than ``margin_m``) and the
    closest approach lies ahead along it (for a circle: its centre projects past the robot). An
    obstacle behind the robot never hinders, so leaving an orbit towards the target cannot
    re-trigger it.
    """
    if isinstance(obstacle, Circle):
        dist, t = segment_distance(pose.x, pose.y, x_t, y_t, obstacle.x, obstacle.y)
        return t > 0.0 and dist < r_cl_m - margin_m
    dist, t = shapes.path_distance(pose.x, pose.y, x_t, y_t, obstacle.vertices)
    return t > 0.0 and dist < r_cl_m - margin_m


@cython.locals(pose=Pose)
def intrudes(pose: Pose, obstacle: Circle | Shape, r_cl_m: float) -> bool:
    """The robot is inside R_cl and heading towards the obstacle (its nearest skeleton point).

    Not in the paper: its rule only looks at the line to the target, so the orbit around one
    obstacle can run into a neighbour that does not hinder that line. Treating such a neighbour as
    hindering engages it before its R_o + R_r circle is reached (the robot is still >= R_cl - R_o - R_r
    - (travel in one period) away).
    """
    if isinstance(obstacle, Circle):
        qx, qy = obstacle.x, obstacle.y
    else:
        qx, qy, _, _, inside = shapes.closest(obstacle.vertices, pose.x, pose.y)
        if inside:
            return True
    dx, dy = qx - pose.x, qy - pose.y
    return math.hypot(dx, dy) < r_cl_m and dx * math.cos(pose.theta) + dy * math.sin(pose.theta) > 0.0


@cython.locals(pose=Pose)
def direction_from_side(pose: Pose, x_t: float, y_t: float, obstacle: Circle) -> int:
    """a = +/-1 from the side of the line robot -> target the obstacle centre lies on.

    Obstacle left of the line -> pass it on the right -> counter-clockwise (a = -1), and vice versa.
    A centre exactly on the line goes clockwise (a = +1): a fixed tie-break keeps the step deterministic.
    """
    cross = (x_t - pose.x) * (obstacle.y - pose.y) - (y_t - pose.y) * (obstacle.x - pose.x)
    return -1 if cross > 0.0 else 1


def direction_from_extent(pose: Pose, x_t: float, y_t: float, vertices, r_cl_m: float) -> int:
    """a = +/-1 for a shape: pass on the side where its R_cl extent, seen from the robot, leaves the
    target direction least (the extreme tangents of a rounded convex polygon touch its vertices'
    R_cl circles). For one vertex this is the side rule above, up to the tie on the line."""
    base = math.atan2(y_t - pose.y, x_t - pose.x)
    left = right = -math.pi
    for vx, vy in vertices:
        dist = math.hypot(vx - pose.x, vy - pose.y)
        alpha = wrap_angle(math.atan2(vy - pose.y, vx - pose.x) - base)
        beta = math.asin(min(1.0, r_cl_m / dist)) if dist > 0.0 else math.pi / 2
        left, right = max(left, alpha + beta), max(right, beta - alpha)
    return 1 if left < right else -1


@cython.locals(pose=Pose)
def passed_axis(pose: Pose, x_t: float, y_t: float, obstacle: Circle | Shape) -> bool:
    """True once the robot is past the obstacle's axis perpendicular to the obstacle -> target line
    (for a shape, through its skeleton point nearest the target)."""
    if isinstance(obstacle, Circle):
        cx, cy = obstacle.x, obstacle.y
    else:
        cx, cy = shapes.reference_point(obstacle.vertices, x_t, y_t)
    return (pose.x - cx) * (x_t - cx) + (pose.y - cy) * (y_t - cy) > 0.0


def can_pass_between(o1: Circle | Shape, r_cl1: float, o2: Circle | Shape, r_cl2: float) -> bool:
    """The robot fits between two obstacles only if their R_cl regions do not overlap."""
    if isinstance(o1, Circle) and isinstance(o2, Circle):
        return math.hypot(o1.x - o2.x, o1.y - o2.y) > r_cl1 + r_cl2
    return shapes.skeleton_distance(shapes.as_shape(o1).vertices, shapes.as_shape(o2).vertices) > r_cl1 + r_cl2


# -- a moving obstacle: the same cycle in its frame ------------------------------------------------

def relative_target(x: float, y: float, x_t: float, y_t: float, wx: float, wy: float, v_ref: float,
                    horizon_s: float) -> tuple[float, float]:
    """The target as a mover's frame sees it when the robot, heading for it at ``v_ref``, gets there:
    T - w tau, tau = d / v_ref capped at ``horizon_s`` (a constant velocity is a guess that holds for
    a few seconds, not for the whole way). The direction robot -> this point is the relative velocity
    of a robot driving straight to the target: the paper's tests on the line robot -> target
    (hinders, the side rule, the axis) done on it are the same tests in the mover's frame."""
    tau = min(math.hypot(x_t - x, y_t - y) / v_ref, horizon_s) if v_ref > 0.0 else horizon_s
    return x_t - wx * tau, y_t - wy * tau


def moving_heading(theta_f: float, wx: float, wy: float, v_ref: float) -> tuple[float, bool]:
    """(theta_d, feasible): the heading whose velocity at ``v_ref``, less the mover's (wx, wy), points
    along the cycle's field direction ``theta_f``: v u(theta_d) = w + lambda f, lambda > 0 (in the
    mover's frame the robot then moves along eq. 7's field, so the paper's orbit argument holds
    there). Not feasible when the mover is as fast as ``v_ref`` along the field or faster: then the
    field direction itself (the best the robot can do; the supervisor decides the rest)."""
    fx, fy = math.cos(theta_f), math.sin(theta_f)
    b = wx * fx + wy * fy
    disc = b * b - (wx * wx + wy * wy) + v_ref * v_ref
    if disc < 0.0:
        return theta_f, False
    lam = -b + math.sqrt(disc)
    if lam <= 0.0:
        return theta_f, False
    return math.atan2(wy + lam * fy, wx + lam * fx), True


def moving_setpoint(pose: Pose, obstacle: Circle | Shape, r_c: float, a: int, wx: float, wy: float,
                    v_ref: float) -> tuple[float, float]:
    """(theta_d, theta_tilde) of eq. 7's cycle round a mover, followed in its frame (``moving_heading``).
    Its rate omega_r is taken over the coming period with the mover moved on (the step's predicted
    rate), so theta_tilde obeys eq. 12 with this set-point as with a static one."""
    theta_f = setpoint(pose, obstacle, r_c, a)[0]
    theta_d = moving_heading(theta_f, wx, wy, v_ref)[0]
    return theta_d, wrap_angle(theta_d - pose.theta)


def shifted(obstacle: Circle | Shape, dx: float, dy: float) -> Circle | Shape:
    """The obstacle moved by (dx, dy)."""
    if isinstance(obstacle, Circle):
        return Circle(obstacle.x + dx, obstacle.y + dy, obstacle.radius)
    return Shape(tuple((vx + dx, vy + dy) for vx, vy in obstacle.vertices), obstacle.radius_m)
