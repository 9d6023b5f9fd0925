"""The avoidance geometry beyond circles (walls, groups), the terminal margin, the set-point's
predicted rate and the switch records' honesty: each equation as the circular ones are tested."""

import math

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from firmware_py.core import control_law, kinematics
from firmware_py.core.avoidance import limit_cycle, obstacles, shapes
from firmware_py.core.avoidance.shapes import Shape, from_segment
from firmware_py.core.geometry import Circle, Pose, wrap_angle
from firmware_py.core.odometry import integrate_arc
from firmware_py.params import ControllerParams, RobotGeometry

ROBOT = RobotGeometry()
C = ControllerParams()
WALL = from_segment(-1.0, 0.0, 1.0, 0.0)


# -- shapes ----------------------------------------------------------------------------------

def test_closest_point_on_a_segment_and_which_region():
    assert shapes.closest(WALL.vertices, 0.3, 0.5) == pytest.approx((0.3, 0.0, 1.0, 0.0, False))   # edge
    assert shapes.closest(WALL.vertices, 1.4, 0.3)[:4] == pytest.approx((1.0, 0.0, 0.0, 0.0))      # vertex
    assert shapes.distance(WALL.vertices, -1.3, -0.4) == pytest.approx(0.5)


def test_polygon_inside_and_distance():
    sq = shapes.convex_hull([(0, 0), (1, 0), (1, 1), (0, 1), (0.5, 0.5)])
    assert len(sq) == 4
    assert shapes.closest(sq, 0.5, 0.4)[4] is True and shapes.distance(sq, 0.5, 0.4) == 0.0
    assert shapes.distance(sq, 2.0, 0.5) == pytest.approx(1.0)
    assert shapes.distance(sq, 2.0, 2.0) == pytest.approx(math.sqrt(2.0))


def test_path_and_skeleton_distances():
    # a path crossing the wall: distance 0, where it crosses
    d, s = shapes.path_distance(0.0, -1.0, 0.0, 1.0, WALL.vertices)
    assert d == pytest.approx(0.0) and s == pytest.approx(0.5)
    # a path parallel to it, 0.4 above
    d, _ = shapes.path_distance(-3.0, 0.4, 3.0, 0.4, WALL.vertices)
    assert d == pytest.approx(0.4)
    assert shapes.skeleton_distance(WALL.vertices, ((0.0, 0.7),)) == pytest.approx(0.7)
    assert shapes.skeleton_distance(WALL.vertices, from_segment(2.0, -1.0, 2.0, 1.0).vertices) == pytest.approx(1.0)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(-2, 2), st.floats(-2, 2), st.floats(0.05, 0.8)), min_size=2, max_size=5),
       st.floats(0, 2 * math.pi), st.floats(0.0, 1.0))
def test_the_enclosing_shape_contains_every_member(circles, ang, frac):
    """Every point of every member disc is within the group's radius of its hull."""
    g = shapes.enclosing([Shape(((x, y),), r) for x, y, r in circles])
    for x, y, r in circles:
        px, py = x + frac * r * math.cos(ang), y + frac * r * math.sin(ang)
        assert shapes.distance(g.vertices, px, py) <= g.radius_m + 1e-9


# -- the limit cycle of a shape --------------------------------------------------------------

def test_along_a_wall_the_cycle_is_the_parallel_line_and_omega_r_is_zero():
    rc = 0.5
    for a in (1, -1):
        # on the cycle above the wall, heading along it in the direction a turns
        heading = 0.0 if a == 1 else math.pi
        th_d, tt, w_per_v = limit_cycle.setpoint(Pose(0.2, rc, heading), WALL, rc, a)
        assert tt == pytest.approx(0.0, abs=1e-12) and w_per_v == pytest.approx(0.0, abs=1e-12)
    # inside the cycle the field points away from the wall, outside towards it
    assert math.sin(limit_cycle.setpoint(Pose(0.0, 0.2, 0.0), WALL, rc, 1)[0]) > 0
    assert math.sin(limit_cycle.setpoint(Pose(0.0, 0.9, 0.0), WALL, rc, 1)[0]) < 0


def test_round_a_wall_end_the_cycle_is_the_circle_about_the_end():
    rc = 0.5
    end = Circle(1.0, 0.0, 0.0)
    for p in (Pose(1.3, 0.2, 0.4), Pose(1.6, -0.3, 2.0)):
        assert limit_cycle.setpoint(p, WALL, rc, 1) == pytest.approx(limit_cycle.setpoint(p, end, rc, 1))


@pytest.mark.parametrize("a", [1, -1])
@pytest.mark.parametrize("pose", [Pose(0.3, 0.6, 0.4), Pose(-0.5, -0.3, 2.5), Pose(1.3, 0.4, -1.0),
                                  Pose(-1.6, 0.2, 1.0)])
