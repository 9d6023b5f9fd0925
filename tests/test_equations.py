"""One test (or a few) per equation of the paper, as implemented in firmware_py."""

import math

import pytest

from firmware_py.core import control_law, gain, kinematics
from firmware_py.core.avoidance import limit_cycle
from firmware_py.core.attraction import omega_r_attraction, target_distance, theta_tilde_attraction
from firmware_py.core.geometry import Circle, Pose, wrap_angle
from firmware_py.core.odometry import integrate_arc, tick_delta, update_odometry, wheel_travel
from firmware_py.params import ControllerParams, Params, RobotGeometry


def test_eq1_arc_integration_is_exact_for_constant_v_omega():
    # A full circle of radius 1 m in 2*pi/omega seconds, integrated in one big step per quarter.
    p = Pose(0.0, 0.0, 0.0)
    for _ in range(4):
        p = integrate_arc(p, math.pi / 2, math.pi / 2)   # quarter circle, radius 1
    assert p.x == pytest.approx(0.0, abs=1e-12) and p.y == pytest.approx(0.0, abs=1e-12)
    q = integrate_arc(Pose(0.0, 0.0, 0.0), math.pi / 2, math.pi / 2)
    assert (q.x, q.y, q.theta) == pytest.approx((1.0, 1.0, math.pi / 2))


def test_eq1_straight_line_limit():
    q = integrate_arc(Pose(1.0, 2.0, math.pi / 4), 2.0, 0.0)
    assert (q.x, q.y) == pytest.approx((1.0 + math.sqrt(2), 2.0 + math.sqrt(2)))


def test_wheel_travel_differential_drive():
    r = RobotGeometry(wheel_radius_m=0.05, track_width_m=0.3, ticks_per_rev=1000)
    ds, dth = wheel_travel(1000, 1000, r)
    assert ds == pytest.approx(2 * math.pi * 0.05) and dth == 0.0
    ds, dth = wheel_travel(-1000, 1000, r)
    assert ds == pytest.approx(0.0) and dth == pytest.approx(2 * 2 * math.pi * 0.05 / 0.3)


def test_tick_delta_wraps():
    assert tick_delta(5, 2**32 - 3) == 8
    assert tick_delta(2**32 - 3, 5) == -8
    assert tick_delta(100, 100) == 0


def test_odometry_across_wrap_equals_unwrapped():
    r = RobotGeometry()
    start = Pose(0.0, 0.0, 0.3)
    a, _, _ = update_odometry(start, (2**32 - 10, 2**32 - 20), (30, 50), r)
    b, _, _ = update_odometry(start, (0, 0), (40, 70), r)
    assert a == b


def test_eq2_to_4_theta_tilde_and_distance():
    p = Pose(1.0, 1.0, math.pi / 2)
    assert target_distance(p, 4.0, 5.0) == pytest.approx(5.0)
    assert theta_tilde_attraction(p, 2.0, 1.0) == pytest.approx(-math.pi / 2)
    # Target straight behind: theta_tilde is +pi (the interval is ]-pi, pi]), never -pi.
    assert theta_tilde_attraction(Pose(0, 0, 0), -1.0, 0.0) == math.pi
    assert wrap_angle(-math.pi) == math.pi and wrap_angle(3 * math.pi) == math.pi


def test_eq6_omega_r_is_the_set_point_rotation_rate():
    # omega_r = d/dt atan2(y_T - y, x_T - x) while driving at v with heading theta.
    x, y, th, v, xt, yt = 0.3, -0.2, 0.7, 0.4, 3.0, 2.0
    tt = theta_tilde_attraction(Pose(x, y, th), xt, yt)
    d = target_distance(Pose(x, y, th), xt, yt)
    h = 1e-6
    b0 = math.atan2(yt - y, xt - x)
    b1 = math.atan2(yt - (y + v * h * math.sin(th)), xt - (x + v * h * math.cos(th)))
    assert omega_r_attraction(v, tt, d) == pytest.approx((b1 - b0) / h, rel=1e-5)


def test_eq7_limit_cycle_is_the_circle_R_c_and_a_sets_the_direction():
    for a in (1, -1):
        for ang in (0.0, 1.0, 2.5, -2.0):
            fx, fy = limit_cycle.field(math.cos(ang), math.sin(ang), a)
            assert fx * math.cos(ang) + fy * math.sin(ang) == pytest.approx(0.0, abs=1e-12)   # tangent on rho = 1
    # a = +1: at the top of the circle the field points +x, i.e. clockwise.
    assert limit_cycle.field(0.0, 1.0, 1)[0] > 0 and limit_cycle.field(0.0, 1.0, -1)[0] < 0
    # inside it pushes out, outside it pulls in (radial component)
    fx, _ = limit_cycle.field(0.5, 0.0, 1)
    assert fx > 0
    fx, _ = limit_cycle.field(1.5, 0.0, 1)
    assert fx < 0


