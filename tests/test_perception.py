"""Perception: beams -> hit points -> circles, with memory; and the oracle mode."""

import math

import pytest

from firmware_py.core.geometry import Circle, Pose
from firmware_py.params import ControllerParams, RobotGeometry
from firmware_py.core.perception import fit_circle, hit_points, initial_circle, oracle_tracks, update_tracks
from plant_sim.world import Obstacle, Wall, World

ROBOT = RobotGeometry()
C = ControllerParams()


def beams(world: World, pose: Pose, robot: RobotGeometry = ROBOT) -> tuple[float, ...]:
    """Noiseless ranges (the plant's ray caster, without quantisation)."""
    c, s = math.cos(pose.theta), math.sin(pose.theta)
    out = []
    for mx, my, yaw in robot.sensor_poses:
        ox, oy = pose.x + c * mx - s * my, pose.y + s * mx + c * my
        a = pose.theta + yaw
        out.append(world.ray(ox, oy, math.cos(a), math.sin(a), robot.beam_max_range_m))
    return tuple(out)


def test_hit_points_lie_on_the_obstacle():
    o = Obstacle(1.5, 0.2, 0.4)
    pose = Pose(0.0, 0.0, 0.3)
    hits = hit_points(pose, beams(World((o,)), pose), ROBOT)
    assert hits
    for _, x, y in hits:
        assert math.hypot(x - o.x, y - o.y) == pytest.approx(o.radius, abs=1e-9)


def test_fit_recovers_exact_circle_from_noiseless_points():
    pts = tuple((2.0 + 0.5 * math.cos(a), -1.0 + 0.5 * math.sin(a)) for a in (2.0, 2.4, 2.9, 3.3, 3.8))
    circ = fit_circle(pts, initial_circle(pts, (0.0, 0.0), C.obstacle_radius_default_m), C)
    assert (circ.x, circ.y, circ.radius) == pytest.approx((2.0, -1.0, 0.5), abs=2e-3)


@pytest.mark.parametrize("obstacle", [Obstacle(2.0, 0.3, 0.3), Obstacle(1.8, -0.6, 0.55), Obstacle(2.2, 1.0, 0.15)])
def test_tracks_converge_to_the_true_circle_as_the_robot_moves(obstacle):
    world = World((obstacle,))
    tracks, nid = (), 0
    for k in range(60):   # drive past it along the x axis
        side = obstacle.y - (obstacle.radius + 0.7) * (1 if obstacle.y > 0 else -1)
        pose = Pose(-0.5 + 0.04 * k, side, 0.0)
        if world.clearance(pose.x, pose.y, ROBOT.robot_radius_m) < 0:
            continue
        tracks, nid = update_tracks(tracks, nid, pose, beams(world, pose), ROBOT, C, k, 0.01)
    assert len(tracks) == 1
    c = tracks[0].circle
    assert math.hypot(c.x - obstacle.x, c.y - obstacle.y) < 0.01
    assert c.radius == pytest.approx(obstacle.radius, abs=0.01)


def test_two_obstacles_give_two_tracks():
    world = World((Obstacle(1.6, 0.9, 0.3), Obstacle(1.6, -0.9, 0.3)))
    tracks, nid = (), 0
    for k in range(40):
        pose = Pose(-0.5 + 0.03 * k, 0.0, 0.0)
        tracks, nid = update_tracks(tracks, nid, pose, beams(world, pose), ROBOT, C, k, 0.01)
    assert len(tracks) == 2
    ys = sorted(t.circle.y for t in tracks)
    assert ys == pytest.approx([-0.9, 0.9], abs=0.02)


