"""People in the room: movers in the world, their perception (a velocity per mover), the limit cycle
in a mover's frame, the supervisor (passive safety), and what a run reports of them."""

import math
from pathlib import Path

import pytest

from firmware_py.core import motion, supervisor
from firmware_py.core.avoidance import limit_cycle
from firmware_py.core.geometry import Circle, Pose
from firmware_py.core.perception import perceive
from firmware_py.params import ControllerParams, RobotGeometry
from hil.loop import controller_params, run_closed_loop, trace_csv
from hil.worlds import CROSSING_COUNT, crossing_world, crowd_world, hard_world
from plant_sim import ScenarioError, load_scenario
from plant_sim.physics import Plant, PlantParams
from plant_sim.scenario import parse_scenario, scenario_toml
from plant_sim.world import Mover, Obstacle, Wall, World

SCEN = Path(__file__).resolve().parents[1] / "hil" / "scenarios"
ROBOT = RobotGeometry()
C = ControllerParams()


# -- the world ----------------------------------------------------------------------------------

def test_a_mover_at_constant_velocity_and_on_a_walk():
    m = Mover(0.25, 1.0, 2.0, 0.5, -0.25)
    assert m.at(2.0) == pytest.approx((2.0, 1.5, 0.5, -0.25))
    walk = Mover(0.25, waypoints=((0.0, 0.0), (3.0, 0.0), (3.0, 4.0)), speed=1.0)
    assert walk.at(1.5) == pytest.approx((1.5, 0.0, 1.0, 0.0))
    assert walk.at(5.0) == pytest.approx((3.0, 2.0, 0.0, 1.0))
    assert walk.at(100.0) == pytest.approx((3.0, 4.0, 0.0, 0.0))        # it stops at the last point
    loop = Mover(0.25, waypoints=((0.0, 0.0), (3.0, 0.0), (3.0, 4.0)), speed=1.0, loop=True)
    assert loop.at(12.0 + 1.0) == pytest.approx(loop.at(1.0))             # round 3 + 4 + 5 m
    assert loop.at(10.0)[:2] == pytest.approx((3.0 * 0.4, 4.0 * 0.4))       # on the closing leg


def test_the_range_sensors_see_a_mover_where_it_is_at_the_scan():
    world = World(movers=(Mover(0.25, 2.0, -1.0, 0.0, 1.0),))
    plant = Plant(PlantParams(), world, 0.0, 0.0, 0.0)
    assert plant.ranges()[0] == PlantParams().beam_max_range_m             # at t = 0 it is off beam 0
    plant.state.t = 1.0                                                      # ... at t = 1 s in front of it
    assert plant.ranges()[0] == pytest.approx(2.0 - 0.25 - 0.2, abs=1e-3)


def test_a_mover_walking_into_a_robot_at_rest_is_its_contact_with_the_robot_at_rest():
    world = World((Obstacle(-3.0, 0.0, 0.2),), movers=(Mover(0.25, 2.0, 0.0, -0.8, 0.0),))
    plant = Plant(PlantParams(), world, 0.0, 0.0, 0.0)
    for _ in range(400):
        plant.advance(0.01)
        if plant.collided():
            break
    c = plant.contact()
    assert c is not None and c.mover == 0 and c.robot_at_rest and c.mover_speed_m_s == pytest.approx(0.8)
    # first touch found at a sub-step: the discs overlap by at most what 2.5 ms of motion closes
    assert (2.0 - 0.8 * c.t_s) - 0.45 == pytest.approx(0.0, abs=0.8 * 0.0025 + 1e-9)


def test_a_robot_driving_into_a_standing_obstacle_is_not_at_rest_and_names_no_mover():
    plant = Plant(PlantParams(), World((Obstacle(1.0, 0.0, 0.2),)), 0.0, 0.0, 0.0)
    plant.command(6.0, 6.0)
    for _ in range(400):
        plant.advance(0.01)
        if plant.collided():
            break
    c = plant.contact()
    assert c is not None and c.mover is None and not c.robot_at_rest and c.robot_speed_m_s > 0.2


# -- the scenario format ------------------------------------------------------------------------

BASE = {"name": "m", "start": {"x": 0.0, "y": 0.0}, "target": {"x": 5.0, "y": 0.0}}


def _with_mover(**mover):
    return {**BASE, "mover": [mover]}


def test_mover_tables_of_both_forms_parse_and_round_trip():
    sc = parse_scenario({**BASE, "mover": [{"x": 3.0, "y": 1.0, "radius": 0.25, "vx": -0.3, "vy": 0.0},
                                           {"waypoints": [[3.0, 2.0], [3.0, 4.0]], "speed": 0.8, "loop": True,
                                            "radius": 0.2, "x": 3.0, "y": 2.0}]})
    a, b = sc.world.movers
    assert (a.x, a.y, a.vx, a.radius) == (3.0, 1.0, -0.3, 0.25)
    assert b.waypoints == ((3.0, 2.0), (3.0, 4.0)) and b.speed == 0.8 and b.loop
    import tomllib
    again = parse_scenario(tomllib.loads(scenario_toml(sc)))
    assert again.world.movers == sc.world.movers


