"""Dead-end escape by sub-targets (firmware_py/route.py): the hit memory, the grid route, the
sub-target, and what the step does with them."""

import dataclasses
import math

from firmware_py import route
from firmware_py.params import ConfigError, Params, params_from_tables
from firmware_py.telemetry import Event, Mode
from hil.loop import controller_params, run_closed_loop
from hil.worlds import world

import pytest

CELL = 0.1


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
        aims.append(ctrl.state.aim)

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
    from firmware_py.geometry import Pose
    from firmware_py.step import Inputs, Target, initial_state, step
    p = _with_route(Params(), True)
    st = dataclasses.replace(initial_state(p, Pose(0.0, 0.0, 0.0), Target(3.0, 0.0, 0.1)),
                             seen=frozenset({(10, 0), (10, 1)}), aim=(1.0, 1.0), last_ticks=(0, 0))
    kept = step(p, st, Inputs(0, 0, None), 0.01).state
    assert kept.seen == st.seen and kept.aim == (1.0, 1.0)
    new = step(p, st, Inputs(0, 0, None, goal=Target(0.0, 3.0, 0.1)), 0.01).state
    assert new.seen == frozenset() and new.aim is None and new.target == Target(0.0, 3.0, 0.1)


def test_a_gap_the_full_inflation_closes_is_searched_again_with_the_narrow_one():
    from firmware_py.geometry import Pose
    from firmware_py.step import Target, _route_aim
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
    from firmware_py.geometry import Pose
    from firmware_py.step import Target, _route_aim
    pts = [(1.0, y / 20) for y in range(-60, -6)] + [(1.0, y / 20) for y in range(7, 61)]
    pts += [(x / 20, -3.0) for x in range(-20, 21)] + [(x / 20, 3.0) for x in range(-20, 21)]
    pts += [(-1.0, y / 20) for y in range(-60, 61)]
    seen = route.remember(frozenset(), pts, CELL)
    p = Params()
    assert route.plan(seen, (0.0, 0.0), (2.5, 0.0), CELL, p.controller.route_inflate_narrow_m, goal_open_m=0.35) is None
    aim, found = _route_aim(seen, Pose(0.0, 0.0, 0.0), Target(2.5, 0.0, 0.1), p)
    assert found and aim is not None and aim[0] > 0.0 and abs(aim[1]) < 0.35   # towards the gap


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
    from firmware_py.geometry import Pose
    from firmware_py.step import Inputs, Target, initial_state, step
    p = _with_route(Params(), True)
    st = dataclasses.replace(initial_state(p, Pose(0.0, 0.0, 0.0), Target(3.0, 0.0, 0.1)),
                             seen=_wall(1.0, -1.0, 1.0), last_ticks=(0, 0), mode=Mode.ATTRACTION,
                             tick=2000, prog_tick=0, prog_best=2.0)
    r = step(p, st, Inputs(0, 0, None), 0.01)
    assert r.telemetry.mode == Mode.ATTRACTION and r.state.aim is not None
    assert abs(r.state.aim[1]) > 0.5                      # round the wall's end, not through it
    assert int(r.telemetry.events) & int(Event.CONTROLLER_SWITCH)
    # progress within trap_time_s: nothing asked
    recent = dataclasses.replace(st, prog_tick=1990)
    assert step(p, recent, Inputs(0, 0, None), 0.01).state.aim is None
    # without the route, attraction has no direction to reverse: nothing changes
    off = step(_with_route(p, False), st, Inputs(0, 0, None), 0.01)
    assert off.state.aim is None and not int(off.telemetry.events) & int(Event.CONTROLLER_SWITCH)
