"""Dead-end escape by sub-targets (firmware_py/core/route.py): the hit memory, the grid route, the
sub-target, and what the step does with them."""

import dataclasses
import math

from firmware_py.core import route
from firmware_py.core.step import with_parts
from firmware_py.params import ConfigError, Params, params_from_tables
from firmware_py.core.telemetry import Event, Mode
from hil.loop import controller_params, run_closed_loop
from hil.worlds import world

import pytest

CELL = 0.1
_SWITCHES = int(Event.CONTROLLER_SWITCH | Event.OBSTACLE_SWITCH | Event.PHASE_SWITCH)


def _wall(x: float, y0: float, y1: float) -> frozenset:
    """The memory of a straight wall x = const, y0..y1, as range hits would leave it."""
    n = int(round((y1 - y0) / 0.05))
    return route.remember(frozenset(), [(x, y0 + i * 0.05) for i in range(n + 1)], CELL)


def test_remember_adds_only_new_cells_and_keeps_the_object_when_nothing_is_new():
    seen = route.remember(frozenset(), [(0.01, 0.01), (0.02, 0.03), (0.55, -0.2)], CELL)
    assert seen == {(0, 0), (5, -2)}
    assert route.remember(seen, [(0.04, 0.08)], CELL) is seen
    assert route.remember(seen, [(1.0, 1.0)], CELL) == seen | {(10, 10)}


def test_closed_cells_are_the_hits_inflated():
    seen = frozenset({(0, 0)})
    closed = route.closed_cells(seen, 0.3, CELL)
    hit = route.centre((0, 0), CELL)
    for c in closed:
        x, y = route.centre(c, CELL)
        assert math.hypot(x - hit[0], y - hit[1]) <= 0.3 + CELL * math.sqrt(2) / 2 + 1e-9
    assert (3, 0) in closed and (0, -3) in closed and (5, 0) not in closed


def test_the_route_goes_round_the_end_of_a_wall_and_never_through_a_closed_cell():
    seen = _wall(1.0, -1.5, 1.0)                     # a wall across the straight line, open above y = 1
    res = route.plan(seen, (0.0, 0.0), (2.0, 0.0), CELL, 0.4, goal_open_m=0.2)
    assert res is not None
    path, closed = res
    assert path[0] == route.cell_of(0.0, 0.0, CELL) and path[-1] == route.cell_of(2.0, 0.0, CELL)
    assert not any(c in closed for c in path)
    top = max(route.centre(c, CELL)[1] for c in path)
    assert top >= 1.0 + 0.4                          # it climbed past the wall's end with the inflation
    for a, b in zip(path, path[1:]):                 # 8-connected steps
        assert max(abs(a[0] - b[0]), abs(a[1] - b[1])) == 1


def test_no_route_through_a_closed_ring_nor_beyond_the_search_bound():
    ring = route.remember(frozenset(), [(math.cos(t / 40 * 2 * math.pi), math.sin(t / 40 * 2 * math.pi))
                                        for t in range(40)], CELL)
    assert route.plan(ring, (0.0, 0.0), (3.0, 0.0), CELL, 0.3, goal_open_m=0.2) is None
    # the same wall as above, but a search box larger than allowed: no route (the dead-end rule acts alone)
    assert route.plan(_wall(1.0, -1.5, 1.0), (0.0, 0.0), (2.0, 0.0), CELL, 0.4, goal_open_m=0.2,
                      max_cells=100) is None


def test_the_sub_target_is_in_sight_far_enough_along_and_the_target_itself_when_in_sight():
    seen = _wall(1.0, -1.5, 1.0)
    path, closed = route.plan(seen, (0.0, 0.0), (2.0, 0.0), CELL, 0.4, goal_open_m=0.2)
    (x, y), at_end = route.subtarget(path, closed, CELL, lookahead_m=1.5, min_m=0.5)
    assert not at_end
    assert route._line_open(path[0], route.cell_of(x, y, CELL), closed)
    along = path.index(route.cell_of(x, y, CELL))
    assert sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(path[:along], path[1:along + 1])) * CELL >= 0.5
    # nothing in the way: the route's end is in sight, no sub-target needed
    free, closed2 = route.plan(frozenset({(50, 50)}), (0.0, 0.0), (0.8, 0.0), CELL, 0.4, goal_open_m=0.2)
    assert route.subtarget(free, closed2, CELL, lookahead_m=1.0)[1] is True