@pytest.mark.parametrize("mover,fragment", [
    ({"x": 3.0, "y": 1.0, "radius": -0.2}, "mover[0].radius"),
    ({"x": 3.0, "y": 1.0}, "mover[0].radius: missing"),
    ({"x": math.nan, "y": 1.0, "radius": 0.2}, "mover[0].x"),
    ({"x": 3.0, "y": 1.0, "radius": 0.2, "vx": math.inf}, "mover[0].vx"),
    ({"waypoints": [[3.0, 1.0]], "speed": 0.5, "radius": 0.2}, "mover[0].waypoints"),
    ({"waypoints": [[3.0, 1.0], [3.0, 1.0]], "speed": 0.5, "radius": 0.2}, "mover[0].waypoints"),
    ({"waypoints": [[3.0, 1.0], [3.0, "x"]], "speed": 0.5, "radius": 0.2}, "mover[0].waypoints[1]"),
    ({"waypoints": [[3.0, 1.0], [3.0, 4.0]], "radius": 0.2}, "mover[0].speed: missing"),
    ({"waypoints": [[3.0, 1.0], [3.0, 4.0]], "speed": 0.0, "radius": 0.2}, "mover[0].speed"),
    ({"waypoints": [[3.0, 1.0], [3.0, 4.0]], "speed": -1.0, "radius": 0.2}, "mover[0].speed"),
    ({"waypoints": [[3.0, 1.0], [3.0, 4.0]], "speed": 1.0, "radius": 0.2, "vx": 0.1}, "mover[0].vx"),
    ({"waypoints": [[3.0, 1.0], [3.0, 4.0]], "speed": 1.0, "radius": 0.2, "x": 2.0}, "mover[0].x"),
    ({"waypoints": [[3.0, 1.0], [3.0, 4.0]], "speed": 1.0, "radius": 0.2, "loop": "yes"}, "mover[0].loop"),
    ({"x": 3.0, "y": 1.0, "radius": 0.2, "speed": 1.0}, "mover[0].speed"),
    ({"x": 3.0, "y": 1.0, "radius": 0.2, "colour": "red"}, "mover[0].colour: unknown key"),
    ({"x": 0.3, "y": 0.0, "radius": 0.2}, "overlaps the robot's footprint at the start"),
    ({"x": 5.0, "y": 0.3, "radius": 0.2}, "overlaps the robot's footprint at the target"),
])
def test_bad_mover_tables_name_the_key(mover, fragment):
    with pytest.raises(ScenarioError, match=fragment.replace("[", r"\[").replace("]", r"\]")):
        parse_scenario(_with_mover(**mover))


def test_the_closed_loop_cli_exits_2_on_a_bad_mover(tmp_path):
    from hil.closed_loop import main
    bad = tmp_path / "bad.toml"
    bad.write_text((SCEN / "crossing.toml").read_text().replace("speed = 0.4", "speed = -0.4"))
    assert main([str(bad), "--out", str(tmp_path / "o"), "--no-plots"]) == 2


# -- perception ---------------------------------------------------------------------------------

def _ranges(world: World, pose: Pose, t: float) -> tuple[float, ...]:
    plant = Plant(PlantParams(), world, pose.x, pose.y, pose.theta)
    plant.state.t = t
    return plant.ranges()


def _perceive(world: World, poses, period: float = 0.02):
    tracks, nid, hist = (), 0, ()
    from firmware_py.core.perception import free_rays
    for k, pose in enumerate(poses):
        r = _ranges(world, pose, k * period)
        rays = free_rays(pose, r, ROBOT)
        hist = tuple(e for e in hist if e[0] >= k - C.mover_window_s / period) + ((k, pose.theta, rays),)
        p = perceive(tracks, nid, pose, r, ROBOT, C, k, period, history=hist)
        tracks, nid = p.tracks, p.next_id
    return tracks


def test_a_person_crossing_in_front_of_a_standing_robot_becomes_a_mover_with_its_velocity():
    world = World(movers=(Mover(0.25, 1.4, -1.2, 0.0, 0.6),))
    tracks = _perceive(world, [Pose(0.0, 0.0, 0.0)] * 100)      # 2 s of scans at 50 Hz
    movers = [t for t in tracks if t.moving]
    assert len(movers) == 1
    m = movers[0].motion
    assert (m.vx, m.vy) == pytest.approx((0.0, 0.6), abs=0.1)
    true_y = -1.2 + 0.6 * 99 * 0.02
    assert math.hypot(m.x - 1.4, m.y - true_y) < 0.08


def test_standing_obstacles_swept_by_a_turning_robot_never_become_movers():
    """Two obstacles side by side, the beams sweeping across one then the other as the robot turns:
    a circle moving between them fits the hits, free space says nothing moved (hard 22 at 0.95 s)."""
    world = World((Obstacle(1.2, 0.4, 0.11), Obstacle(0.95, -0.05, 0.33), Obstacle(-1.0, 1.0, 0.3)))
    poses = [Pose(0.0, 0.0, 1.2 * k * 0.02) for k in range(250)]
    assert not any(t.moving for t in _perceive(world, poses))


def test_a_standing_obstacle_passed_by_a_driving_robot_never_becomes_a_mover():
    world = World((Obstacle(1.5, 0.6, 0.25), Obstacle(3.0, -0.6, 0.4)))
    poses = [Pose(0.008 * k, 0.0, 0.0) for k in range(400)]
    assert not any(t.moving for t in _perceive(world, poses))


