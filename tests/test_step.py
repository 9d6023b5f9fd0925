"""The step as a whole: modes, zero-command modes, goal changes, purity, and the plant model."""

import math

import pytest

from firmware_py import Event, Inputs, Mode, Params, initial_state, step
from firmware_py.core.geometry import Pose
from firmware_py.core.step import Target
from plant_sim import Plant, PlantParams
from plant_sim.world import Obstacle, Wall, World

P = Params()
NO_ECHO = tuple([P.robot.beam_max_range_m] * len(P.robot.sensor_poses))


def run(state, n, ticks=(0, 0), **kw):
    res = None
    for _ in range(n):
        res = step(P, state, Inputs(ticks[0], ticks[1], NO_ECHO, **kw), 0.01)
        state = res.state
    return res


def test_idle_without_goal_then_attraction_with_one():
    s = initial_state(P)
    r = run(s, 1)
    assert r.telemetry.mode == Mode.IDLE and r.command.left_rad_s == 0.0 == r.command.right_rad_s
    r = step(P, r.state, Inputs(0, 0, NO_ECHO, goal=Target(3.0, 1.0, 0.1)), 0.01)
    assert r.telemetry.mode == Mode.ATTRACTION and r.telemetry.events == Event.NONE
    assert r.command.right_rad_s > r.command.left_rad_s   # target to the left: turn left


def test_fault_gives_safe_stop_and_recovery_is_a_controller_switch():
    s = initial_state(P, target=Target(3.0, 0.5, 0.1))
    r = run(s, 20)
    assert r.telemetry.mode == Mode.ATTRACTION and r.command.left_rad_s > 0
    r = step(P, r.state, Inputs(0, 0, NO_ECHO, fault=True), 0.01)
    assert r.telemetry.mode == Mode.SAFE_STOP and (r.command.left_rad_s, r.command.right_rad_s) == (0.0, 0.0)
    r = step(P, r.state, Inputs(0, 0, NO_ECHO), 0.01)
    assert r.telemetry.mode == Mode.ATTRACTION and r.telemetry.events & Event.CONTROLLER_SWITCH


def test_goal_reached_latches_until_a_new_goal():
    s = initial_state(P, Pose(0.0, 0.0, 0.0), Target(0.05, 0.0, 0.1))
    r = run(s, 3)
    assert r.telemetry.mode == Mode.GOAL_REACHED and r.command.left_rad_s == 0.0
    r = step(P, r.state, Inputs(0, 0, NO_ECHO, goal=Target(2.0, 0.0, 0.1)), 0.01)
    assert r.telemetry.mode == Mode.ATTRACTION and r.command.left_rad_s > 0


def test_step_is_pure_and_deterministic():
    s = initial_state(P, Pose(0.1, 0.2, 0.3), Target(4.0, 3.0, 0.1))
    ranges = tuple(1.2 if i in (1, 2) else P.robot.beam_max_range_m for i in range(len(NO_ECHO)))
    a = step(P, s, Inputs(10, 20, ranges), 0.01)
    b = step(P, s, Inputs(10, 20, ranges), 0.01)
    assert a == b
    assert s == initial_state(P, Pose(0.1, 0.2, 0.3), Target(4.0, 3.0, 0.1))   # input state untouched


def test_plant_encoders_quantise_and_wrap():
    p = Plant(PlantParams(encoder_offset_ticks=2**32 - 5, actuator_tau_s=0.0), World(), 0.0, 0.0, 0.0)
    assert p.encoders() == (2**32 - 5, 2**32 - 5)
    p.command(2 * math.pi, 2 * math.pi)   # one revolution per second
    p.advance(1.0)
    assert p.encoders()[0] in (4096 - 5, 4095 - 5) and p.encoders()[0] == p.encoders()[1]   # wrapped past 0
    assert p.state.x == pytest.approx(2 * math.pi * 0.05)


def test_plant_lag_and_saturation():
    p = Plant(PlantParams(actuator_tau_s=0.05), World(), 0.0, 0.0, 0.0)
    p.command(100.0, 100.0)   # clamped to max_wheel_speed_rad_s
    p.advance(0.05)
    assert p.state.w_left == pytest.approx(12.0 * (1 - math.exp(-1)), rel=1e-9)


def test_ranges_see_obstacles_and_walls_quantised_with_seeded_noise():
    world = World((Obstacle(1.0, 0.0, 0.2),), (Wall(-3.0, -1.0, 3.0, -1.0),))
    p = Plant(PlantParams(), world, 0.0, 0.0, 0.0)
    r = p.ranges()
    assert r[0] == pytest.approx(1.0 - 0.2 - 0.2, abs=1e-3)            # beam 0 ahead, mounted at the rim
    assert r[12] == pytest.approx(1.0 - 0.2, abs=1e-3)                 # beam 12 points at -90 deg: the wall
    assert all(abs(x * 1000 - round(x * 1000)) < 1e-6 for x in r)      # 1 mm resolution
    noisy = [Plant(PlantParams(range_noise_std_m=0.01, noise_seed=s), world, 0, 0, 0).ranges() for s in (1, 1, 2)]
    assert noisy[0] == noisy[1] and noisy[0] != noisy[2]


def test_collision_detection():
    p = Plant(PlantParams(), World((Obstacle(0.5, 0.0, 0.2),)), 0.0, 0.0, 0.0)
    assert not p.collided()
    p.command(12.0, 12.0)
    for _ in range(100):
        p.advance(0.01)
    assert p.collided() and p.clearance() < 0