def _planned(p: Params, st, inputs, period_s: float = 0.01, limit: int = 500):
    """Step until the route plan under way, if one started, is done (a plan is worked off a budget a
    tick: most take one, a large memory several); the result of the tick it was done at."""
    from firmware_py.core.step import step
    r = step(p, st, inputs, period_s)
    n = 1
    while r.state.route.plan is not None and n < limit:
        assert r.telemetry.mode == st.mode or r.telemetry.mode in (Mode.ATTRACTION, Mode.AVOIDANCE_ATTRACTIVE,
                                                                    Mode.AVOIDANCE_REPULSIVE)
        r = step(p, r.state, inputs, period_s)
        n += 1
    assert r.state.route.plan is None, f"the plan was not done in {limit} ticks"
    return r


def _with_route(p: Params, on: bool) -> Params:
    return dataclasses.replace(p, controller=dataclasses.replace(p.controller, route=on))


def test_a_trap_the_reversal_rule_does_not_leave_is_left_by_the_route_and_every_sub_target_is_a_switch():
    # hard world 90 at 20 Hz: with the reversal rule alone it times out; the route round what the hits
    # showed reaches the target (196 was this test's world until the lag-aware gain and the kept
    # near hits changed its path: it is now reached either way)
    sc = world("hard", 90)
    p = controller_params(sc)
    assert run_closed_loop(sc, _with_route(p, False), 20.0).outcome == "timeout"
    aims = []

    def observe(ctrl) -> None:
        aims.append(ctrl.state.route.aim)

    r = run_closed_loop(sc, _with_route(p, True), 20.0, observe=observe)
    assert r.outcome == "reached" and r.min_clearance_m > 0.0
    changed = [i for i in range(1, len(aims)) if aims[i] != aims[i - 1]]
    assert changed, "the route was never used"
    for i in changed:   # a new attraction point is a set-point switch: k1 is adapted for it
        rec = r.records[i]
        assert int(rec.events) & int(Event.CONTROLLER_SWITCH | Event.OBSTACLE_SWITCH | Event.PHASE_SWITCH), rec
    assert r.records[-1].mode == Mode.GOAL_REACHED


def test_the_route_changes_nothing_where_there_is_no_dead_end():
    from plant_sim import load_scenario
    sc = load_scenario("hil/scenarios/paper.toml")
    p = controller_params(sc)
    a, b = run_closed_loop(sc, _with_route(p, False), 100.0), run_closed_loop(sc, _with_route(p, True), 100.0)
    assert a.rows == b.rows


def test_route_settings_are_checked():
    with pytest.raises(ConfigError, match="route_inflate_m"):
        params_from_tables(controller={"route_inflate_m": -0.1})
    with pytest.raises(ConfigError, match="route"):
        params_from_tables(controller={"route": "yes"})


def test_a_new_goal_starts_a_new_memory_and_drops_the_sub_target():
    from firmware_py.core.geometry import Pose
    from firmware_py.core.step import Inputs, Target, initial_state, step
    p = _with_route(Params(), True)
    st = with_parts(initial_state(p, Pose(0.0, 0.0, 0.0), Target(3.0, 0.0, 0.1)),
                    route=dict(seen=frozenset({(10, 0), (10, 1)}), aim=(1.0, 1.0)), odometry=dict(last_ticks=(0, 0)))
    kept = step(p, st, Inputs(0, 0, None), 0.01).state
    assert kept.route.seen == st.route.seen and kept.route.aim == (1.0, 1.0)
    new = step(p, st, Inputs(0, 0, None, goal=Target(0.0, 3.0, 0.1)), 0.01).state
    assert new.route.seen == frozenset() and new.route.aim is None and new.target == Target(0.0, 3.0, 0.1)


def test_a_gap_the_full_inflation_closes_is_searched_again_with_the_narrow_one():
    from firmware_py.core.geometry import Pose
    from firmware_py.core.step import Target, _route_aim
    # a wall x = 1 from y = -3 to 3 with a 0.8 m gap at y = 0 (y in -0.4..0.4), closed at both ends by
    # walls back to x = -1, so the only way is the gap: 0.8 m < 2 * 0.4 m + the cells' slack
    pts = [(1.0, y / 20) for y in range(-60, -8)] + [(1.0, y / 20) for y in range(9, 61)]
    pts += [(x / 20, -3.0) for x in range(-20, 21)] + [(x / 20, 3.0) for x in range(-20, 21)]
    pts += [(-1.0, y / 20) for y in range(-60, 61)]
    seen = route.remember(frozenset(), pts, CELL)
    target = Target(2.5, 0.0, 0.1)
    wide = Params()
    assert wide.controller.route_inflate_m == 0.4 and wide.controller.route_inflate_narrow_m == 0.25
    no_narrow = dataclasses.replace(wide, controller=dataclasses.replace(wide.controller, route_inflate_narrow_m=0.0))
    assert _route_aim(seen, Pose(0.0, 0.0, 0.0), target, no_narrow) == (None, False)
    aim, found = _route_aim(seen, Pose(0.0, 0.0, 0.0), target, wide)
    assert found and aim is not None and aim[0] > 0.0 and abs(aim[1]) < 0.4   # towards the gap