def test_a_line_of_hits_beams_now_see_through_where_it_was_hit_before_is_a_trail_not_a_wall():
    """Hits on the line y = -0.75, one scan at a time, as a person walking along it leaves them: two
    beams of this scan through earlier hits, well beyond the line, say nothing stands there now."""
    from firmware_py.core.perception import _trail
    seg = (0.0, -0.75, 1.0, -0.75)
    pts = tuple((0.1 * i, -0.75) for i in range(11))
    ticks = tuple(range(11))

    def down(x, free):                                        # a beam from (x, 0) straight at the line
        return (x, 0.0, 0.0, -1.0, free)

    assert _trail(seg, pts, ticks, 11, [down(0.5, 2.0), down(0.3, 2.0)])        # free 1.25 m beyond it
    assert not _trail(seg, pts, ticks, 11, [down(0.5, 2.0)])                    # one beam is not enough
    assert not _trail(seg, pts, ticks, 11, [down(0.5, 0.74), down(0.3, 0.74)])  # echoes on the line
    assert not _trail(seg, pts, ticks, 11, [down(0.5, 0.8), down(0.3, 0.8)])    # 5 cm beyond: noise
    assert not _trail(seg, pts, ticks, 11, [down(0.0, 2.0), down(1.0, 2.0)])    # past the line's ends
    # beams along the line (grazing ones) or through gaps no hit was in say nothing
    assert not _trail(seg, pts, ticks, 11, [(-0.5, -0.74, 1.0, -0.01, 3.0), (-0.5, -0.76, 1.0, 0.01, 3.0)])
    assert not _trail(seg, pts, ticks, 11, [down(0.55, 2.0), down(0.35, 2.0)])
    # the hits there are of this scan: the beams beside them prove nothing of them
    now = tuple(11 if i in (3, 5) else k for i, k in enumerate(ticks))
    assert not _trail(seg, pts, now, 11, [down(0.5, 2.0), down(0.3, 2.0)])


def test_two_mover_tracks_one_inside_the_other_merge_only_when_they_move_alike():
    """One person followed twice merges (the older estimate stays), even with fresh estimates 0.5 m/s
    apart; two people passing each other, their circles overlapping, stay two (crowd 396 with the
    trail test's first form: the faster one's estimate was lost)."""
    from firmware_py.core.perception import Track, _merge
    P = motion.initial_P(0.02, 0.2, 0.01)

    def mover(tid, x, vx, since):
        m = motion.Motion(x, 0.0, vx, 0.0, 0.25, P, 10, x, 0.0, since)
        return Track(tid, Circle(x, 0.0, 0.25), ((x - 0.25, 0.0),), 10, motion=m)

    alike = _merge([mover(1, 1.0, 0.6, 5), mover(2, 1.1, 0.7, 3)], C, ())
    assert [t.id for t in alike] == [2]
    fresh = _merge([mover(1, 1.0, 0.2, 5), mover(2, 1.1, 0.75, 3)], C, ())     # crowd 658's pair
    assert [t.id for t in fresh] == [2]
    passing = _merge([mover(1, 1.0, -0.7, 5), mover(2, 1.1, 0.7, 3)], C, ())
    assert sorted(t.id for t in passing) == [1, 2]


def test_a_wall_passed_by_a_driving_robot_stays_a_wall_and_never_moves():
    """The trail test's other side: a real wall is still where it was hit, so it stays a wall."""
    world = World(walls=(Wall(-1.0, -0.75, 4.0, -0.75), Wall(1.0, 0.75, 4.0, 0.75)),
                  obstacles=(Obstacle(2.5, 0.2, 0.2),))
    poses = [Pose(0.02 * k, 0.0, 0.3 * math.sin(0.1 * k)) for k in range(100)]   # 20 Hz, weaving
    tracks = _perceive(world, poses, period=0.05)
    assert not any(t.moving for t in tracks)
    assert sum(t.segment is not None for t in tracks) >= 2


def _follow_flickering(surface_x_m_s: float, seconds: float) -> list[bool]:
    """A mover track followed at 20 Hz whose speed estimate flickers about mover_still_m_s (0.03 and
    0.11 m/s every other scan) while its surface, hit by one beam, moves at ``surface_x_m_s``: is
    it still a mover after each scan?"""
    from firmware_py.core.perception import Track, _follow
    c, T = ControllerParams(), 0.05
    m = motion.Motion(2.0, 0.0, 0.0, 0.0, 0.25, motion.initial_P(0.02, 0.2, 0.01), 0, 2.0, 0.0, 0)
    t = Track(7, Circle(2.0, 0.0, 0.25), ((1.75, 0.0),), 0, ((350, 0),), (), None, (0,), m, 0, (0,))
    moving = []
    for k in range(1, int(seconds / T) + 1):
        m = t.motion
        m = motion.Motion(m.x, m.y, 0.03 if k % 2 else 0.11, 0.0, m.r, m.P, k, m.x0, m.y0, m.since_tick,
                          m.still_tick, m.still_x, m.still_y)
        nt = _follow(t, m, [(0, 1.75 + surface_x_m_s * k * T, 0.0)], k, c, T)
        assert nt is not None
        moving.append(nt.motion is not None)
        if nt.motion is None:
            break
        t = nt
    return moving


def test_a_mover_whose_centre_stays_put_is_static_again_though_its_speed_flickers():
    """Box 68 at 20 Hz: a "mover" fitted to a standing obstacle's edge, its estimate 0.03-0.11 m/s,
    its centre within 4 cm for 60 s, held the robot cornered to the time limit: the speed alone never
    stayed under mover_still_m_s for mover_still_s. Its centre's stay decides now; a person walking
    at 0.1 m/s (10 cm in a second, beyond what 0.05 m/s covers) stays a mover."""
    standing = _follow_flickering(0.0, 3.0)
    assert not standing[-1] and 1.0 <= len(standing) * 0.05 <= 1.3
    walking = _follow_flickering(0.1, 3.0)
    assert all(walking) and len(walking) == 60