def test_shape_omega_r_matches_finite_difference(a, pose):
    rc, v, h = 0.55, 0.35, 1e-7
    th0, _, w_per_v = limit_cycle.setpoint(pose, WALL, rc, a)
    moved = Pose(pose.x + v * h * math.cos(pose.theta), pose.y + v * h * math.sin(pose.theta), pose.theta)
    th1, _, _ = limit_cycle.setpoint(moved, WALL, rc, a)
    assert v * w_per_v == pytest.approx(wrap_angle(th1 - th0) / h, rel=1e-4, abs=1e-6)


@settings(max_examples=300, deadline=None)
@given(x=st.floats(-2.5, 2.5), y=st.floats(-1.5, 1.5), th=st.floats(-math.pi, math.pi), a=st.sampled_from([1, -1]),
       k1=st.floats(0.2, 20.0), T=st.sampled_from([0.005, 0.01, 0.05, 0.1]))
def test_with_the_predicted_rate_theta_tilde_decays_exactly_by_1_minus_k1T(x, y, th, a, k1, T):
    """The sampled-data fix: with omega_r = (theta_d(p_k+1) - theta_d(p_k)) / T the held command gives
    theta_tilde_{k+1} = (1 - k1 T) theta_tilde_k, up to the one-step prediction of p_k+1 (second order)."""
    assume(k1 * T < 0.9 and shapes.distance(WALL.vertices, x, y) > 0.25)
    rc = 0.55
    p = Pose(x, y, th)
    th_d, tt, w_per_v = limit_cycle.setpoint(p, WALL, rc, a)
    v = control_law.velocity_bounded(tt, 3.0, C)
    w0 = v * w_per_v + k1 * tt
    nxt = integrate_arc(p, v * T, w0 * T)
    w_r = wrap_angle(limit_cycle.setpoint(nxt, WALL, rc, a)[0] - th_d) / T
    w = w_r + k1 * tt
    _, tt1, _ = limit_cycle.setpoint(integrate_arc(p, v * T, w * T), WALL, rc, a)
    assert abs(tt1 - (1.0 - k1 * T) * tt) <= 0.02 * abs(tt) + 1e-4


def test_hindering_and_intruding_for_a_wall():
    rcl = limit_cycle.r_cl(WALL, 0.2, 0.15)
    assert rcl == pytest.approx(0.35)
    assert limit_cycle.hinders(Pose(0.0, -2.0, 0.0), 0.3, 2.0, WALL, rcl)
    assert not limit_cycle.hinders(Pose(-3.0, 1.0, 0.0), 3.0, 1.0, WALL, rcl)        # passes 1 m above
    assert not limit_cycle.hinders(Pose(0.0, 0.5, 0.0), 0.0, 3.0, WALL, rcl)         # behind the robot
    assert limit_cycle.intrudes(Pose(0.0, 0.3, -1.0), WALL, rcl)
    assert not limit_cycle.intrudes(Pose(0.0, 0.3, 1.0), WALL, rcl)                  # heading away


def test_direction_for_a_wall_goes_round_its_nearer_end():
    # the wall crosses the path mostly on its left: round its right end, wall on the robot's left:
    # counter-clockwise (a = -1), as the side rule does for a circle left of the line
    wall = from_segment(-1.5, 1.0, 0.5, 1.0)
    assert limit_cycle.direction_from_extent(Pose(0.0, 0.0, math.pi / 2), 0.0, 3.0, wall.vertices, 0.35) == -1
    wall = from_segment(-0.5, 1.0, 1.5, 1.0)
    assert limit_cycle.direction_from_extent(Pose(0.0, 0.0, math.pi / 2), 0.0, 3.0, wall.vertices, 0.35) == 1


# -- obstacles: groups and terminal margins ---------------------------------------------------

class _T:
    def __init__(self, i, shape):
        self.id, self.shape = i, shape


def test_overlapping_r_cl_circles_form_a_group_offered_while_the_robot_is_outside():
    tracks = [_T(0, Circle(0.0, 0.0, 0.3)), _T(1, Circle(0.8, 0.0, 0.3)), _T(2, Circle(5.0, 0.0, 0.3))]
    obs = obstacles.build(tracks, 0.2, 0.15, 0.03, 0.02, (10.0, 0.0))
    groups = [o for o in obs if len(o.members) > 1]
    assert len(groups) == 1 and groups[0].members == (0, 1) and groups[0].id == obstacles.GROUP_ID_BASE
    assert [o.group for o in obs if len(o.members) == 1] == [groups[0].id, groups[0].id, -1]
    g = groups[0]
    assert obstacles.usable(g, -2.0, 0.0, (10.0, 0.0), 0.2)
    # in the pocket between them (inside the hull), the members are offered instead
    pocket = obstacles.build([_T(0, Circle(0.0, 0.0, 0.3)), _T(1, Circle(1.1, 0.0, 0.3)), _T(2, Circle(0.55, 0.75, 0.3))],
                             0.2, 0.15, 0.03, 0.02, (10.0, 0.0))
    pg = [o for o in pocket if len(o.members) > 1][0]
    assert not obstacles.usable(pg, 0.55, 0.2, (10.0, 0.0), 0.2)