def test_memory_forgets_unseen_obstacles_but_keeps_the_active_one():
    world = World((Obstacle(1.5, 0.0, 0.3),))
    pose = Pose(0.0, 0.0, 0.0)
    tracks, nid = update_tracks((), 0, pose, beams(world, pose), ROBOT, C, 0, 0.01)
    assert len(tracks) == 1
    nothing = tuple([ROBOT.beam_max_range_m] * len(ROBOT.sensor_poses))
    mem_ticks = int(C.obstacle_memory_s / 0.01)
    kept, _ = update_tracks(tracks, nid, pose, nothing, ROBOT, C, mem_ticks, 0.01)
    assert len(kept) == 1
    gone, _ = update_tracks(tracks, nid, pose, nothing, ROBOT, C, mem_ticks + 1, 0.01)
    assert gone == ()
    active, _ = update_tracks(tracks, nid, pose, nothing, ROBOT, C, mem_ticks + 1000, 0.01, keep_id=tracks[0].id)
    assert len(active) == 1


def test_radius_is_clamped_to_bounds():
    # points on a nearly straight line (a wall) cannot make a 50 m obstacle
    pts = tuple((2.0, y) for y in (-0.3, -0.1, 0.1, 0.3))
    circ = fit_circle(pts, initial_circle(pts, (0.0, 0.0), C.obstacle_radius_default_m), C)
    assert C.obstacle_radius_min_m <= circ.radius <= C.obstacle_radius_max_m
    assert circ.x > 2.0   # behind the points as seen from the robot


def test_oracle_tracks_are_the_true_circles():
    circles = (Circle(1, 2, 0.3), Circle(-1, 0, 0.5))
    tr = oracle_tracks(circles, 7)
    assert [t.circle for t in tr] == list(circles) and [t.id for t in tr] == [0, 1]


def test_incremental_fit_sums_equal_a_fresh_pass_over_the_kept_points():
    import random
    from firmware_py.core.perception import _add_points, add_sums, point_sums
    rng = random.Random(3)
    pts, cells, sums = (), (), None
    for _ in range(200):
        new = [(1.0 + rng.uniform(-0.5, 0.5), -2.0 + rng.uniform(-0.5, 0.5)) for _ in range(rng.randint(1, 6))]
        pts, cells, added, evicted, _, _ = _add_points(pts, cells, new, 48)
        sums = point_sums(pts, pts[0]) if sums is None else add_sums(add_sums(sums, added, 1.0), evicted, -1.0)
    fresh = point_sums(pts, sums[:2])
    assert len(pts) == 48 and sums[2] == 48
    assert sums == pytest.approx(fresh, rel=1e-9, abs=1e-9)


# -- walls ------------------------------------------------------------------------------------

def test_a_wall_driven_past_becomes_one_segment_track_on_the_wall():
    """Beams along a wall: one track whose segment lies on the wall, not a clamped circle behind it."""
    from plant_sim.world import Wall
    world = World((), (Wall(0.0, 1.0, 4.0, 1.0),))
    tracks, nid = (), 0
    for k in range(60):
        pose = Pose(0.2 + 0.05 * k, 0.2, 0.3 * math.sin(0.2 * k))
        tracks, nid = update_tracks(tracks, nid, pose, beams(world, pose), ROBOT, C, k, 0.01)
    walls = [t for t in tracks if t.segment is not None]
    assert len(tracks) == 1 and len(walls) == 1
    x1, y1, x2, y2 = walls[0].segment
    assert y1 == pytest.approx(1.0, abs=0.01) and y2 == pytest.approx(1.0, abs=0.01)
    assert abs(x2 - x1) > 2.0   # the extent seen, kept as the robot moves along
    for px, py in walls[0].points:
        assert py == pytest.approx(1.0, abs=1e-6)


def test_an_arc_of_a_large_circle_is_not_taken_for_a_wall():
    world = World((Obstacle(2.5, 0.0, 0.6),))
    tracks, nid = (), 0
    for k in range(30):
        pose = Pose(0.0, -0.9 + 0.06 * k, 0.0)
        tracks, nid = update_tracks(tracks, nid, pose, beams(world, pose), ROBOT, C, k, 0.01)
    assert len(tracks) == 1 and tracks[0].segment is None
    assert tracks[0].circle.radius == pytest.approx(0.6, abs=0.02)