def _history(world: World, pose: Pose, ticks: int, period: float):
    """The scans' history (as the step keeps it) of a robot standing at ``pose`` for ``ticks`` scans."""
    from firmware_py.core.perception import free_rays
    hist = ()
    for k in range(ticks):
        rays = free_rays(pose, _ranges(world, pose, k * period), ROBOT)
        hist = tuple(e for e in hist if e[0] >= k - C.mover_window_s / period) + ((k, pose.theta, rays),)
    return hist


def test_a_mover_whose_hits_stand_is_found_standing_and_a_walking_one_is_not():
    """Hard 10801 at 20 Hz: a standing obstacle seen edge-on by one to three beams of the robot at
    rest was a "mover" whose filter kept drifting across the beams at 0.05-0.2 m/s; the robot yielded
    to it for 8.75 s. The hits of the last scans stand: a standing circle explains them as well as
    the motion, and it is static again. A person crossing at 0.2 m/s, estimated as she moves, is not
    found standing; nor is the same drift where the hits are a crossing person's."""
    from firmware_py.core.perception import _standing
    T, n = 0.05, 13
    here = Pose(0.0, 0.0, 0.0)
    post = World((Obstacle(1.8, 0.7, 0.3),))
    tick = n - 1
    drift = motion.Motion(1.8, 0.72, 0.02, -0.15, 0.3, motion.initial_P(0.03, 0.15, 0.05), tick, 1.8, 0.8, 0)
    stood = _standing(drift, tick, T, _history(post, here, n, T), ROBOT.beam_max_range_m)
    assert stood is not None and math.hypot(stood.x - 1.8, stood.y - 0.7) < 0.1
    person = World(movers=(Mover(0.25, 1.5, -0.3 - 0.2 * tick * T, 0.0, 0.2),))
    walking = motion.Motion(1.5, -0.3, 0.0, 0.2, 0.25, motion.initial_P(0.03, 0.15, 0.05), tick, 1.5, -0.42, 0)
    hist = _history(person, here, n, T)
    assert _standing(walking, tick, T, hist, ROBOT.beam_max_range_m) is None
    still_guess = motion.Motion(1.5, -0.3, 0.0, 0.0, 0.25, motion.initial_P(0.03, 0.15, 0.05), tick, 1.5, -0.3, 0)
    assert _standing(still_guess, tick, T, hist, ROBOT.beam_max_range_m) is None
    assert _standing(drift, tick, T, _history(post, here, 2, T), ROBOT.beam_max_range_m) is None  # too short


def test_a_bad_mover_standing_s_is_a_config_error():
    from firmware_py.params import ConfigError, params_from_tables
    for bad in (-0.5, math.nan, math.inf, "1.5"):
        with pytest.raises(ConfigError, match="mover_standing_s"):
            params_from_tables(controller={"mover_standing_s": bad})
    assert params_from_tables(controller={"mover_standing_s": 0.0}).controller.mover_standing_s == 0.0


@pytest.mark.parametrize("standing, held", [(True, False), (False, True)])
def test_hard_10801_no_longer_yields_seconds_to_an_obstacle_that_stands(standing, held):
    run = run_closed_loop(hard_world(10801), controller_params(hard_world(10801),
                                                               {"mover_standing_s": 1.5 if standing else 0.0}), 20.0)
    s = run.summary()
    assert s["outcome"] == "reached"
    assert (s["still_unexplained_s"] > 5.0) == held
    assert (s["liveness"]["held_s"].get("yield", 0.0) > 5.0) == held


def test_the_kalman_update_moves_the_estimate_onto_the_hit_along_its_direction():
    m = motion.Motion(1.0, 0.0, 0.0, 0.0, 0.25, motion.initial_P(0.05, 0.2, 0.01), 0, 1.0, 0.0, 0)
    u = motion.update(m, 0.70, 0.0, 0.01)          # a hit 5 cm nearer than the surface predicted
    assert u is not None and u.x < m.x and u.y == pytest.approx(0.0) and abs(u.x - 0.95) < 0.03
    assert motion.update(m, 0.2, 0.0, 0.01) is None                  # 55 cm off: another surface
    w = motion.widened(m, 0.1, 1.0)
    assert motion.update(w, 0.55, 0.0, 0.01) is not None             # a manoeuvre: taken after widening


def test_a_constant_velocity_fit_recovers_a_motion_from_three_beams_hits():
    """A circle of 0.25 m moving at (0.5, -0.8) m/s, hit by three fixed beams from the origin every
    20 ms for 0.3 s (what the ring sees of a person 2 m away): the fit finds the motion."""
    pts, taus = [], []
    for k in range(16):
        tau = -0.3 + 0.02 * k
        cx, cy = 2.0 + 0.5 * tau, 0.2 - 0.8 * tau
        for yaw in (-0.12, 0.0, 0.12):
            ux, uy = math.cos(yaw), math.sin(yaw)
            b = cx * ux + cy * uy
            disc = b * b - (cx * cx + cy * cy - 0.25 ** 2)
            if disc > 0.0:
                d = b - math.sqrt(disc)
                pts.append((d * ux, d * uy))
                taus.append(tau)
    fit = motion.cv_fit(pts, taus, 1.9, 0.1, 0.25, v0=motion.centroid_velocity(pts, taus))
    assert fit is not None and fit[5] < 2e-3
    assert fit[2:4] == pytest.approx((0.5, -0.8), abs=0.1) and fit[:2] == pytest.approx((2.0, 0.2), abs=0.03)


# -- avoidance in a mover's frame, and the supervisor -------------------------------------------