def test_a_target_inside_r_cl_shrinks_that_obstacles_margin_but_keeps_physical_clearance():
    o = Circle(0.0, 0.0, 0.3)
    eps, term = obstacles.margin_for(o, (0.0, 0.58), 0.2, 0.15, 0.03, 0.02)   # target 0.08 m from R_o + R_r
    assert term and eps == pytest.approx(0.08 - 0.015)
    eps, term = obstacles.margin_for(o, (0.0, 0.52), 0.2, 0.15, 0.03, 0.02)   # 0.02 m: at the floor
    assert term and eps == pytest.approx(0.02 + 0.03)   # attractive cycle R_cl - xi keeps 0.02 m
    assert obstacles.margin_for(o, (0.0, 2.0), 0.2, 0.15, 0.03, 0.02) == (0.15, False)



def test_a_narrow_passage_shrinks_both_margins_to_half_the_gap_less_r_r():
    """gap 0.6 m < 2 (R_r + eps) = 0.7 m: eps = 0.6 / 2 - 0.2 = 0.1 on both, R_cl regions just touch."""
    tracks = [_T(0, Circle(0.0, 1.0, 0.3)), _T(1, Circle(0.0, -0.2, 0.3))]    # edges 0.6 m apart
    a, b = obstacles.build(tracks, 0.2, 0.15, 0.03, 0.02, (10.0, 0.0))
    assert a.epsilon_m == pytest.approx(0.1) and b.epsilon_m == pytest.approx(0.1)
    assert a.r_cl + b.r_cl == pytest.approx(1.2)          # the centres' distance: no overlap
    assert a.group == b.group == -1
    # a gap too narrow to keep terminal_clearance + xi on both sides: closed, a group
    closed = obstacles.build([_T(0, Circle(0.0, 0.9, 0.3)), _T(1, Circle(0.0, -0.2, 0.3))],
                             0.2, 0.15, 0.03, 0.02, (10.0, 0.0))
    assert len(closed) == 3 and closed[2].members == (0, 1)


def test_a_wall_beside_a_circle_is_not_a_group_member_but_its_piece_joins_the_hull():
    w = from_segment(-3.0, 0.0, 3.0, 0.0)
    tracks = [_T(0, w), _T(1, Circle(0.0, 0.45, 0.3)), _T(2, Circle(0.5, 0.95, 0.3))]
    obs = obstacles.build(tracks, 0.2, 0.15, 0.03, 0.02, (10.0, 5.0))
    groups = [o for o in obs if len(o.members) > 1]
    assert len(groups) == 1 and groups[0].members == (1, 2)
    assert obs[0].group == -1                  # the wall stays an obstacle of its own
    g = groups[0].shape
    def dist(x, y):
        return shapes.distance(g.vertices, x, y) - g.radius_m
    assert dist(0.0, 0.0) <= 1e-9              # the wall's piece beside circle 1 is inside the hull
    assert dist(-2.5, 0.0) > 1.0               # but not the whole wall


def test_point_speed_cap_slows_towards_a_hit_ahead_and_ignores_one_behind():
    rr, eps, v = 0.2, 0.15, 0.4
    cap = control_law.point_speed_cap(0.0, 0.0, 0.0, [(rr + 0.05, 0.0)], rr, eps, v)
    assert cap == pytest.approx(v * 0.05 / eps)        # dc/dt >= -v_max c / eps, head on
    side = control_law.point_speed_cap(0.0, 0.0, math.pi / 3, [(rr + 0.05, 0.0)], rr, eps, v)
    assert side == pytest.approx(v * 0.05 / (eps * 0.5))
    assert control_law.point_speed_cap(0.0, 0.0, math.pi, [(rr + 0.05, 0.0)], rr, eps, v) == v
    assert control_law.point_speed_cap(0.0, 0.0, 0.0, [(rr + eps + 0.01, 0.0)], rr, eps, v) == v
    # the unseen margin counts the clearance from R_r + unseen: a hit 2 cm off stops the robot
    assert control_law.point_speed_cap(0.0, 0.0, 0.0, [(rr + 0.02, 0.0)], rr, eps, v, unseen_m=0.02) == 0.0