def test_a_track_beside_the_robot_is_not_forgotten_when_it_falls_between_the_beams():
    """Hard world 107 at 20 Hz: a wall's end 1 cm from a robot the speed cap had stopped was between
    two beams for the memory time, was forgotten, the cap released and the robot drove into it."""
    world = World((Obstacle(0.45, 0.0, 0.1),))
    pose = Pose(0.0, 0.0, 0.0)
    tracks, nid = update_tracks((), 0, pose, beams(world, pose), ROBOT, C, 0, 0.01)
    assert len(tracks) == 1
    nothing = tuple([ROBOT.beam_max_range_m] * len(ROBOT.sensor_poses))
    mem_ticks = int(C.obstacle_memory_s / 0.01)
    near, _ = update_tracks(tracks, nid, pose, nothing, ROBOT, C, mem_ticks + 1000, 0.01)
    assert [t.id for t in near] == [tracks[0].id]
    away = Pose(-3.0, 0.0, 0.0)     # once the robot is away from it, out of sight is out of memory
    gone, _ = update_tracks(tracks, nid, away, nothing, ROBOT, C, mem_ticks + 1, 0.01)
    assert gone == ()


def test_near_hits_stay_evidence_while_in_reach_after_their_track_lets_them_go():
    from firmware_py.core.perception import NEAR_POINTS_MAX, Track, near_points
    stub_end = (1.0, 0.5)
    old = Track(0, Circle(0.0, 0.0, 0.5), (stub_end, (0.5, 0.0)), 0)
    near, nc = near_points((), (), (old,), 1.0, 0.4, 0.7)
    assert near == (stub_end, (0.5, 0.0))
    # the track now keeps only newer points (its cap let the stub's end go): the hit stays
    newer = Track(0, Circle(0.0, 0.0, 0.45), ((0.45, 0.0), (0.0, 0.45)), 5)
    near, nc = near_points(near, nc, (newer,), 1.0, 0.4, 0.7)
    assert stub_end in near and (0.45, 0.0) in near
    assert near.count(stub_end) == 1                                  # one per 5 mm cell
    assert near_points(near, nc, (newer,), 1.0, 0.4, 0.7) == (near, nc)        # nothing new: the same evidence
    # out of reach (box): dropped
    assert stub_end not in near_points(near, nc, (newer,), 3.0, 0.6, 0.7)[0]
    # bounded: the nearest are kept
    many = Track(1, Circle(0.0, 0.0, 1.0), tuple((0.006 * i, 0.0) for i in range(NEAR_POINTS_MAX + 100)), 0)
    kept = near_points((), (), (many,), 0.0, 0.0, 10.0)[0]
    assert len(kept) == NEAR_POINTS_MAX and max(p[0] for p in kept) < 0.006 * NEAR_POINTS_MAX


def test_a_wall_stub_out_of_a_round_obstacle_is_not_driven_into_at_20_hz():
    """Hard world 12527 at 20 Hz: an interior wall pierces a 0.56 m obstacle and ends 12 cm beyond
    its surface; one track held both, its point cap let the stub's end go as the robot saw more of
    the circle, and the robot drove into the end (-3.5 mm) while the speed cap no longer knew it."""
    from hil.loop import controller_params, run_closed_loop
    from hil.worlds import world
    sc = world("hard", 12527)
    r = run_closed_loop(sc, controller_params(sc), 20.0)
    assert r.outcome != "collision" and r.min_clearance_m > 0.005


def test_a_wall_end_between_two_beams_is_not_driven_into_at_20_hz():
    """Hard world 18308 at 20 Hz (the one collision in 10,000): the robot, creeping under the speed
    cap on the hits, touched a wall's end 4.2 cm beyond the last hit (-1.1 mm) with
    ``unseen_end_m`` = 0; the straight run of hits now counts as going on beyond it."""
    from hil.loop import controller_params, run_closed_loop
    from hil.worlds import world
    sc = world("hard", 18308)
    r = run_closed_loop(sc, controller_params(sc), 20.0)
    assert r.outcome != "collision" and r.min_clearance_m > 0.005


def _round_robot(tracks, pose) -> list:
    return [t.id for t in tracks if t.segment is None
            and math.hypot(t.circle.x - pose.x, t.circle.y - pose.y) < t.circle.radius]