def test_the_heading_round_a_mover_gives_a_relative_velocity_along_the_cycle():
    for theta_f in (-2.0, 0.3, 1.6):
        theta_d, ok = limit_cycle.moving_heading(theta_f, 0.2, -0.1, 0.4)
        rel = (0.4 * math.cos(theta_d) - 0.2, 0.4 * math.sin(theta_d) + 0.1)
        assert ok and math.atan2(rel[1], rel[0]) == pytest.approx(theta_f, abs=1e-9)
    # the field says "along the mover, faster than it": the robot at 0.4 m/s cannot outrun 1 m/s
    assert not limit_cycle.moving_heading(math.pi, -1.0, 0.0, 0.4)[1]


def _decide(movers, v=0.4, theta_tilde=0.0, prev=supervisor.Decision(), points=(), v_now=0.0):
    return supervisor.decide(0.0, 0.0, 0.0, theta_tilde, v, 1.0, movers, prev, 2.0, 0.05, 0.3, 0.4, 2.0, 0.2,
                             points, lambda x, y: math.inf, 0.6, None, v_now, 0.12)


def test_the_supervisor_goes_on_yields_evades_and_stops():
    assert _decide(((3.0, 3.0, 0.45, 0.0, -0.1, 1),)).state == supervisor.GO            # far off, slow
    # a person about to cross the robot's way just ahead: standing still lets it pass
    assert _decide(((1.2, -1.0, 0.45, 0.0, 0.5, 1),)).state == supervisor.YIELD
    # a person walking at the robot: standing still would not do; it moves out of the way
    d = _decide(((1.6, 0.0, 0.45, -0.5, 0.0, 1),), v=0.0, theta_tilde=0.0)
    assert d.state == supervisor.EVADE
    # a fast one too near to do anything but stop (passive safety: at rest if it comes)
    assert _decide(((0.6, 0.0, 0.45, -1.4, 0.0, 1),), v_now=0.4).state == supervisor.CORNERED
    # a suspect (came into free space, not yet known to move) that near is treated the same
    d = supervisor.decide(0.0, 0.0, 0.0, 0.0, 0.4, 1.0, (), supervisor.Decision(), 2.0, 0.05, 0.3, 0.4, 2.0, 0.2, (),
                          lambda x, y: math.inf, 0.6, None, 0.4, 0.12, ((0.6, 0.0, 0.45, 1.5, 7),))
    assert d.state == supervisor.CORNERED and d.mover == 7


def test_the_brake_zone_is_sized_for_the_speed_commanded_not_only_the_speed_now():
    """At 20 Hz the zone sized for the braking robot's speed shrank under it, the supervisor let it
    go on at 0.4 m/s, and the next tick braked again: a stop-go chatter that met a mover at
    0.07 m/s (crowd:1, crowd:242). A robot almost at rest that is about to be told 0.4 m/s is
    judged at 0.4 m/s."""
    # a suspect 0.20 m clear, assumed at 1 m/s: the zone is 0.17 m at 0.02 m/s, 0.22 m at 0.4 m/s
    slow_now = supervisor.decide(0.0, 0.0, 0.0, 0.0, 0.4, 1.0, (), supervisor.Decision(), 2.0, 0.05, 0.3, 0.4,
                                 2.0, 0.2, (), lambda x, y: math.inf, 0.6, None, 0.02, 0.12,
                                 ((0.65, 0.0, 0.45, 1.0, 7),))
    assert slow_now.state == supervisor.CORNERED and slow_now.mover == 7
    # the same suspect with nothing commanded and the robot at rest: outside the zone
    at_rest = supervisor.decide(0.0, 0.0, 0.0, 0.0, 0.0, 1.0, (), supervisor.Decision(), 2.0, 0.05, 0.3, 0.4,
                                2.0, 0.2, (), lambda x, y: math.inf, 0.6, None, 0.0, 0.12,
                                ((0.65, 0.0, 0.45, 1.0, 7),))
    assert at_rest.state == supervisor.GO


def test_a_way_that_passes_inside_a_mover_s_brake_zone_is_no_way_to_go_on():
    """A command that passes a mover outside the prediction's margin but inside its brake zone leads
    the robot into the zone, where it must stop in the mover's way, and the mover walks into it at
    rest (most contacts of the slow crowd worlds). The prediction keeps the zone's distance."""
    # a person coming down a line 0.19 m clear of the robot's: 0.05 m of margin and 0.1 m of growth
    # let it pass, the zone at 0.4 m/s against 0.3 m/s (0.134 m) and the growth do not
    m = (2.0, 0.64, 0.45, -0.3, 0.0, 1)
    assert supervisor.contact_time(0.0, 0.0, 0.0, 0.0, 0.4, 1.0, m, 4.0, 0.05, 0.3) == math.inf
    d = _decide((m,))
    assert d.state != supervisor.GO and d.ttc_s < 4.0 and d.mover == 1
    # the same person 0.6 m further out: the way is clear, the command stands
    assert _decide(((2.0, 1.24, 0.45, -0.3, 0.0, 1),)).state == supervisor.GO


def _in_zone(m, points=()):
    return supervisor.decide(0.0, 0.0, 0.0, 0.0, 0.4, 1.0, (m,), supervisor.Decision(), 2.0, 0.05, 0.3, 0.4, 2.0,
                             0.2, points, lambda x, y: math.inf, 0.6, None, 0.4, 0.12)