def test_line_end_finds_the_ends_of_a_straight_run_of_hits_only():
    run = [(-0.005 * i, 0.0) for i in range(40)]                  # x = -0.195 .. 0, on y = 0
    assert control_law.line_end(0.0, 0.0, run) == pytest.approx((1.0, 0.0), abs=1e-9)
    far = control_law.line_end(-0.195, 0.0, run)
    assert far == pytest.approx((-1.0, 0.0), abs=1e-9)
    assert control_law.line_end(-0.1, 0.0, run) is None             # an interior hit
    assert control_law.line_end(0.0, 0.0, run[:2]) is None          # two neighbours' 5 mm say nothing
    arc = [(0.04 * math.cos(a / 10), 0.04 * math.sin(a / 10)) for a in range(20)]
    assert control_law.line_end(*arc[0], arc) is None               # a tight curve is no straight run


def test_the_point_speed_cap_counts_a_straight_run_as_going_on_beyond_its_last_hit():
    """Hard world 18308 at 20 Hz: a thin wall's end, met edge-on, 4.2 cm beyond the last hit."""
    rr, eps, v, un, end = 0.2, 0.15, 0.4, 0.02, 0.06
    wall = [(-0.005 * i, 0.0) for i in range(80)]                   # a wall ending (as seen) at x = 0

    def cap(x, y, end_m=0.0):
        return control_law.point_speed_cap(x, y, math.pi / 2, wall, rr, eps, v, un, end_m)
    # beside where the wall would go on: the last hit is out of reach, its extension is touched
    assert cap(0.04, -0.22) > 0.0
    assert cap(0.04, -0.22, end) == 0.0
    # a little farther off: slowed more than by the last hit alone, not stopped
    assert 0.0 < cap(0.06, -0.23, end) < cap(0.06, -0.23)
    # beside the middle of the wall the ends are far, and beyond the extension's reach: no change
    assert cap(-0.2, -0.25, end) == cap(-0.2, -0.25)
    assert cap(0.2, -0.25, end) == cap(0.2, -0.25)

def test_free_cut_ends_a_segment_where_a_ray_saw_through_it():
    # the segment (0, 0) + t (1, 0), t <= 0.06; a ray going up through x = 0.02, free for 1 m
    up = (0.02, -0.5, 0.0, 1.0, 1.0)
    assert control_law.free_cut(0.0, 0.0, 1.0, 0.0, 0.06, [up]) == pytest.approx(0.02)
    # a ray whose free part stops short of the segment (its echo before it) cuts nothing
    assert control_law.free_cut(0.0, 0.0, 1.0, 0.0, 0.06, [(0.02, -0.5, 0.0, 1.0, 0.4)]) == 0.06
    # nor one crossing the line beyond the segment, behind the hit, or running along it
    assert control_law.free_cut(0.0, 0.0, 1.0, 0.0, 0.06, [(0.09, -0.5, 0.0, 1.0, 1.0)]) == 0.06
    assert control_law.free_cut(0.0, 0.0, 1.0, 0.0, 0.06, [(-0.01, -0.5, 0.0, 1.0, 1.0)]) == 0.06
    assert control_law.free_cut(0.0, 0.0, 1.0, 0.0, 0.06, [(0.5, 0.0, -1.0, 0.0, 1.0)]) == 0.06
    # a ray pointing away from the segment (its origin past it) cuts nothing
    assert control_law.free_cut(0.0, 0.0, 1.0, 0.0, 0.06, [(0.02, 0.5, 0.0, 1.0, 1.0)]) == 0.06
    # the nearest crossing counts
    two = [(0.04, -0.5, 0.0, 1.0, 1.0), (0.01, 0.5, 0.0, -1.0, 1.0)]
    assert control_law.free_cut(0.0, 0.0, 1.0, 0.0, 0.06, two) == pytest.approx(0.01)


def test_free_rays_are_the_beams_free_lengths_in_the_world_frame():
    from firmware_py.core.perception import FREE_MARGIN_M, free_rays
    robot = RobotGeometry(sensor_poses=((0.2, 0.0, 0.0), (0.0, 0.2, math.pi / 2), (-0.2, 0.0, math.pi)))
    r_max = robot.beam_max_range_m
    rays = free_rays(Pose(1.0, 2.0, math.pi / 2), (0.5, r_max, float("nan")), robot)
    assert len(rays) == 2                               # NaN says nothing: left out
    x, y, ux, uy, free = rays[0]                        # beam 0 looks along the heading (+y)
    assert (x, y, ux, uy) == pytest.approx((1.0, 2.2, 0.0, 1.0), abs=1e-12)
    assert free == pytest.approx(0.5 - FREE_MARGIN_M)   # the echo less the margin
    assert rays[1][4] == r_max                          # no echo: free to the full range
    assert rays[1][:4] == pytest.approx((0.8, 2.0, -1.0, 0.0), abs=1e-12)