def test_a_gap_both_inflations_close_on_the_grid_is_searched_with_the_robot_radius():
    """A 0.7 m gap (hits 0.35 m either side of its middle) is wide for a 0.4 m robot, but on the 0.1 m
    grid the 0.25 m inflation closes it (a cell is closed within inflation + half a diagonal of a hit's
    cell): a third search with the robot's radius finds it."""
    from firmware_py.core.geometry import Pose
    from firmware_py.core.step import Target, _route_aim
    pts = [(1.0, y / 20) for y in range(-60, -6)] + [(1.0, y / 20) for y in range(7, 61)]
    pts += [(x / 20, -3.0) for x in range(-20, 21)] + [(x / 20, 3.0) for x in range(-20, 21)]
    pts += [(-1.0, y / 20) for y in range(-60, 61)]
    seen = route.remember(frozenset(), pts, CELL)
    p = Params()
    assert route.plan(seen, (0.0, 0.0), (2.5, 0.0), CELL, p.controller.route_inflate_narrow_m, goal_open_m=0.35) is None
    aim, found = _route_aim(seen, Pose(0.0, 0.0, 0.0), Target(2.5, 0.0, 0.1), p)
    assert found and aim is not None and aim[0] > 0.0 and abs(aim[1]) < 0.35   # towards the gap


def _walled_gap(half_m: float) -> frozenset:
    """A wall x = 1 with a gap |y| < half_m, closed at both ends by walls back to x = -1."""
    n = int(round(half_m * 20))
    pts = [(1.0, y / 20) for y in range(-60, -n + 1)] + [(1.0, y / 20) for y in range(n, 61)]
    pts += [(x / 20, -3.0) for x in range(-20, 21)] + [(x / 20, 3.0) for x in range(-20, 21)]
    pts += [(-1.0, y / 20) for y in range(-60, 61)]
    return route.remember(frozenset(), pts, CELL)


def test_a_last_try_searches_at_the_robot_s_radius_less_half_a_cell_and_still_closes_a_narrower_gap():
    """A hit is remembered by its cell and a cell is closed within the inflation plus half a cell's
    diagonal of it, so the try at the robot's radius closes cells up to 0.27 m from a hit's cell:
    box 86 at 20 Hz found no way out of a pocket whose exit, a 0.58 m passage between two posts,
    the robot fits (below). The last try takes that half diagonal off; a gap narrower than the robot
    stays closed in every try."""
    from firmware_py.core.geometry import Pose
    from firmware_py.core.step import Target, _route_aim, _route_tries
    p = Params()
    tries, _ = _route_tries(p)
    assert len(tries) == 4
    assert tries[:3] == (0.4, 0.25, p.robot.robot_radius_m) and tries[3] == pytest.approx(0.2 - 0.05 * math.sqrt(2))
    # a gap narrower than the robot (0.3 m) stays closed in every try
    assert _route_aim(_walled_gap(0.15), Pose(0.0, 0.0, 0.0), Target(2.5, 0.0, 0.1), p) == (None, False)


def test_box_86_leaves_its_pocket_through_the_passage_the_robot_fits():
    """Box 86 (20 Hz) timed out shuttling between two dead ends, every plan from the pocket without a
    route; with the last try it is reached."""
    from hil.worlds import load_source
    sc = load_source("box:86")
    run = run_closed_loop(sc, controller_params(sc), 20.0)
    assert run.outcome == "reached", run.outcome