def test_in_a_slower_mover_s_brake_zone_the_robot_backs_away_where_it_can_and_stops_where_it_cannot():
    """Stopped in the zone of a person slower than it who comes on, the robot is walked into at rest
    (the slow crowd worlds' contacts). Moving straight away closes on the person no faster than
    standing would, so it backs away; it stops where it cannot (a wall behind it), where the person
    could close while it stops (the standing zone), for one faster than the robot, and for one who
    walks away."""
    # 0.11 m clear, coming at 0.3 m/s: inside the zone at 0.4 m/s (0.134 m), outside the standing one (0.086 m)
    d = _in_zone((0.56, 0.0, 0.45, -0.3, 0.0, 1))
    assert d.state == supervisor.EVADE and d.reverse and abs(abs(d.heading) - math.pi) < 1e-9 and d.mover == 1
    wall = tuple((-0.3, y / 10) for y in range(-10, 11))
    assert _in_zone((0.56, 0.0, 0.45, -0.3, 0.0, 1), wall).state == supervisor.CORNERED
    assert _in_zone((0.53, 0.0, 0.45, -0.3, 0.0, 1)).state == supervisor.CORNERED     # in the standing zone, driving at it
    assert _in_zone((0.56, 0.0, 0.45, -0.5, 0.0, 1)).state == supervisor.CORNERED     # faster than the robot
    assert _in_zone((0.56, 0.0, 0.45, 0.3, 0.0, 1)).state == supervisor.CORNERED      # walking away: it waits


def test_an_escape_that_leads_away_from_a_near_mover_is_judged_by_what_it_closes():
    """The robot's share of a brake zone is how fast its own travel closes on the mover: an escape
    straight away from a person 0.12 m off is a way out, not a contact at once (crowd 107: every
    escape judged at 0.4 m/s towards the person, so waiting won, and the person walked in)."""
    m = (0.0, 0.57, 0.45, 0.0, -0.1, 1)      # 0.12 m off the robot's left, coming at 0.1 m/s
    assert supervisor._toward(0.0, 0.0, -0.5 * math.pi, 0.4, m) == 0.0
    assert abs(supervisor._toward(0.0, 0.0, 0.5 * math.pi, 0.4, m) - 0.4) < 1e-12
    # a reaction of 0.18 s (20 Hz): at 0.4 m/s towards the person the zone would be 0.14 m, already entered
    d = supervisor.decide(0.0, 0.0, 0.0, 0.0, 0.0, 1.0, (m,), supervisor.Decision(), 2.0, 0.05, 0.3, 0.4, 2.0,
                          0.2, (), lambda x, y: math.inf, 0.6, None, 0.0, 0.18)
    assert d.state == supervisor.EVADE and math.sin(d.heading) < -0.49, d


def test_a_free_run_beside_an_obstacle_the_robot_brushes_may_go_along_it_not_into_it():
    """Crowd 658 (20 Hz): the robot stood 0.04 m above a post, nearer than the run's margin, so every
    way that passed along the post was blocked at once, the only free one led into the person's
    path, and the person walked into the robot at rest. A way may not bring the robot nearer than it
    is; it may go along."""
    post = ((0.0, -0.24), (0.05, -0.245), (-0.05, -0.245))
    none = (lambda x, y: math.inf)
    assert supervisor.free_run(0.0, 0.0, 0.0, 1.0, 0.2, 0.05, post, none) > 0.9           # along it
    assert supervisor.free_run(0.0, 0.0, math.pi, 1.0, 0.2, 0.05, post, none) > 0.9       # along it, back
    assert supervisor.free_run(0.0, 0.0, -0.5 * math.pi, 1.0, 0.2, 0.05, post, none) < 0.01   # into it
    # a way that bends towards it still ends where the gap would shrink
    assert supervisor.free_run(0.0, 0.0, -0.3, 1.0, 0.2, 0.05, post, none) < 0.2
    # from outside the margin nothing changes: the margin holds in full
    far = ((0.0, -0.30),)
    assert supervisor.free_run(0.0, 0.0, 0.0, 1.0, 0.2, 0.05, far, none) == 1.0
    assert supervisor.free_run(0.0, 0.0, -0.5 * math.pi, 1.0, 0.2, 0.05, far, none) == pytest.approx(0.05)
    # a shape the robot already stands nearer than the margin to: the same rule
    wall = (lambda x, y: 0.22 - y)              # a wall along y = 0.22, the robot's centre 0.22 m off it
    assert supervisor.free_run(0.0, 0.0, 0.0, 1.0, 0.2, 0.05, (), wall) >= 0.95
    assert supervisor.free_run(0.0, 0.0, 0.5 * math.pi, 1.0, 0.2, 0.05, (), wall) == 0.0


def test_a_way_out_of_a_margin_already_entered_is_judged_by_what_it_loses_of_the_gap():
    """Inside a mover's margin every path meets the margin at t = 0: with ``keep`` a path is a contact
    only where it loses more than that share of the gap left (or touches)."""
    m = (0.55, 0.0, 0.45, -0.2, 0.0, 1)          # 0.10 m clear, coming at 0.2 m/s; margin 0.15 m
    away = dict(turn_first=True, omega_turn=2.0)
    assert supervisor.contact_time(0.0, 0.0, 0.0, math.pi, -0.4, 1.0, m, 2.0, 0.15, 0.0) == 0.0
    assert supervisor.contact_time(0.0, 0.0, 0.0, 0.0, -0.4, 1.0, m, 2.0, 0.15, 0.0, keep=0.5, **away) == math.inf
    # standing still it walks in: a contact once half the gap is gone (0.05 m at 0.2 m/s: 0.25 s)
    t = supervisor.contact_time(0.0, 0.0, 0.0, 0.0, 0.0, 1.0, m, 2.0, 0.15, 0.0, keep=0.5)
    assert 0.2 <= t <= 0.3 + 1e-9
    # touching already: a contact now, whatever the way
    assert supervisor.contact_time(0.0, 0.0, 0.0, 0.0, -0.4, 1.0, (0.44, 0.0, 0.45, 0.0, 0.0, 1), 2.0, 0.15,
                                   0.0, keep=0.5) == 0.0


