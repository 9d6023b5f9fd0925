"""Hypothesis properties of the core: Lyapunov decrease, discrete-gain deadline, saturation, wrap."""

import math

from hypothesis import assume, given, settings
from hypothesis import strategies as st

from firmware_py.core import control_law, gain, kinematics
from firmware_py.core.avoidance import limit_cycle
from firmware_py.core.attraction import omega_r_attraction, target_distance, theta_tilde_attraction
from firmware_py.core.geometry import Circle, Pose
from firmware_py.core.odometry import tick_delta, update_odometry
from firmware_py.params import ControllerParams, RobotGeometry

C = ControllerParams()
ROBOT = RobotGeometry()
coord = st.floats(-5.0, 5.0, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)


def _advance(p: Pose, v: float, w: float, T: float, n: int = 20) -> Pose:
    """Ideal unicycle under a held (v, omega) for T, integrated finely (exact arc per sub-step)."""
    from firmware_py.core.odometry import integrate_arc
    for _ in range(n):
        p = integrate_arc(p, v * T / n, w * T / n)
    return p


@settings(max_examples=300, deadline=None)
@given(x=coord, y=coord, th=angle, xt=coord, yt=coord, k1=st.floats(0.2, 20.0), T=st.sampled_from([0.002, 0.01, 0.02]))
def test_attraction_V_decreases_between_switches_when_unsaturated(x, y, th, xt, yt, k1, T):
    p = Pose(x, y, th)
    d = target_distance(p, xt, yt)
    assume(d > 0.3 and k1 * T < 0.9)
    tt = theta_tilde_attraction(p, xt, yt)
    v = control_law.velocity_bounded(tt, d, C)
    w = control_law.angular_velocity(omega_r_attraction(v, tt, d), k1, tt)
    wl, wr = kinematics.to_wheels(v, w, ROBOT)
    assume(max(abs(wl), abs(wr)) <= ROBOT.max_wheel_speed_rad_s)   # unsaturated
    tt1 = theta_tilde_attraction(_advance(p, v, w, T), xt, yt)
    V0, V1 = 0.5 * tt * tt, 0.5 * tt1 * tt1
    assert V1 <= max(V0, C.V_min)


@settings(max_examples=300, deadline=None)
@given(r=st.floats(0.0, 2.0), phi=angle, th=angle, a=st.sampled_from([1, -1]), ro=st.floats(0.1, 1.0),
       k1=st.floats(0.2, 20.0), T=st.sampled_from([0.002, 0.01, 0.02]))
def test_limit_cycle_V_decreases_between_switches_when_unsaturated(r, phi, th, a, ro, k1, T):
    o = Circle(0.0, 0.0, ro)
    rc = ro + 0.35
    rho = rc * (0.6 + r)       # from well inside to well outside the limit cycle
    p = Pose(rho * math.cos(phi), rho * math.sin(phi), th)
    assume(k1 * T < 0.9 and math.hypot(p.x, p.y) > ro + 0.2)
    _, tt, w_per_v = limit_cycle.setpoint(p, o, rc, a)
    v = control_law.velocity_bounded(tt, 3.0, C)
    w = control_law.angular_velocity(v * w_per_v, k1, tt)
    wl, wr = kinematics.to_wheels(v, w, ROBOT)
    assume(max(abs(wl), abs(wr)) <= ROBOT.max_wheel_speed_rad_s)
    _, tt1, _ = limit_cycle.setpoint(_advance(p, v, w, T), o, rc, a)
    assert 0.5 * tt1 * tt1 <= max(0.5 * tt * tt, C.V_min)


@settings(max_examples=500, deadline=None)
@given(V_bs=st.floats(0.0, 5.0), V_s=st.floats(1e-6, 4.93), T=st.sampled_from([0.001, 0.005, 0.01, 0.02, 0.05, 0.1]),
       t_min=st.floats(0.01, 2.0), V_min=st.floats(1e-5, 0.1))
def test_discrete_gain_recovers_within_t_min_when_not_capped(V_bs, V_s, T, t_min, V_min):
    c = ControllerParams(gain="discrete", V_min=V_min, k1_nominal=1.0)
    ad = gain.adapt(c, V_bs, V_s, t_min, T)
    assert 0.0 < ad.k1 * T < 1.0                       # never k1 T >= 1
    n = gain.steps_within(t_min, T)
    assert n * T >= t_min - 1e-9 and (n - 1) * T < t_min
    tt = math.sqrt(2.0 * V_s)
    for _ in range(n):
        tt *= 1.0 - ad.k1 * T                          # the sampled, unsaturated loop (eq. 9 discretised)
    if ad.feasible:
        assert 0.5 * tt * tt <= ad.V_target * (1 + 1e-9)
    else:
        assert math.isclose(ad.k1 * T, c.k1T_max)      # only the k1 T cap can make it infeasible


@settings(max_examples=500, deadline=None)
@given(v=st.floats(-2.0, 2.0), w=st.floats(-20.0, 20.0))
def test_speed_saturation_keeps_curvature(v, w):
    r = RobotGeometry(max_wheel_accel_rad_s2=1e9)
    wl, wr = kinematics.to_wheels(v, w, r)
    sl, sr, sat = kinematics.limit(wl, wr, (wl, wr), 0.01, r)
    assert max(abs(sl), abs(sr)) <= r.max_wheel_speed_rad_s * (1 + 1e-12)
    v1, w1 = kinematics.from_wheels(sl, sr, r)
    # same curvature: omega * v1 == omega1 * v (cross-multiplied, no division by zero)
    assert math.isclose(w * v1, w1 * v, rel_tol=1e-9, abs_tol=1e-9)
    assert sat == (max(abs(wl), abs(wr)) > r.max_wheel_speed_rad_s)


@settings(max_examples=300, deadline=None)
@given(start=st.integers(0, 2**32 - 1), dl=st.integers(-50000, 50000), dr=st.integers(-50000, 50000), th=angle)
def test_odometry_is_right_across_counter_wrap(start, dl, dr, th):
    p0 = Pose(1.0, -2.0, th)
    last = (start, (start + 12345) % 2**32)
    new = ((last[0] + dl) % 2**32, (last[1] + dr) % 2**32)
    assert tick_delta(new[0], last[0]) == dl and tick_delta(new[1], last[1]) == dr
    wrapped, _, _ = update_odometry(p0, last, new, ROBOT)
    plain, _, _ = update_odometry(p0, (0, 0), (dl, dr), ROBOT)
    assert wrapped == plain