def test_the_start_is_opened_only_as_far_as_the_robot_is_from_the_hits():
    """A robot stopped 2 cm from two obstacles at the mouth of a gap narrower than itself: the cells
    round it that are nearer the hits than it is stay closed (the whole disc opened the gap's cells),
    those at least as far away are opened, and so is its own cell."""
    ring = [(-0.5 + 0.3 * math.cos(a / 20 * math.pi), 0.3 * math.sin(a / 20 * math.pi)) for a in range(40)]
    ring += [(0.5 + 0.3 * math.cos(a / 20 * math.pi), 0.3 * math.sin(a / 20 * math.pi)) for a in range(40)]
    seen = route.remember(frozenset(), ring, CELL)          # two circles r 0.3, edges 0.4 m apart
    start = (0.0, -0.3)
    closed = route.closed_cells(seen, 0.4, CELL)
    assert route.cell_of(*start, CELL) in closed
    route._open_round_start(closed, seen, start, 0.4, CELL)
    assert route.cell_of(*start, CELL) not in closed
    hits = [route.centre(c, CELL) for c in seen]
    d_robot = min(math.hypot(start[0] - x, start[1] - y) for x, y in hits)
    for c in route.closed_cells(seen, 0.4, CELL) - closed:     # every opened cell
        x, y = route.centre(c, CELL)
        assert c == route.cell_of(*start, CELL) or min(math.hypot(x - hx, y - hy) for hx, hy in hits) >= d_robot
    assert route.cell_of(0.0, 0.0, CELL) in closed             # the gap's middle, nearer both circles
    assert route.cell_of(0.0, -0.5, CELL) not in closed        # behind the robot: farther from them


def test_a_robot_without_progress_in_attraction_is_routed_too():
    """No progress for trap_time_s while attracted (held by the speed cap beside hits its model
    misses: hard 14547 at 20 Hz stood 100 s) is a dead end as when avoiding: the route is asked."""
    from firmware_py.core.geometry import Pose
    from firmware_py.core.step import Inputs, Target, initial_state, step
    p = _with_route(Params(), True)
    st = with_parts(initial_state(p, Pose(0.0, 0.0, 0.0), Target(3.0, 0.0, 0.1)),
                    route=dict(seen=_wall(1.0, -1.0, 1.0)), odometry=dict(last_ticks=(0, 0)), mode=Mode.ATTRACTION,
                    tick=2000, progress=dict(window_tick=0, best_m=2.0))
    r = _planned(p, st, Inputs(0, 0, None))
    assert r.telemetry.mode == Mode.ATTRACTION and r.state.route.aim is not None
    assert abs(r.state.route.aim[1]) > 0.5                      # round the wall's end, not through it
    assert int(r.telemetry.events) & int(Event.CONTROLLER_SWITCH)
    # progress within trap_time_s: nothing asked
    recent = with_parts(st, progress=dict(window_tick=1990))
    assert step(p, recent, Inputs(0, 0, None), 0.01).state.route.aim is None
    # without the route, attraction has no direction to reverse: nothing changes
    off = step(_with_route(p, False), st, Inputs(0, 0, None), 0.01)
    assert off.state.route.aim is None and not int(off.telemetry.events) & int(Event.CONTROLLER_SWITCH)


# -- the escape turn: a dead end that held the robot in place ------------------------------------

def _held_in_a_dead_end(p: Params, heading: float):
    """A robot at the origin that has not moved for trap_time_s, target behind a wall: the dead end
    fires on the next tick and the route gives a sub-target round the wall's end."""
    from firmware_py.core.geometry import Pose
    from firmware_py.core.step import Target, initial_state
    return with_parts(initial_state(p, Pose(0.0, 0.0, heading), Target(3.0, 0.0, 0.1)),
                      route=dict(seen=_wall(1.0, -1.0, 1.0)), odometry=dict(last_ticks=(0, 0)),
                      mode=Mode.AVOIDANCE_REPULSIVE, tick=2000,
                      progress=dict(window_tick=0, best_m=2.0, window_xy=(0.05, 0.0)))


def _escape(p: Params, on: bool) -> Params:
    return dataclasses.replace(p, controller=dataclasses.replace(p.controller, escape_turn=on))