def test_eq7_normalisation_makes_the_field_scale_free():
    o_small, o_big = Circle(0, 0, 0.2), Circle(0, 0, 2.0)
    p_small, p_big = Pose(0.06, 0.03, 0.4), Pose(0.6, 0.3, 0.4)
    s = limit_cycle.setpoint(p_small, o_small, 0.1, 1)
    b = limit_cycle.setpoint(p_big, o_big, 1.0, 1)
    assert s[0] == pytest.approx(b[0]) and s[1] == pytest.approx(b[1])
    assert s[2] == pytest.approx(10 * b[2])   # omega_r per unit speed scales with 1 / R_c


@pytest.mark.parametrize("a", [1, -1])
@pytest.mark.parametrize("pose", [Pose(0.9, 0.1, 2.0), Pose(-0.3, 1.4, -0.5), Pose(0.2, -0.7, 3.0)])
def test_eq7_analytic_omega_r_matches_finite_difference(a, pose):
    o, rc, v, h = Circle(0.1, 0.05, 0.3), 0.8, 0.35, 1e-7
    th0, _, w_per_v = limit_cycle.setpoint(pose, o, rc, a)
    moved = Pose(pose.x + v * h * math.cos(pose.theta), pose.y + v * h * math.sin(pose.theta), pose.theta)
    th1, _, _ = limit_cycle.setpoint(moved, o, rc, a)
    assert v * w_per_v == pytest.approx(wrap_angle(th1 - th0) / h, rel=1e-4, abs=1e-6)


def test_r_cl_and_hindering():
    o = Circle(2.0, 0.1, 0.3)
    assert limit_cycle.r_cl(o, 0.2, 0.15) == pytest.approx(0.65)
    assert limit_cycle.hinders(Pose(0, 0, 0), 4.0, 0.0, o, 0.65)
    assert not limit_cycle.hinders(Pose(0, 0, 0), 4.0, 3.0, o, 0.65)
    assert not limit_cycle.hinders(Pose(3.0, 0, 0), 6.0, 0.0, o, 0.65)   # behind the robot
    # centre left of the robot->target line -> pass on the right -> counter-clockwise
    assert limit_cycle.direction_from_side(Pose(0, 0, 0), 4.0, 0.0, o) == -1
    assert limit_cycle.direction_from_side(Pose(0, 0, 0), 4.0, 0.0, Circle(2.0, -0.1, 0.3)) == 1
    assert not limit_cycle.passed_axis(Pose(1.0, 0, 0), 4.0, 0.0, o)
    assert limit_cycle.passed_axis(Pose(2.1, -0.6, 0), 4.0, 0.0, o)


def test_eq8a_printed_law_exceeds_v_max_and_stalls_while_ours_do_not():
    c = ControllerParams()
    assert control_law.velocity_paper_unclamped(math.pi, 0.5, 0.4) > 0.4 * 7   # e^{2} v_max
    assert control_law.velocity_paper(math.pi, 0.5, 0.4) == 0.4
    assert control_law.velocity_paper(0.0, 0.16, 0.4) < 1e-3                  # ~0.8 mm/s at d = 0.16 m
    for tt in (-3.0, -1.0, 0.0, 0.5, 3.1):
        for d in (0.05, 0.16, 1.0, 10.0):
            assert 0.0 <= control_law.velocity_bounded(tt, d, c) <= c.v_max_m_s
    assert control_law.velocity_bounded(0.0, 0.1, c) == pytest.approx(c.v_floor_ratio * c.v_max_m_s)
    assert control_law.velocity_bounded(2.0, 5.0, c) == 0.0   # |theta_tilde| > pi/2: turn on the spot