def test_the_straight_runs_continuation_stops_where_both_scans_saw_through_it():
    """Hard world 10031 at 20 Hz: stopped 27 cm from a wall's true end by its assumed continuation
    (the aim straight past it, v capped at 0, nothing to turn the robot), 100 s at one pose."""
    rr, eps, v, un, end = 0.2, 0.15, 0.4, 0.02, 0.06
    wall = [(-0.005 * i, 0.0) for i in range(80)]
    through = (0.01, -0.5, 0.0, 1.0, 1.0)               # a beam crossing the line 1 cm past the end

    def cap(free):
        return control_law.point_speed_cap(0.04, -0.22, math.pi / 2, wall, rr, eps, v, un, end, free)
    assert cap(()) == 0.0
    assert cap(((through,), (through,))) > 0.0          # both scans saw through: the run ends there
    assert cap(((through,),)) == 0.0                    # one scan (a dropout's "no echo"?) is not enough
    assert cap(((through,), ())) == 0.0                 # ... nor one of two
    short = (0.01, -0.5, 0.0, 1.0, 0.3)                 # an echo before the line: no evidence
    assert cap(((short,), (short,))) == 0.0


def test_a_robot_beside_a_wall_end_is_not_held_by_its_assumed_continuation_at_20_hz():
    """Hard world 10031 at 20 Hz: a timeout at 0a28954 (the extension held the robot 100 s)."""
    from hil.loop import controller_params, run_closed_loop
    from hil.worlds import world
    sc = world("hard", 10031)
    r = run_closed_loop(sc, controller_params(sc), 20.0)
    assert r.outcome == "reached"


def test_stall_turn_turns_a_hit_ahead_to_behind_abeam_by_the_shorter_way():
    rr, un, m = 0.2, 0.02, 0.2
    b = math.pi / 6                                             # a hit 30 deg left, at R_r + unseen
    hit = [((rr + un) * math.cos(b), (rr + un) * math.sin(b))]
    turn = control_law.stall_turn(0.0, 0.0, 0.0, hit, rr, un, margin_rad=m)
    assert turn == pytest.approx(-(math.pi / 2 - b + m))       # right, until it is m behind abeam
    # a hit with clearance left does not stop the robot; one behind does not either
    assert control_law.stall_turn(0.0, 0.0, 0.0, [(rr + un + 0.01, 0.0)], rr, un) is None
    assert control_law.stall_turn(0.0, 0.0, 0.0, [(-(rr + un), 0.0)], rr, un) is None
    assert control_law.stall_turn(0.0, 0.0, 0.0, [], rr, un) is None
    # hits on both sides: the turn takes both behind abeam
    both = hit + [(hit[0][0], -hit[0][1])]
    turn = control_law.stall_turn(0.0, 0.0, 0.0, both, rr, un, margin_rad=m)
    assert abs(turn) == pytest.approx(math.pi / 2 + b + m)
    # hits all round: no heading frees the robot
    ring = [((rr + un) * math.cos(a * math.pi / 4), (rr + un) * math.sin(a * math.pi / 4)) for a in range(8)]
    assert control_law.stall_turn(0.0, 0.0, 0.0, ring, rr, un) is None


def test_stall_turn_takes_no_heading_that_other_hits_leave_barely_open():
    """Hard 10033 at 20 Hz: wedged at a gap narrower than the robot, the shorter turn pointed at
    another obstacle 3.5 cm away; the control law undid it tick after tick (a timeout)."""
    rr, eps, v, un = 0.2, 0.15, 0.4, 0.02

    def at(deg, d):
        return (d * math.cos(math.radians(deg)), d * math.sin(math.radians(deg)))
    held = [at(-80.0, rr + un)]                                  # stops the robot (ahead, no clearance)
    small = control_law.stall_turn(0.0, 0.0, 0.0, held, rr, un, epsilon_m=eps, v_max_m_s=v)
    assert small == pytest.approx(math.radians(21.46), abs=1e-3)   # left, 11.5 deg past abeam
    wedged = held + [at(30.0, rr + un + 0.035)]                  # 8.5 deg ahead after that turn
    turn = control_law.stall_turn(0.0, 0.0, 0.0, wedged, rr, un, epsilon_m=eps, v_max_m_s=v)
    assert turn is None or abs(turn) > math.pi / 2                # not the barely open heading
    if turn is not None:
        assert control_law.point_speed_cap(0.0, 0.0, turn, wedged, rr, eps, v, un) >= 0.5 * v
    boxed = wedged + [at(180.0, rr + un + 0.01), at(150.0, rr + un + 0.01), at(-150.0, rr + un + 0.01)]
    assert control_law.stall_turn(0.0, 0.0, 0.0, boxed, rr, un, epsilon_m=eps, v_max_m_s=v) is None