def test_a_dead_end_that_held_the_robot_in_place_turns_it_towards_the_sub_target_at_v_0():
    """Held in place (a room's corner: the cycles of two walls lead into each other, hard 12878 at
    20 Hz), the sub-target alone left the robot facing the walls: it first turns on the spot to the
    sub-target (attraction to it at v = 0, a set-point switch), and selects again once facing it."""
    from firmware_py.core.attraction import theta_tilde_attraction
    from firmware_py.core.geometry import Pose
    from firmware_py.core.step import Inputs, step
    p = _with_route(Params(), True)
    st = _held_in_a_dead_end(p, math.pi)                  # facing away from the way out
    r = _planned(p, st, Inputs(0, 0, None))
    aim = r.state.route.aim
    assert aim is not None and r.state.route.escape
    assert r.telemetry.mode == Mode.ATTRACTION and r.telemetry.v_m_s == 0.0
    assert int(r.telemetry.events) & int(Event.CONTROLLER_SWITCH)
    tt = theta_tilde_attraction(Pose(0.0, 0.0, math.pi), *aim)
    assert abs(tt) > p.controller.escape_align_rad
    assert r.telemetry.omega_rad_s != 0.0 and math.copysign(1.0, r.telemetry.omega_rad_s) == math.copysign(1.0, tt)
    # still turning: v stays 0, no new switch
    r2 = step(p, r.state, Inputs(0, 0, None), 0.01)
    assert r2.state.route.escape and r2.telemetry.v_m_s == 0.0 and not int(r2.telemetry.events) & _SWITCHES
    # facing the sub-target: it drives there, still attracted to it alone
    facing = math.atan2(aim[1], aim[0])
    r3 = step(p, with_parts(r2.state, odometry=dict(pose=Pose(0.0, 0.0, facing))), Inputs(0, 0, None), 0.01)
    assert r3.state.route.escape and r3.telemetry.mode == Mode.ATTRACTION and r3.telemetry.v_m_s > 0.0
    # the sub-target reached: the escape ends (the selection runs again)
    there = step(p, with_parts(r3.state, odometry=dict(pose=Pose(aim[0], aim[1], facing))), Inputs(0, 0, None), 0.01)
    assert not there.state.route.escape


def test_no_escape_where_the_robot_moved_or_it_is_off_and_facing_the_sub_target_it_drives_at_once():
    from firmware_py.core.step import Inputs, step
    p = _with_route(Params(), True)
    st = _held_in_a_dead_end(p, math.pi)
    # moved since the window began, and not still now (the liveness rule's anchor is recent)
    moved = with_parts(st, progress=dict(window_xy=(0.0, -p.controller.stuck_radius_m - 0.05), still_tick=1990))
    r = _planned(p, moved, Inputs(0, 0, None))
    assert r.state.route.aim is not None and not r.state.route.escape          # routed, not turned
    off = _planned(_escape(p, False), st, Inputs(0, 0, None))
    assert off.state.route.aim is not None and not off.state.route.escape
    aim = _planned(p, st, Inputs(0, 0, None)).state.route.aim
    assert aim is not None
    facing = _planned(p, _held_in_a_dead_end(p, math.atan2(aim[1], aim[0])), Inputs(0, 0, None))
    assert facing.state.route.aim == aim and facing.state.route.escape and facing.telemetry.v_m_s > 0.0


def test_a_robot_held_in_a_rooms_corner_gets_out_at_20_hz():
    """Hard 12878 at 20 Hz: in the arena's corner the bottom wall's cycle led into the left wall's
    and back, at v = 0, for 90 s; the route's sub-target alone changed nothing. With the escape turn
    it is reached, without contact, and every set-point-stable switch recovers within t_min + T.
    The turn latch (`controller.turn_latch`, off by default; selection.select: the two walls'
    intrusions no longer take the engagement from each other while the robot turns on the spot)
    frees it without the escape."""
    sc = world("hard", 12878)
    p = controller_params(sc)
    # (the unreached sub-target's escape, route_tried_m, frees it too, a dead end later: off here)
    bare = dataclasses.replace(p, controller=dataclasses.replace(p.controller, escape_turn=False, route_tried_m=0.0,
                                                                 turn_latch=False))
    assert run_closed_loop(sc, bare, 20.0).outcome == "timeout"
    for on in (dict(turn_latch=False), dict(escape_turn=False, route_tried_m=0.0, turn_latch=True)):
        r = run_closed_loop(sc, dataclasses.replace(p, controller=dataclasses.replace(p.controller, **on)), 20.0)
        assert r.outcome == "reached" and r.min_clearance_m > 0.0, on
        _every_stable_switch_in_time(r.summary(), 20.0)


def _every_stable_switch_in_time(s: dict, rate_hz: float) -> None:
    """Every unsaturated, not superseded, set-point-stable switch back under its bound within t_min + T."""
    limit = s["t_min_s"] + 1.0 / rate_hz
    stable = [sw for sw in s["switches"] if sw["recovered_in_s"] != 0.0 and not sw["saturated"]
              and not sw["superseded"] and not sw["setpoint_moved"]]
    assert stable and all(sw["recovered_in_s"] is not None and sw["recovered_in_s"] <= limit + 1e-9 for sw in stable)


def test_escape_settings_are_checked():
    with pytest.raises(ConfigError, match="stuck_radius_m"):
        params_from_tables(controller={"stuck_radius_m": -1.0})
    with pytest.raises(ConfigError, match="escape_align_rad"):
        params_from_tables(controller={"escape_align_rad": 4.0})


# -- bounded work per tick: the plan as an anytime search -----------------------------------------