def test_eq8b_and_eq9_closed_loop_error_decays_as_1_minus_k1T():
    # Ideal unicycle, attraction set-point, no saturation: theta_tilde_{k+1} ~= (1 - k1 T) theta_tilde_k.
    T, k1 = 0.01, 2.0
    p, xt, yt = Pose(0.0, 0.0, 0.0), 5.0, 2.0
    c = ControllerParams()
    tt0 = theta_tilde_attraction(p, xt, yt)
    tt = tt0
    for _ in range(50):
        d = target_distance(p, xt, yt)
        v = control_law.velocity_bounded(tt, d, c)
        w = control_law.angular_velocity(omega_r_attraction(v, tt, d), k1, tt)
        p = integrate_arc(p, v * T, w * T)
        tt = theta_tilde_attraction(p, xt, yt)
    assert tt == pytest.approx(tt0 * (1 - k1 * T) ** 50, rel=2e-2)


def test_eq16_eq17_paper_gain():
    t_min = 0.375
    k1 = gain.k1_paper(0.01, 0.5, 1e-3, t_min)
    assert 0.01 == pytest.approx(0.5 * math.exp(-2 * k1 * t_min))          # eq. 13c at t_s + t_min
    k1_17 = gain.k1_paper(1e-6, 0.5, 1e-3, t_min)                         # V_bs < V_min -> eq. 17
    assert 1e-3 == pytest.approx(0.5 * math.exp(-2 * k1_17 * t_min))


def test_discrete_gain_meets_the_deadline_exactly_and_paper_gain_can_diverge():
    c = ControllerParams(gain="discrete", V_min=1e-4)
    T, t_min, V_bs, V_s = 0.1, 0.2, 1e-6, 4.9       # 10 Hz, jump of ~pi
    ad = gain.adapt(c, V_bs, V_s, t_min, T)
    n = gain.steps_within(t_min, T)
    assert ad.k1 * T < 1.0
    tt = math.sqrt(2 * V_s)
    for _ in range(n):
        tt *= (1 - ad.k1 * T)
    assert ad.feasible == (0.5 * tt * tt <= ad.V_target * (1 + 1e-9))
    k1p = gain.k1_paper(V_bs, V_s, 1e-4, t_min)
    assert k1p * T > 2.0   # the continuous-time formula makes this sampled loop unstable


def test_saturation_keeps_curvature():
    r = RobotGeometry(max_wheel_speed_rad_s=10.0, max_wheel_accel_rad_s2=1e6)
    wl, wr = kinematics.to_wheels(0.4, 6.0, r)
    sl, sr, sat = kinematics.limit(wl, wr, (wl, wr), 0.01, r)
    v0, w0 = kinematics.from_wheels(wl, wr, r)
    v1, w1 = kinematics.from_wheels(sl, sr, r)
    assert sat and max(abs(sl), abs(sr)) == pytest.approx(10.0)
    assert w1 / v1 == pytest.approx(w0 / v0)


def test_t_min():
    p = Params(controller=ControllerParams(epsilon_m=0.2, v_max_m_s=0.5))
    assert p.t_min_s == pytest.approx(0.4)


def test_wrap_angle_is_python_fmod_wrapping_in_either_build():
    """Compiled, wrap_angle uses the C library's fmod and the odometry its sin and cos (what
    Python's math calls): the same values bit for bit, and an infinite angle raises as math.fmod
    does, NaN passing through."""
    import math
    import random

    from firmware_py.core.geometry import wrap_angle
    from firmware_py.core.odometry import integrate_arc

    def reference(a: float) -> float:
        r = math.fmod(a, 2.0 * math.pi)
        return r + 2.0 * math.pi if r <= -math.pi else r - 2.0 * math.pi if r > math.pi else r

    rng = random.Random(33)
    angles = [rng.uniform(-50.0, 50.0) for _ in range(2000)] + [math.pi, -math.pi, 0.0, -0.0, 3 * math.pi, 1e300]
    assert all(wrap_angle(a) == reference(a) for a in angles)
    assert math.isnan(wrap_angle(math.nan))
    for bad in (math.inf, -math.inf):
        with pytest.raises(ValueError):
            wrap_angle(bad)
    p = Pose(1.0, -2.0, 0.3)
    for ds, dth in ((0.01, 0.0), (0.01, 1e-12), (0.02, 0.3), (-0.01, -0.2)):
        q = integrate_arc(p, ds, dth)
        if abs(dth) < 1e-9:
            mid = 0.3 + 0.5 * dth
            want = (1.0 + ds * math.cos(mid), -2.0 + ds * math.sin(mid))
        else:
            r = ds / dth
            want = (1.0 + r * (math.sin(0.3 + dth) - math.sin(0.3)), -2.0 - r * (math.cos(0.3 + dth) - math.cos(0.3)))
        assert (q.x, q.y) == want and q.theta == reference(0.3 + dth)