def test_stall_turn_frees_a_robot_held_by_a_straight_runs_continuation():
    rr, eps, v, un, end = 0.2, 0.15, 0.4, 0.02, 0.06
    wall = [(-0.005 * i, 0.0) for i in range(80)]
    x, y, th = 0.04, -0.22, math.pi / 2
    assert control_law.point_speed_cap(x, y, th, wall, rr, eps, v, un, end) == 0.0
    assert control_law.stall_turn(x, y, th, wall, rr, un) is None          # the last hit alone: no stop
    turn = control_law.stall_turn(x, y, th, wall, rr, un, end)
    assert turn is not None
    assert control_law.point_speed_cap(x, y, th + turn, wall, rr, eps, v, un, end) > 0.0


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3)), min_size=1, max_size=12),
       st.floats(-math.pi, math.pi))
def test_after_the_stall_turn_the_point_cap_lets_the_robot_move(pts, theta):
    rr, eps, v, un = 0.2, 0.15, 0.4, 0.02
    assume(all(math.hypot(px, py) > 1e-6 for px, py in pts))
    turn = control_law.stall_turn(0.0, 0.0, theta, pts, rr, un)
    if control_law.point_speed_cap(0.0, 0.0, theta, pts, rr, eps, v, un) > 0.0:
        assert turn is None                                     # nothing stops the robot: no turn
    elif turn is not None:
        assert control_law.point_speed_cap(0.0, 0.0, theta + turn, pts, rr, eps, v, un) > 0.0


def test_a_robot_held_by_hits_its_model_misses_turns_free_at_20_hz():
    """Hard world 12111 at 20 Hz: held at v = 0 beside a wall's end for 100 s without the stall
    turn (the limit cycle's heading had the end's continuation just ahead). Without the stall turn
    the liveness rule (``stall_time_s``, then the escape's free heading) gets it out too, later."""
    import dataclasses

    from hil.loop import controller_params, run_closed_loop
    from hil.worlds import world
    sc = world("hard", 12111)
    p = controller_params(sc)
    on = run_closed_loop(sc, p, 20.0)
    assert on.outcome == "reached"
    off = dataclasses.replace(p, controller=dataclasses.replace(p.controller, stall_turn=False, stall_time_s=0.0,
                                                                free_heading=False))
    r = run_closed_loop(sc, off, 20.0)
    assert r.outcome == "timeout" and r.summary()["path_length_m"] < 3.0
    late = run_closed_loop(sc, dataclasses.replace(p, controller=dataclasses.replace(p.controller, stall_turn=False)),
                           20.0)
    assert late.outcome == "reached" and late.time_s > on.time_s


def test_no_stall_turn_while_a_switch_recovers_nor_one_the_control_law_would_undo():
    """Hard 10067 at 20 Hz: the stall turn during a switch's recovery, undone by the control law
    each tick (the set-point heading into a gap narrower than the robot), left the switch late.
    Not turning then, every set-point-stable switch recovers within t_min + T."""
    from hil.loop import controller_params, run_closed_loop
    from hil.worlds import world
    sc = world("hard", 10067)
    s = run_closed_loop(sc, controller_params(sc), 20.0).summary()
    limit = s["t_min_s"] + 1.0 / 20.0
    # as hil.campaign.stats counts them: V jumped, unsaturated, not superseded, set-point kept, and
    # not so near the run's end that t_min + T had not passed
    stable = [sw for sw in s["switches"] if sw["recovered_in_s"] != 0.0 and not sw["saturated"]
              and not sw["superseded"] and not sw["setpoint_moved"]
              and not (sw["recovered_in_s"] is None and sw["t_s"] + limit > s["time_s"] + 1e-9)]
    assert stable
    late = [sw for sw in stable if sw["recovered_in_s"] is None or sw["recovered_in_s"] > limit + 1e-9]
    assert late == []


# -- the switch records: a set-point that moves after t_s --------------------------------------

def _oracle_run(obstacles_at, n, target=(4.0, 0.0)):
    """Oracle perception, the robot standing still (ticks 0): the obstacle list per tick from a function."""
    import dataclasses

    from firmware_py import Inputs, Params, initial_state, step
    from firmware_py.core.step import Target
    p = Params()
    p = dataclasses.replace(p, controller=dataclasses.replace(p.controller, perception="oracle"))
    s = initial_state(p, Pose(0.0, 0.0, 0.0), Target(target[0], target[1], 0.1))
    out = []
    for k in range(n):
        r = step(p, s, Inputs(0, 0, None, obstacles=obstacles_at(k)), 0.01)
        s = r.state
        out.append(r.telemetry)
    return out