def _maze_memory():
    """A memory whose plan takes many ticks at a small budget: a room whose only way out is 1.5 m
    wide at the far end of its right wall, the target beyond that wall."""
    pts = [(1.0, y / 20) for y in range(-80, 51)] + [(x / 20, 4.0) for x in range(-40, 21)]
    pts += [(x / 20, -4.0) for x in range(-40, 21)] + [(-2.0, y / 20) for y in range(-80, 81)]
    return route.remember(frozenset(), pts, CELL)


def _maze_state(p: Params):
    from firmware_py.core.geometry import Pose
    from firmware_py.core.step import Target, initial_state
    return with_parts(initial_state(p, Pose(0.0, 0.0, 0.0), Target(4.0, 0.0, 0.1)),
                      route=dict(seen=_maze_memory()), odometry=dict(last_ticks=(0, 0)), mode=Mode.AVOIDANCE_ATTRACTIVE,
                      tick=2000, progress=dict(window_tick=0, best_m=4.0, window_xy=(0.5, 0.5)))


def test_a_large_plan_is_worked_off_its_budget_tick_by_tick_and_gives_the_unbudgeted_answer():
    from firmware_py.core.geometry import Pose
    from firmware_py.core.step import Inputs, Target, _route_aim, step
    from firmware_py.core.work import PARTS
    p = params_from_tables(controller={"route_work_per_s": 50000.0})     # 500 units a tick at 100 Hz
    budget = int(p.controller.route_work_per_s * 0.01)
    largest_step = max(len(route._offsets(inf, CELL)) for inf in (0.4, 0.25, 0.2)) + 8 + 200
    st = _maze_state(p)
    r = step(p, st, Inputs(0, 0, None), 0.01)
    ticks, worst = 1, r.work[PARTS.index("route")]
    while r.state.route.plan is not None:
        # meanwhile, what the selection gives without a plan (nothing tracked here: attraction)
        assert r.state.route.aim is None and r.telemetry.mode == Mode.ATTRACTION
        r = step(p, r.state, Inputs(0, 0, None), 0.01)
        ticks += 1
        worst = max(worst, r.work[PARTS.index("route")])
    assert ticks > 5, "not a large plan"
    assert worst <= budget + largest_step
    assert r.state.route.aim is not None and int(r.telemetry.events) & int(Event.CONTROLLER_SWITCH)
    assert r.state.route.aim == _route_aim(st.route.seen, Pose(0.0, 0.0, 0.0), Target(4.0, 0.0, 0.1), p)[0]


def test_a_state_stepped_again_mid_plan_gives_the_same_result():
    """The plan's search is kept in the state by reference and worked on in place; stepping an older
    state again (a replay, a test) rebuilds it to that state's progress: the step stays a function."""
    from firmware_py.core.step import Inputs, step
    p = params_from_tables(controller={"route_work_per_s": 50000.0})
    r = step(p, _maze_state(p), Inputs(0, 0, None), 0.01)
    for _ in range(3):
        r = step(p, r.state, Inputs(0, 0, None), 0.01)
    mid = r.state
    first = step(p, mid, Inputs(0, 0, None), 0.01)
    ahead = first
    for _ in range(5):                     # the shared search moves on
        ahead = step(p, ahead.state, Inputs(0, 0, None), 0.01)
    again = step(p, mid, Inputs(0, 0, None), 0.01)
    assert again == first and again.state.route.plan_units == first.state.route.plan_units
    a, b = again, first
    while a.state.route.plan is not None:
        a = step(p, a.state, Inputs(0, 0, None), 0.01)
    while b.state.route.plan is not None:
        b = step(p, b.state, Inputs(0, 0, None), 0.01)
    assert a.state.route.aim == b.state.route.aim and a.state.route.aim is not None


def test_the_route_budget_is_checked():
    with pytest.raises(ConfigError, match="route_work_per_s"):
        params_from_tables(controller={"route_work_per_s": 0.0})
    with pytest.raises(ConfigError, match="route_work_per_s"):
        params_from_tables(controller={"route_work_per_s": -5.0})


# -- route memory: a detour a dead end left unreached --------------------------------------------