def test_hits_all_round_a_robot_in_a_corner_give_no_circle_round_the_robot():
    """Hard world 69: started in an arena's corner beside three obstacles, every beam's hit one
    cluster (neighbouring beams, wrapping), fitted with a circle of r = 0.72 m centred on the robot.
    Inside its own obstacle the robot turned on the spot until the time limit (135 s)."""
    from hil.worlds import world as hard
    sc = hard("hard", 69)
    pose = Pose(*sc.start)
    tracks, nid = (), 0
    for k in range(40):          # the robot standing still, scan after scan (association and merging)
        tracks, nid = update_tracks(tracks, nid, pose, beams(sc.world, pose), ROBOT, C, k, 0.05)
        assert _round_robot(tracks, pose) == [], k
    assert len(tracks) >= 3
    # a plain corner of two walls seen from inside it
    corner = World((), (Wall(-1.0, 0.0, 3.0, 0.0), Wall(0.0, -1.0, 0.0, 3.0)))
    p = Pose(0.45, 0.4, 2.4)
    tracks, _ = update_tracks((), 0, p, beams(corner, p), ROBOT, C, 0, 0.05)
    assert tracks and _round_robot(tracks, p) == []


def test_a_robot_started_in_a_corner_leaves_it():
    from hil.loop import controller_params, run_closed_loop
    from hil.worlds import world as hard
    sc = hard("hard", 69)
    r = run_closed_loop(sc, controller_params(sc), 20.0)
    assert r.outcome == "reached" and r.min_clearance_m > 0.0


# -- free space refutes a fitted circle (issue 31) -------------------------------------------------

def _scan(world: World, pose: Pose) -> tuple[float, ...]:
    from plant_sim.physics import Plant, PlantParams
    return Plant(PlantParams(), world, pose.x, pose.y, pose.theta).ranges()


def test_a_beam_through_a_circles_interior_is_a_deep_pass_and_one_ending_at_its_surface_or_grazing_is_not():
    from firmware_py.core.perception import _deep_pass
    c = Circle(1.0, 0.0, 0.3)
    assert _deep_pass(c, ((0.0, 0.0, 1.0, 0.0, 2.0),), 0.05)              # straight through
    assert not _deep_pass(c, ((0.0, 0.0, 1.0, 0.0, 0.68),), 0.05)         # ends at the surface
    assert not _deep_pass(c, ((0.0, 0.25, 1.0, 0.0, 2.0),), 0.05)         # within a third of r of the rim
    assert _deep_pass(c, ((0.0, 0.15, 1.0, 0.0, 2.0),), 0.05)
    assert not _deep_pass(c, ((2.0, 0.0, 1.0, 0.0, 2.0),), 0.05)          # behind the mount: not seen
    assert not _deep_pass(Circle(1.0, 0.0, 0.04), ((0.0, 0.0, 1.0, 0.0, 2.0),), 0.05)   # smaller than the depth


def test_a_real_obstacle_is_never_refuted_from_anywhere_round_it_nor_a_fit_half_as_large_again():
    """Free beams end at a real surface: whatever the pose, none passes inside the obstacle's true
    circle, so none deeper than the refutation depth inside a concentric fit up to 1.5 times as large
    (or refute_depth_m larger), which a fit on a short arc may be. Seen edge-on (beams grazing its rim)
    it stays."""
    from firmware_py.core.perception import _deep_pass, free_rays
    import random
    rng = random.Random(31)
    for _ in range(300):
        r = rng.uniform(0.05, 0.8)
        world = World(obstacles=(Obstacle(0.0, 0.0, r),))
        a, dist = rng.uniform(-math.pi, math.pi), rng.uniform(r + ROBOT.robot_radius_m + 0.01, 3.0)
        pose = Pose(dist * math.cos(a), dist * math.sin(a), rng.uniform(-math.pi, math.pi))
        rays = free_rays(pose, _scan(world, pose), ROBOT)
        assert rays
        for grown in (r, 0.999 * max(1.5 * r, r + C.refute_depth_m)):
            assert not _deep_pass(Circle(0.0, 0.0, grown), rays, C.refute_depth_m), (r, grown, pose)