def test_inside_a_slower_mover_s_own_brake_gap_a_robot_at_rest_backs_away_and_one_driving_at_it_stops():
    """Crowd 4 (20 Hz): a person at 0.26 m/s came up behind the robot, inside what it could close while
    the robot stopped; the robot stopped there and was walked into at rest. A robot not travelling
    towards a slower person backs away while the gap is more than the person closes while it reacts
    (crowd 144: from 0.03 m the back-away met the person with the robot still braking)."""
    m = (0.53, 0.0, 0.45, -0.3, 0.0, 1)          # 0.08 m clear: the standing zone is 0.086 m at 0.12 s
    at_rest = supervisor.decide(0.0, 0.0, 0.0, 0.0, 0.0, 1.0, (m,), supervisor.Decision(), 2.0, 0.05, 0.3, 0.4,
                                2.0, 0.2, (), lambda x, y: math.inf, 0.6, None, 0.0, 0.12)
    assert at_rest.state == supervisor.EVADE and math.cos(at_rest.heading) < -0.49, at_rest
    assert _in_zone(m).state == supervisor.CORNERED                  # driving at it at 0.4 m/s: stop first
    near = (0.48, 0.0, 0.45, -0.3, 0.0, 1)       # 0.03 m: less than 0.3 m/s x 0.12 s + 0.02 m
    assert supervisor.decide(0.0, 0.0, 0.0, 0.0, 0.0, 1.0, (near,), supervisor.Decision(), 2.0, 0.05, 0.3, 0.4,
                             2.0, 0.2, (), lambda x, y: math.inf, 0.6, None, 0.0, 0.12).state == supervisor.CORNERED


def test_a_suspect_is_where_its_newest_hits_are_when_they_are_nearer_than_its_circle():
    """A person who walked into an older track's place lands hits in front of the circle fitted to
    all of them (crowd 566: the edge 0.16 m further than the person's): the brake zone is measured
    to the newest hits."""
    from firmware_py.core.perception import Track
    from firmware_py.core.step import _suspect_disc
    t = Track(5, Circle(2.0, 0.0, 0.3), ((1.7, 0.0), (1.2, 0.1)), 10, ticks=(4, 10), suspect_tick=10)
    x, y, reach, speed, tid = _suspect_disc(t, Pose(0.0, 0.0, 0.0), 0.2, 1.5)
    assert (x, y, reach, speed, tid) == (1.2, 0.1, 0.2, 1.5, 5)
    # older hits nearer than the circle say nothing of where it is now
    t_old = Track(5, Circle(2.0, 0.0, 0.3), ((1.2, 0.1), (1.7, 0.0)), 10, ticks=(4, 10), suspect_tick=10)
    assert _suspect_disc(t_old, Pose(0.0, 0.0, 0.0), 0.2, 1.5)[:3] == (2.0, 0.0, 0.5)


@pytest.mark.parametrize("seed", [164, 601, 967])
def test_slow_crowd_worlds_whose_person_walked_into_the_stopped_robot_are_now_contact_free(seed):
    """Three of the 89 slow crowd worlds (every person at most 0.3 m/s; 20 Hz) whose run ended with a
    person walking into the robot at rest in its brake zone at the start of 2026-12-24's work: the
    way ahead keeps out of the zone, and in it the robot backs away."""
    sc = crowd_world(seed)
    assert max(m.speed_at(0.0) for m in sc.world.movers) <= 0.3
    run = run_closed_loop(sc, controller_params(sc), 20.0)
    assert run.collision is None, run.collision


@pytest.mark.parametrize("seed", [484, 658])
def test_slow_crowd_worlds_where_the_robot_stood_beside_a_post_or_before_a_person_are_now_untouched(seed):
    """Slow crowd worlds (20 Hz) whose person walked into the robot at rest at the start of
    2026-12-24's second session: held beside a post by a margin it had already entered (658): now
    no one touches the robot and both reach the target. (Crowd 4, stopped inside a slower person's
    own brake gap, was here too; since 9c371f3, a mover whose centre stays put being static again,
    its wanderers meet the robot otherwise and one walks into it at rest: counted in the slow
    worlds' figure of ``docs/movers.md``; the brake-gap rule is tested on its own above.)"""
    sc = crowd_world(seed)
    assert max(m.speed_at(0.0) for m in sc.world.movers) <= 0.3
    run = run_closed_loop(sc, controller_params(sc), 20.0)
    assert run.collision is None, run.collision
    assert run.outcome == "reached", run.outcome


@pytest.mark.parametrize("seed", [125, 171, 305])
def test_a_person_plainly_walking_at_the_robot_is_a_mover_before_free_space_confirms_it(seed):
    """Crowd worlds (20 Hz) where a person walked at the driving robot along its beams: the moving
    circle fitted the hits to 0.000 m and a standing one 0.025-0.031 m, yet no beam had passed
    freely where a hit then was, so the track stayed static until 0.09 m off (171), and the person
    walked into the stopped robot. A motion that plain is taken without that confirmation.
    (With ``near_aim_m`` crowd 171 goes another way and a 0.26 m/s wanderer walks into the robot at
    rest at 72 s, counted in the crowd figure of ``docs/hard_worlds.md``; the perception this test
    is about is run here without it.)"""
    import dataclasses
    sc = crowd_world(seed)
    p = controller_params(sc)
    if seed == 171:
        p = dataclasses.replace(p, controller=dataclasses.replace(p.controller, near_aim_m=0.0))
    run = run_closed_loop(sc, p, 20.0)
    assert run.collision is None, run.collision