def test_a_sub_target_near_one_a_dead_end_left_unreached_is_driven_to_by_attraction_alone():
    """Box 4 at 20 Hz: the only way is a 0.54 m passage between a pillar and the arena's wall. The
    route led into it three times; each time the two limit cycles pushed the robot back out, the
    dead end 12 s later planned the same route again (an oscillation to the time limit). Remembering
    the unreached sub-target, the second time it is driven through by attraction alone (the speed
    caps the only guard, as for a dead end that held the robot in place) and the target is reached
    without contact, every set-point-stable switch back under its bound in time. (With the concave
    split, perception's, the passage is seen as two surfaces and taken the first time: off here.)"""
    sc = world("box", 4)
    p = dataclasses.replace(controller_params(sc), controller=dataclasses.replace(controller_params(sc).controller,
                                                                                  concave_split=False))
    # ``near_aim_m`` (selection: near the sub-target only what hinders the way engages) gets it
    # through too; the memory of the tried sub-target is measured without it
    p = dataclasses.replace(p, controller=dataclasses.replace(p.controller, near_aim_m=0.0))
    off = dataclasses.replace(p, controller=dataclasses.replace(p.controller, route_tried_m=0.0))
    assert run_closed_loop(sc, off, 20.0).outcome == "timeout"
    near = dataclasses.replace(off, controller=dataclasses.replace(off.controller, near_aim_m=0.5))
    assert run_closed_loop(sc, near, 20.0).outcome == "reached"
    seen_tried: list[tuple] = []
    r = run_closed_loop(sc, p, 20.0, observe=lambda ctrl: seen_tried.append(ctrl.state.route.tried))
    assert r.outcome == "reached" and r.min_clearance_m > 0.0
    tried = max(seen_tried, key=len)
    assert tried and all(math.hypot(x - 8.65, y - 4.45) < 0.3 for x, y in tried)   # the passage's sub-target
    _every_stable_switch_in_time(r.summary(), 20.0)


def test_the_unreached_sub_targets_are_bounded_and_a_new_goal_forgets_them():
    from firmware_py.core import step as step_mod
    from firmware_py.core.step import Inputs, Target, step
    p = _with_route(Params(), True)
    st = with_parts(_held_in_a_dead_end(p, 0.0), progress=dict(best_m=1.0),
                    route=dict(aim=(0.5, 1.5), tried=tuple((float(i), 9.0) for i in range(step_mod.TRIED_MAX))))
    r = _planned(p, st, Inputs(0, 0, None))
    assert len(r.state.route.tried) == step_mod.TRIED_MAX and r.state.route.tried[-1] == (0.5, 1.5)
    assert r.state.route.tried[0] == (1.0, 9.0)                       # the oldest let go
    g = step(p, r.state, Inputs(0, 0, None, goal=Target(-3.0, 0.0, 0.1)), 0.01)
    assert g.state.route.tried == ()
    assert not step_mod._tried_near(((1.0, 1.0),), None, 0.5)
    assert step_mod._tried_near(((1.0, 1.0),), (1.3, 1.3), 0.5)
    assert not step_mod._tried_near(((1.0, 1.0),), (1.3, 1.3), 0.0)
    with pytest.raises(ConfigError, match="route_tried_m"):
        params_from_tables(controller={"route_tried_m": -1.0})


# -- the liveness rule: held still for stall_time_s is a dead end at once --------------------------

def test_held_still_for_stall_time_s_is_a_dead_end_before_trap_time_s():
    """The progress window waits trap_time_s (12 s) for a robot that moves without getting nearer;
    one held still (within 5 cm) with no progress and nothing to yield to is at a dead end after
    stall_time_s (2 s): 31 hard and 40 box runs of 1,000 at 20 Hz stood 5-23 s, most until the
    window ended. Routed out, and held in place, it escapes (turning to the sub-target first)."""
    from firmware_py.core.geometry import Pose
    from firmware_py.core.step import Inputs, Target, initial_state, step
    p = _with_route(Params(), True)
    assert p.controller.stall_time_s < p.controller.trap_time_s
    held = with_parts(initial_state(p, Pose(0.0, 0.0, 0.0), Target(3.0, 0.0, 0.1)),
                      route=dict(seen=_wall(1.0, -1.0, 1.0)), odometry=dict(last_ticks=(0, 0)),
                      mode=Mode.ATTRACTION, tick=2000,
                      progress=dict(window_tick=1650, best_m=2.0, window_xy=(0.0, 0.0), still_tick=1650))
    r = _planned(p, held, Inputs(0, 0, None))           # 3.5 s still: the route is asked
    assert r.state.route.aim is not None and r.state.route.escape and r.state.progress.dead_ends == 1
    assert int(r.telemetry.events) & int(Event.CONTROLLER_SWITCH)
    # still for less than stall_time_s, or moving (a recent still anchor): nothing asked
    for prog in (dict(window_tick=1650, still_tick=1850), dict(window_tick=1850, still_tick=1650)):
        r = step(p, with_parts(held, progress=prog), Inputs(0, 0, None), 0.01)
        assert r.state.route.aim is None and r.state.route.plan is None and r.state.progress.dead_ends == 0
    # the rule off: only the window's trap_time_s
    off = dataclasses.replace(p, controller=dataclasses.replace(p.controller, stall_time_s=0.0))
    r = step(off, held, Inputs(0, 0, None), 0.01)
    assert r.state.route.aim is None and r.state.route.plan is None