def test_a_few_hit_circle_the_beams_see_through_goes_behind_its_hits_and_one_behind_them_stays():
    """Box 148 at 20 Hz: two hits on a 0.63 m obstacle's surface, 0.5 m apart, held by a circle of the
    default radius centred between them (made from a grazing beam), bulging 0.25 m into free space
    beside the robot; its shape cap held the robot at v = 0 for 50 s. Too few hits to refute it: it
    goes behind them, as seen from where the robot is. A few-hit circle already behind its hits (a
    post seen by one or two beams, the beams beside passing through the prior's radius) stays."""
    from firmware_py.core.perception import Track, _refuted
    hits = ((1.0, -0.25), (1.0, 0.25))
    pose = Pose(0.5, 0.0, 0.0)
    bulging = Track(7, Circle(1.0, 0.0, 0.25), hits, 0)
    through = ((0.5, 0.0, 1.0, 0.0, 0.5),)       # a beam that ended at the surface, through the bulge
    out = _refuted([bulging], (bulging,), through, C, 500, 0.05, pose)
    assert len(out) == 1 and out[0].id == 7 and out[0].points == hits
    assert out[0].circle == Circle(1.25, 0.0, 0.25)          # behind: its centre beyond the hits
    assert out[0].refuted == 0
    behind = out[0]
    assert _refuted([behind], (behind,), ((0.5, 0.3, 1.0, 0.0, 2.0),), C, 501, 0.05, pose)[0] is behind
    assert _refuted([behind], (behind,), ((0.5, 0.1, 1.0, 0.0, 2.0),), C, 501, 0.05, pose)[0].circle == \
        behind.circle                                        # seen through, but already behind: stays
    # renewed by a hit of late, or beyond the speed cap's reach: left as it is
    assert _refuted([bulging], (bulging,), through, C, 10, 0.05, pose)[0].circle == bulging.circle
    assert _refuted([bulging], (bulging,), through, C, 500, 0.05, Pose(-3.0, 0.0, 0.0), 0.35)[0].circle == \
        bulging.circle


def test_a_circle_bulging_into_free_space_is_dropped_after_refute_scans_scans_and_walls_never_are():
    """A track fitted where nothing is (a wall's hits and an obstacle's joined into one circle, box
    275), not renewed for REFUTE_AGE_S: the beams see through it; after ``refute_scans`` scans in a
    row it is gone. A scan that does not see through it resets the count. Walls (a beam along its line
    is no evidence) are kept."""
    import dataclasses
    from firmware_py.core.perception import Track, _refuted
    arc = tuple((1.0 - 0.3 * math.cos(a), 0.3 * math.sin(a)) for a in (-0.6, -0.4, -0.2, 0.2, 0.4, 0.6))
    phantom = Track(7, Circle(1.0, 0.0, 0.3), arc, 0)
    wall = Track(8, Circle(1.0, 0.0, 0.0), ((0.9, 0.0), (1.1, 0.0)), 0, segment=(0.5, 0.0, 1.5, 0.0))
    through = ((0.0, 0.0, 1.0, 0.0, 2.0),)
    beside = ((0.0, 1.0, 1.0, 0.0, 2.0),)
    c2 = dataclasses.replace(C, refute_scans=2)
    first = _refuted([phantom, wall], (phantom, wall), through, c2, 500, 0.01)
    assert [t.id for t in first] == [7, 8] and first[0].refuted == 1 and first[1].refuted == 0
    assert _refuted(list(first), tuple(first), through, c2, 501, 0.01) == [first[1]]            # the second scan: gone
    reset = _refuted(list(first), tuple(first), beside, c2, 501, 0.01)
    assert reset[0].refuted == 0                                                   # not seen through: reset
    assert len(_refuted(list(reset), tuple(reset), through, c2, 502, 0.01)) == 2              # counts again from 1
    # a shape hits renewed within REFUTE_AGE_S, or one fitted to fewer hits (the prior's radius), is not tested
    seen_now = _refuted([phantom], (phantom,), through, c2, 150, 0.01)
    assert seen_now[0].refuted == 0
    few = dataclasses.replace(phantom, points=arc[:5], refuted=1)
    assert _refuted([few], (few,), through, c2, 501, 0.01)[0].refuted == 0
    # nor a suspect of late (it came into free space: possibly a person not yet known to move, whose
    # brake zone the supervisor keeps for SUSPECT_HOLD_S; a person walking off leaves free space
    # where its track was) ...
    suspect = dataclasses.replace(phantom, suspect_tick=480, refuted=1)
    assert _refuted([suspect], (suspect,), through, c2, 501, 0.01)[0].refuted == 0
    # ... but one marked long ago is no suspect now: tested once no hit has renewed it for
    # REFUTE_SUSPECT_AGE_S (a person who stood there and walked off leaves free space for a while;
    # hard 11810: one marked at the run's start was kept for good and held the robot for 122.7 s)
    once = dataclasses.replace(phantom, suspect_tick=3, refuted=1)
    assert _refuted([once], (once,), through, c2, 501, 0.01)[0].refuted == 0        # 5 s: not yet
    assert _refuted([once], (once,), through, c2, 1001, 0.01) == []                 # 10 s: gone
    # nor one out of the speed cap's reach of the robot (it holds nothing): within it, it is
    reach = ROBOT.robot_radius_m + C.epsilon_m
    assert _refuted([phantom], (phantom,), through, c2, 501, 0.01, Pose(0.0, 0.0, 0.0), reach)[0].refuted == 0
    assert _refuted([phantom], (phantom,), through, c2, 501, 0.01, Pose(0.5, 0.0, 0.0), reach)[0].refuted == 1