def test_a_switch_whose_obstacle_moves_after_t_s_says_so_and_voids_its_guarantee():
    # attraction for two ticks, then the obstacle is seen: a controller switch at tick 2
    def seen(y_later, at=4):
        return lambda k: () if k < 2 else (Circle(1.0, 0.1 if k < at else y_later, 0.3),)
    still = _oracle_run(seen(0.1), 7)
    assert still[2].events & 1 and still[2].mode.name.startswith("AVOIDANCE")
    assert not any(t.setpoint_moved for t in still)
    # perception revises the circle two ticks after the switch: the set-point direction moves
    moved = _oracle_run(seen(0.4), 7)
    assert not moved[3].setpoint_moved and moved[4].setpoint_moved and moved[4].guarantee_void
    # a revision below the tolerance (0.005 rad of theta_d) is not a move
    tiny = _oracle_run(seen(0.1005), 7)
    assert not any(t.setpoint_moved for t in tiny)


def test_the_switch_table_marks_moved_and_superseded_switches_void():
    from can_db.report import switch_table
    from firmware_py.core.telemetry import Event, Mode, Phase, Telemetry

    def tel(k, V, ev=Event.NONE, moved=False):
        return Telemetry(k, Mode.ATTRACTION, -1, 0, Phase.NONE, math.sqrt(2 * V), V, 1.0, 0.01, ev, False, False,
                         1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, moved)
    rows = [tel(0, 0.01), tel(1, 0.5, Event.CONTROLLER_SWITCH), tel(2, 0.4, moved=True), tel(3, 0.005),
            tel(4, 0.5, Event.CONTROLLER_SWITCH), tel(5, 0.4), tel(6, 0.5, Event.CONTROLLER_SWITCH), tel(7, 0.001)]
    sw = switch_table(rows, 1e-3, 0.01)
    assert [s["setpoint_moved"] for s in sw] == [True, False, False]
    assert [s["superseded"] for s in sw] == [False, True, False]
    assert [s["guarantee_void"] for s in sw] == [True, True, False]


def test_discrete_gain_designs_for_whole_periods_before_t_min_minus_the_lag_margin():
    from firmware_py.core import gain
    assert gain.design_steps(0.375, 0.03, 0.1) == 3      # 10 Hz: lands by 0.3 s, not 0.4 s
    assert gain.design_steps(0.375, 0.03, 0.01) == 34
    assert gain.design_steps(0.05, 0.03, 0.1) == 1       # at least one period


# -- dead ends: the direction reversed ----------------------------------------------------------

def test_reverse_goes_round_a_newly_engaged_obstacle_the_other_way():
    from firmware_py import Params
    from firmware_py.core.selection import Behaviour, select
    from firmware_py.core.telemetry import Mode
    o = obstacles.build([_T(0, Circle(1.5, 0.2, 0.3))], 0.2, 0.15, 0.03, 0.02, (4.0, 0.0))
    pose = Pose(0.0, 0.0, 0.0)
    plain = select(pose, 4.0, 0.0, o, Behaviour(Mode.ATTRACTION), Params())
    rev = select(pose, 4.0, 0.0, o, Behaviour(Mode.ATTRACTION), Params(), reverse=True)
    assert plain.active == rev.active == 0 and plain.a in (-1, 1) and rev.a == -plain.a


def test_a_dead_end_is_left_by_going_round_the_other_way():
    """Hard world 20 (an arena whose top corner is closed by a circle 0.45 m from the wall): the
    side rule leads into the corner, where the robot chattered until the time limit. With dead-end
    detection it turns back after trap_time_s without progress and reaches the target; the
    reversal is a switch like any other (the gain adapts). Route off: the reversal is what a dead
    end falls back on when the route finds no way (test_route.py covers the route). "Without" is
    without both timers: held still in the corner, the robot is at a dead end by ``stall_time_s`` too."""
    from hil.loop import controller_params, run_closed_loop
    from hil.worlds import hard_world
    sc = hard_world(20)
    without = run_closed_loop(sc, controller_params(sc, {"trap_time_s": 0.0, "stall_time_s": 0.0, "route": False}))
    assert without.outcome == "timeout"
    run = run_closed_loop(sc, controller_params(sc, {"route": False}))
    assert run.outcome == "reached" and run.min_clearance_m > 0.0
    from firmware_py.core.selection import AVOIDING
    from firmware_py.core.telemetry import Event
    rec = run.records
    flips = sum(1 for r0, r1 in zip(rec, rec[1:]) if r0.mode in AVOIDING and r1.mode in AVOIDING
                and r0.active_obstacle == r1.active_obstacle and r1.events & Event.CONTROLLER_SWITCH)
    assert flips >= 1