def test_a_bad_stall_time_s_is_a_config_error():
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(ConfigError, match="stall_time_s"):
            params_from_tables(controller={"stall_time_s": bad})


# -- the free heading: an escape the caps hold shut heads the nearest open way ---------------------

def _arc(cx: float, cy: float, r: float, a0: float, a1: float, n: int = 40) -> tuple:
    return tuple((cx + r * math.cos(a0 + (a1 - a0) * i / (n - 1)), cy + r * math.sin(a0 + (a1 - a0) * i / (n - 1)))
                 for i in range(n))


def test_free_heading_is_the_nearest_open_way_when_the_caps_hold_the_sub_target_shut():
    """Hard 10477 at 20 Hz: facing a sub-target 0.46 m off, an obstacle's surface at the robot's
    margin (R_r + unseen_margin_m) at 70-90 degrees to the left; every way with a component towards it is capped to 0.
    The free heading is the grid's nearest to the sub-target's direction that the caps leave open,
    to the right here; none when the way is open, or when every way is shut."""
    from firmware_py.core.geometry import Pose
    from firmware_py.core.step import FREE_HEADING_STEP_RAD, FREE_SPEED_RATIO, _free_heading, _travel_cap
    from firmware_py.core.work import Work
    p = Params()
    R = p.robot.robot_radius_m + p.controller.unseen_margin_m
    pose = Pose(0.0, 0.0, 0.0)
    aim = (0.46, 0.0)
    # a surface 2 mm beyond the margin, spanning 30-150 degrees to the left (a wall above)
    wall = tuple((x * 0.01, R + 0.002) for x in range(-38, 39))
    h = _free_heading(pose, *aim, (), wall, (), None, p, Work())
    assert h is not None and h < 0.0                       # to the right, away from the wall
    want = p.controller.v_max_m_s * FREE_SPEED_RATIO
    assert _travel_cap(pose, h, (), wall, (), None, p, Work()) >= want
    assert _travel_cap(pose, 0.0, (), wall, (), None, p, Work()) < want
    # the nearest such: the grid step before it (towards the aim) is shut
    assert _travel_cap(pose, h + FREE_HEADING_STEP_RAD, (), wall, (), None, p, Work()) < want
    # the way to the aim open: none
    assert _free_heading(pose, *aim, (), (), (), None, p, Work()) is None
    assert _free_heading(pose, 0.0, -0.46, (), wall, (), None, p, Work()) is None   # aim to the right: open
    # hemmed in on every side at the margin: none (the robot waits for the next dead end)
    ring = _arc(0.0, 0.0, R + 0.005, 0.0, 2.0 * math.pi, 240)
    assert _free_heading(pose, *aim, (), ring, (), None, p, Work()) is None


def test_free_heading_gets_hard_10477_out():
    """Hard 10477 at 20 Hz: held 70 s at v = 0 between two obstacles, the stall rule re-planning to
    the same sub-target every few seconds; heading the open way first, it is reached with no contact, and no
    still stretch of 5 s."""
    sc = world("hard", 10477)
    on = run_closed_loop(sc, controller_params(sc, {}), 20.0).summary()
    assert on["outcome"] == "reached" and on["still_unexplained_s"] < 5.0
    off = run_closed_loop(sc, controller_params(sc, {"free_heading": False}), 20.0).summary()
    assert off["still_unexplained_s"] > 20.0


def test_a_free_heading_is_driven_along_before_the_turn_has_quite_reached_it():
    """Hard 10288 at 20 Hz: the turn onto a free heading approaches it exponentially (omega = k1
    theta_tilde), and the caps there open to v_max/4 only at the heading itself: held at v = 0 until
    its cap reached that, the robot stood 3.5 s facing the way out with a cap of 0.0999 m/s (still
    5.95 s). Driven along once the way it faces is open to half that, it stands no 5 s."""
    sc = world("hard", 10288)
    s = run_closed_loop(sc, controller_params(sc, {}), 20.0).summary()
    assert s["outcome"] == "reached" and s["still_unexplained_s"] < 5.0
    assert s["liveness"]["held_s"].get("law", 0.0) < 1.0