def test_refutation_settings_are_checked():
    from firmware_py.params import ConfigError, params_from_tables
    with pytest.raises(ConfigError, match="refute_depth_m"):
        params_from_tables(controller={"refute_depth_m": -0.1})
    with pytest.raises(ConfigError, match="refute_scans"):
        params_from_tables(controller={"refute_scans": 0})


def test_a_phantom_where_a_wall_meets_an_obstacle_no_longer_holds_the_robot_in_box_275():
    """Box 275 at 20 Hz: beside the arena's wall a circle of radius 0.34 m was fitted to the wall's
    and a large obstacle's hits, over the only way on; the route's sub-target lay inside it and the
    speed cap held the robot at v = 0 from 18 s to the time limit (81 s still), while the beams saw
    through it. Refuted by free space it is dropped, and the target is reached without contact.
    With the concave split (``controller.concave_split``, off by default; the next test) the circle
    is not even fitted: the wall's and the obstacle's hits made an arc concave towards the robot."""
    import dataclasses
    from hil.loop import controller_params, run_closed_loop
    from hil.worlds import world
    sc = world("box", 275)
    p = controller_params(sc)
    # (the liveness rule and the free heading off too: they route a held robot out, wherever a
    # phantom holds it; this is about the phantom)
    off = dataclasses.replace(p, controller=dataclasses.replace(p.controller, refute_depth_m=0.0, stall_time_s=0.0,
                                                                free_heading=False))
    held = run_closed_loop(sc, off, 20.0)
    assert held.outcome == "timeout" and held.summary()["still_unexplained_s"] > 60.0
    split = dataclasses.replace(off, controller=dataclasses.replace(off.controller, concave_split=True))
    for params in (p, split):
        r = run_closed_loop(sc, params, 20.0)
        assert r.outcome == "reached" and r.min_clearance_m > 0.0
        assert r.summary()["still_unexplained_s"] < 5.0