def test_the_kept_continuations_are_the_ones_found_afresh():
    """Continuations keeps each hit's straight-run direction from scan to scan while no neighbour
    of it came or went: at every tick of a room run, each kept value is what a fresh search of the
    same hits gives, bit for bit (a memo, not an approximation)."""
    from hil.loop import controller_params, run_closed_loop
    from hil.worlds import world
    sc = world("hard", 10001)
    checked = [0]

    def observe(ctrl) -> None:
        st = ctrl.state.perception
        conts = st.conts
        if conts is None or not conts._ends:
            return
        fresh = control_law.Continuations(st.near, st.free, conts.end_m)
        for p, e in conts._ends.items():
            assert fresh.end(p) == e, p
            checked[0] += 1
        for p, ln in conts._lens.items():
            u = conts._ends[p]
            if u is not None:
                assert fresh.length(p, u) == ln, p

    run_closed_loop(sc, controller_params(sc), 100.0, 8.0, observe=observe)
    assert checked[0] > 500


def test_turning_on_the_spot_a_neighbour_in_the_heading_does_not_take_the_engagement():
    """Hard 10297 at 20 Hz: between two posts, the robot turning on the spot towards one's set-point
    faced the other, whose intrusion took the engagement and turned it back: 12 s of switches at
    v = 0. Intrusion counts along the heading only while the robot drives (``in_place`` false)."""
    from firmware_py import Params
    from firmware_py.core.selection import Behaviour, select
    from firmware_py.core.telemetry import Mode, Phase
    p = Params()
    c = p.controller
    o = obstacles.build([_T(0, Circle(1.3, 0.0, 0.3)), _T(1, Circle(0.0, 0.45, 0.1))], p.robot.robot_radius_m,
                        c.epsilon_m, c.xi_m, c.terminal_clearance_m, (4.0, 0.0))
    assert len(o) == 2                                  # no group: the robot may pass between them
    pose = Pose(0.0, 0.0, math.pi / 2)                  # facing the small post, inside its R_cl
    prev = select(Pose(0.0, 0.0, 0.0), 4.0, 0.0, o, Behaviour(Mode.ATTRACTION), p)
    assert prev.active == 0 and prev.mode == Mode.AVOIDANCE_ATTRACTIVE and prev.phase == Phase.ATTRACTIVE
    driving = select(pose, 4.0, 0.0, o, prev, p)
    assert driving.active == 1                          # about to hit it: it ranks first
    turning = select(pose, 4.0, 0.0, o, prev, p, in_place=True)
    assert turning.active == 0 and turning.a == prev.a and turning.mode == prev.mode
    # not avoiding yet: an intrusion engages as before, turning or not
    assert select(pose, 4.0, 0.0, o, Behaviour(Mode.ATTRACTION), p, in_place=True).active == 1


def test_near_the_point_attracted_to_only_what_hinders_the_straight_way_there_engages_a_static_obstacle():
    """Box 834 at 20 Hz: 0.18 m from a target with 0.02 m of clearance from an obstacle, the robot
    turning to it swept its heading over a neighbouring group's R_cl, whose cycle turned it away
    again: 75 s of it, to the time limit. Within ``near_aim_m`` of the point it is attracted to, a
    static obstacle the heading intrudes on but that does not hinder the straight way is not
    engaged; a mover still is, and what hinders the way still is."""
    from firmware_py import Params
    from firmware_py.core.avoidance.obstacles import Obstacle
    from firmware_py.core.selection import Behaviour, select
    from firmware_py.core.telemetry import Mode
    p = Params()
    c = p.controller
    post = Circle(0.0, 0.45, 0.1)
    r_cl = post.radius + p.robot.robot_radius_m + c.epsilon_m
    static = (Obstacle(0, post, r_cl, c.epsilon_m, (0,)),)
    mover = (Obstacle(0, post, r_cl, c.epsilon_m, (0,), -1, False, 0.0, -0.3),)
    pose = Pose(0.0, 0.0, math.pi / 2)                  # facing the post, inside its R_cl + xi
    start = Behaviour(Mode.ATTRACTION)
    assert select(pose, 0.4, 0.0, static, start, p).active == 0                   # the intrusion engages it
    assert select(pose, 0.4, 0.0, static, start, p, near_goal=True).mode == Mode.ATTRACTION
    assert select(pose, 0.4, 0.0, mover, start, p, near_goal=True).active == 0    # a person still does
    assert select(pose, 0.0, 1.0, static, start, p, near_goal=True).active == 0   # and one in the way
    from firmware_py.params import ConfigError, params_from_tables
    with pytest.raises(ConfigError, match="near_aim_m"):
        params_from_tables(controller={"near_aim_m": -1.0})