@pytest.mark.parametrize("seed", [1, 242, 929, 605])
def test_crowd_worlds_that_met_a_mover_with_the_robot_moving_now_meet_it_at_rest_or_not(seed):
    """Three of the 15 crowd worlds (20 Hz) whose contact came with the robot moving at the issue's
    last measurement: the brake-zone chatter (1, 242), and a person that merged into a standing
    obstacle's track, whose suspect mark a motion test then cleared (929); and the one left after
    (605): a person walking past side-on whose hits were fitted as a wall (``perception._trail``)."""
    sc = crowd_world(seed)
    run = run_closed_loop(sc, controller_params(sc), 20.0)
    assert run.outcome != "collision" or run.collision["robot_at_rest"], run.collision


# -- runs ---------------------------------------------------------------------------------------

def test_the_crossing_runs_are_the_issue_s_and_a_person_walks_round_the_obstacles():
    assert CROSSING_COUNT == 63
    tags = {crossing_world(s).tags[1:3] for s in range(CROSSING_COUNT)}
    assert len(tags) == 9                                  # 3 kinds x 3 speeds (x 7 times)
    for s in (0, 10, 30, 50):
        sc = crossing_world(s)
        m = sc.world.movers[0]
        for k in range(0, 600):
            x, y, _, _ = m.at(0.1 * k)
            assert min(math.hypot(x - o.x, y - o.y) - o.radius for o in sc.world.obstacles) >= m.radius + 0.049


@pytest.mark.parametrize("rate", [100.0])
def test_no_contact_of_the_crossing_runs_finds_the_robot_moving(rate):
    """Passive motion safety on the issue's crossing runs (seeds 0-20: a person across the line at
    0.2, 0.4, 0.8 m/s): whatever the outcome, a contact never comes with the robot moving."""
    for s in range(0, 21):
        sc = crossing_world(s)
        run = run_closed_loop(sc, controller_params(sc), rate)
        if run.outcome == "collision":
            assert run.collision["mover"] == 0 and run.collision["robot_at_rest"], (s, run.collision)
        else:
            assert run.outcome == "reached", (s, run.outcome)


def test_a_run_with_a_mover_traces_it_and_its_summary_reports_the_supervisor(tmp_path):
    sc = load_scenario(SCEN / "crossing.toml")
    run = run_closed_loop(sc, controller_params(sc), 20.0)
    text = trace_csv(run.rows)
    header = text.splitlines()[0].split(",")
    assert header[-2:] == ["mover0_x_m", "mover0_y_m"]
    row = text.splitlines()[50].split(",")
    t = float(row[0])
    assert (float(row[-2]), float(row[-1])) == pytest.approx(sc.world.movers[0].at(t)[:2], abs=1e-6)
    s = run.summary()
    assert s["movers"]["followed_max"] >= 1 and s["mover_gaps"][0]["speed_m_s"] == 0.4
    assert s["mover_gaps"][0]["closest_gap_m"] == pytest.approx(run.min_clearance_m, abs=0.5) or \
        s["mover_gaps"][0]["closest_gap_m"] >= run.min_clearance_m


def test_a_static_world_is_driven_as_before_where_no_mover_is_seen():
    """The motion perception, on in a room of standing obstacles, changes nothing of the paper run."""
    sc = load_scenario(SCEN / "paper.toml")
    on = run_closed_loop(sc, controller_params(sc))
    off = run_closed_loop(sc, controller_params(sc, {"movers": False}))
    assert trace_csv(on.rows) == trace_csv(off.rows) and on.outcome == "reached"
    assert not any(r.n_movers for r in on.records)


def test_the_crowd_family_is_seeded_and_its_people_keep_clear_of_start_obstacles_and_walls():
    for seed in (0, 7, 33):
        sc = crowd_world(seed)
        assert sc == crowd_world(seed) and 1 <= len(sc.world.movers) <= 6
        room = hard_world(seed)
        assert (sc.start, sc.target, sc.world.obstacles, sc.world.walls) == \
            (room.start, room.target, room.world.obstacles, room.world.walls)
        for m in sc.world.movers:
            assert 0.2 <= m.speed <= 1.5 and 0.2 <= m.radius <= 0.3
            x0, y0, _, _ = m.at(0.0)
            assert math.hypot(x0 - sc.start[0], y0 - sc.start[1]) >= m.radius + 0.2 + 0.3
            for k in range(0, 400):
                x, y, _, _ = m.at(0.1 * k)
                assert room.world.clearance(x, y, m.radius) >= 0.02
        if "slow" in sc.tags:
            assert all(m.speed <= 0.3 for m in sc.world.movers)


def test_ctrl_movers_round_trips_through_the_codec():
    from can_db import load_database
    from can_db.codec import Codec, CtrlMovers
    codec = Codec(load_database())
    f = CtrlMovers(2, 3, 1.25, 17, -0.62, 9, 12.3)
    g = codec.decode(codec.encode(f))
    assert (g.supervisor, g.movers, g.mover, g.cornered) == (2, 3, 17, 9)
    assert g.ttc_s == pytest.approx(1.25) and g.closing_m_s == pytest.approx(-0.62) and g.held_s == pytest.approx(12.3)