def test_hits_that_turn_a_circle_concave_towards_the_robot_are_another_surface():
    """A surface a beam meets curves away from the beam. Hard 10940 at 20 Hz: a post's hits and a
    larger obstacle's behind it, 0.5 m apart, fitted as one track whose 8th hit flipped the circle
    to the robot's side (0.7-1.0 m, round the target); its speed cap held the robot at its edge
    for 70 s to the time limit (with the turn latch, which brings the robot there; without it the
    robot went another way). With ``controller.concave_split`` (off by default) hits that would turn
    a track's arc concave towards the robot start their own track, and the run is reached. (Held
    is run without the liveness rule and the free heading, which get the robot out anyway.)"""
    import dataclasses
    from firmware_py.core.perception import _facing, point_sums
    from hil.loop import controller_params, run_closed_loop
    from hil.worlds import load_source
    near_side = [(math.cos(a), math.sin(a)) for a in [math.pi + 0.1 * i for i in range(-4, 5)]]   # 9 hits
    s = point_sums(near_side, near_side[0])
    assert not _facing(Circle(0.0, 0.0, 1.0), s, (-3.0, 0.0))     # seen from outside, the near side
    assert _facing(Circle(0.0, 0.0, 1.0), s, (3.0, 0.0))          # the same arc seen through the circle
    assert not _facing(Circle(0.0, 0.0, 1.0), point_sums(near_side[:7], near_side[0]), (3.0, 0.0))  # too few
    assert not _facing(Circle(0.0, 0.0, 1.0), (), (3.0, 0.0))
    sc = load_source("hard:10940")
    p = controller_params(sc)
    held = run_closed_loop(sc, dataclasses.replace(p, controller=dataclasses.replace(
        p.controller, concave_split=False, turn_latch=True, stall_time_s=0.0, free_heading=False)), 20.0)
    assert held.outcome == "timeout" and held.summary()["still_unexplained_s"] > 60.0
    r = run_closed_loop(sc, dataclasses.replace(p, controller=dataclasses.replace(p.controller, turn_latch=True,
                                                                                  concave_split=True)), 20.0)
    assert r.outcome == "reached" and r.min_clearance_m > 0.0
    assert r.summary()["still_unexplained_s"] < 5.0


def test_a_circle_between_two_posts_once_a_suspect_no_longer_holds_the_robot_in_hard_11810():
    """Hard 11810 at 20 Hz: one track took the hits of two posts 0.7 m apart and its circle sat in
    the gap, over the robot's way; marked a suspect as the run started (its new hits came into free
    space), it was never refuted, and its shape's speed cap held the robot at v = 0 from 9 s to the
    time limit (122.7 s still, turning on the spot between the two). Now it is refuted once no hit
    has renewed it for REFUTE_SUSPECT_AGE_S (10 s): reached, without contact, still for 10.5 s."""
    from hil.loop import controller_params, run_closed_loop
    from hil.worlds import world
    sc = world("hard", 11810)
    r = run_closed_loop(sc, controller_params(sc), 20.0)
    assert r.outcome == "reached" and r.min_clearance_m > 0.0
    assert r.summary()["still_unexplained_s"] < 15.0


def test_no_shape_is_refuted_while_a_mover_is_followed():
    """Beside people free space through a shape is no evidence that nothing was there (a person
    stood there): a phantom beside a robot in an empty room goes, and stays while a mover is followed."""
    import dataclasses
    from firmware_py.core.motion import Motion
    from firmware_py.core.perception import Track, perceive
    c1 = dataclasses.replace(C, refute_scans=1)
    pose = Pose(0.0, 0.0, 0.0)
    empty = _scan(World(), pose)
    arc = tuple((0.6 - 0.3 * math.cos(a), 0.3 * math.sin(a)) for a in (-0.6, -0.4, -0.2, 0.2, 0.4, 0.6))
    phantom = Track(7, Circle(0.6, 0.0, 0.3), arc, 0)
    assert all(t.id != 7 for t in perceive((phantom,), 8, pose, empty, ROBOT, c1, 100, 0.05).tracks)
    mover = Track(9, Circle(3.0, 2.0, 0.25), ((2.75, 2.0),), 99,
                  motion=Motion(3.0, 2.0, 0.5, 0.0, 0.25, (0.0,) * 15, 99, 3.0, 2.0, 90))
    kept = perceive((phantom, mover), 10, pose, empty, ROBOT, c1, 100, 0.05).tracks
    assert any(t.id == 7 for t in kept) and any(t.id == 9 and t.moving for t in kept)
