"""The discrete gain's design for the wheels' carry-over over the first period after a switch (gain.py)."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_py.core import gain
from firmware_py.params import ControllerParams
from plant_sim.physics import Plant, PlantParams
from plant_sim.world import World

C = ControllerParams()          # discrete gain, wheel_lag_s = 0.02 (the simulated base's tau)
T20 = 0.05


def _turn_in_place(k1: float, theta0: float, omega_w: float, period_s: float, ticks: int) -> list[float]:
    """V per tick of a robot turning on the spot towards heading 0 (omega_r = 0) on the simulated
    base (first-order wheel lag, exact), its wheels turning at omega_w when the switch is made."""
    pp = PlantParams()
    half = pp.track_width_m / (2.0 * pp.wheel_radius_m)
    plant = Plant(pp, World(), 0.0, 0.0, -theta0)
    plant.state.w_left, plant.state.w_right = -omega_w * half, omega_w * half
    out = []
    for _ in range(ticks):
        tt = -plant.state.theta
        out.append(0.5 * tt * tt)
        w = k1 * tt                                  # eq. 9 with omega_r = 0
        plant.command(-w * half, w * half)
        plant.advance(period_s)
    return out


def _recovered_tick(Vs: list[float], V_target: float) -> int:
    return next(i for i, V in enumerate(Vs) if V <= V_target)


def test_after_a_fast_turn_the_lag_aware_gain_recovers_in_time_and_the_lag_free_one_does_not():
    # as in hard world 10072 at 20 Hz: a small switch (V_s = 1.43 V_min) made while the wheels still
    # turned at the previous, saturated command's rate, here 2 rad/s off the set-point's (1.5-2.6 in
    # the late switches seen), turning theta_tilde further away
    theta0, omega_w, V_bs = -0.0535, 2.0, 1e-3
    V_s = 0.5 * theta0 ** 2
    t_min = C.epsilon_m / C.v_max_m_s
    deadline = math.floor((t_min + T20) / T20)             # t_min + T, in ticks: 8
    free = gain.adapt(C, V_bs, V_s, t_min, T20)
    aware = gain.adapt(C, V_bs, V_s, t_min, T20, theta0, omega_w)
    assert aware.feasible and aware.k1 > free.k1
    late = _recovered_tick(_turn_in_place(free.k1, theta0, omega_w, T20, 20), free.V_target)
    in_time = _recovered_tick(_turn_in_place(aware.k1, theta0, omega_w, T20, 20), aware.V_target)
    assert late > deadline >= in_time
    # the model of the first period is what the plant does (to the quantisation of nothing: exact lag)
    g = gain.carry_s(C.wheel_lag_s, T20)
    predicted = gain.theta_after(aware.k1, theta0, 1, T20, g, omega_w * g)
    V1 = _turn_in_place(aware.k1, theta0, omega_w, T20, 2)[1]
    assert 0.5 * predicted ** 2 == pytest.approx(V1, rel=0.02)


def test_without_carry_over_the_design_is_the_lag_free_one():
    t_min = 0.375
    for V_s in (2e-3, 0.05, 1.0):
        free = gain.adapt(C, 1e-4, V_s, t_min, T20)
        no_lag = gain.adapt(ControllerParams(wheel_lag_s=0.0), 1e-4, V_s, t_min, T20, -math.sqrt(2 * V_s), 1.0)
        assert no_lag == free                                # tau = 0: the closed form, bit for bit
    assert gain.carry_s(0.0, T20) == 0.0
    assert gain.carry_s(0.02, T20) == pytest.approx(0.02 * (1 - math.exp(-2.5)))


@settings(max_examples=300, deadline=None)
@given(theta_s=st.floats(-3.0, 3.0).filter(lambda t: abs(t) > 0.05), dw=st.floats(-5.0, 5.0),
       T=st.sampled_from([0.005, 0.01, 0.02, 0.05, 0.1]), tau=st.floats(0.0, 0.05))
def test_lag_aware_gain_meets_its_model_whenever_it_says_feasible(theta_s, dw, T, tau):
    c = ControllerParams(wheel_lag_s=tau)
    t_min = 0.375
    V_s = 0.5 * theta_s ** 2
    ad = gain.adapt(c, 1e-4, V_s, t_min, T, theta_s, dw)
    assert gain.nominal_k1(c, T) <= ad.k1 <= c.k1T_max / T * (1 + 1e-12)
    n = gain.steps_within(t_min, T)
    g = gain.carry_s(tau, T)
    tt = gain.theta_after(ad.k1, theta_s, n, T, g, dw * g)
    if ad.feasible:
        assert 0.5 * tt * tt <= ad.V_target * (1 + 1e-9)
    else:                                                    # only the k1 T cap can make it so
        assert ad.k1 == pytest.approx(c.k1T_max / T)


def test_k1_is_the_smallest_on_the_design_grid_that_meets_the_goal():
    g = gain.carry_s(0.02, T20)
    goal, th, n, b = 0.0316, -0.0535, 6, 1.57 * g
    k1 = gain.k1_discrete_lag(goal, th, n, T20, g, b, 1.0, 18.0)
    assert abs(gain.theta_after(k1, th, n, T20, g, b)) <= goal
    assert abs(gain.theta_after(k1 - 1e-3, th, n, T20, g, b)) > goal
