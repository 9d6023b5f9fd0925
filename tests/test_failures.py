"""Issue 31: what kept a run from its target, from the trace (hil.failures), and the box family."""

from __future__ import annotations

import math

import pytest

from hil.failures import STALL_S, classify, still_unexplained_s

T = 0.05   # 20 Hz


def _row(t: float, x: float, y: float, mode: str = "AVOIDANCE_ATTRACTIVE", movers: tuple = ()) -> tuple:
    """A trace row as hil.loop.trace_row makes it: the robot's true pose, the controller's 13 columns
    (only the mode read here), then each mover's true (x, y)."""
    return (t, x, y, 0.0, mode) + (0.0,) * 12 + tuple(movers)


def test_the_rows_movers_are_where_the_trace_puts_them():
    from hil.failures import _mover_near
    from hil.loop import TRACE_COLUMNS
    assert len(_row(0.0, 0.0, 0.0)) == len(TRACE_COLUMNS)
    assert _mover_near(_row(0.0, 0.0, 0.0, movers=(9.0, 9.0, 2.0, 2.0)))
    assert not _mover_near(_row(0.0, 0.0, 0.0, movers=(9.0, 9.0, 3.0, 3.0)))
    assert not _mover_near(_row(0.0, 0.0, 0.0))


def _trace(points: list[tuple[float, float]], mode: str = "AVOIDANCE_ATTRACTIVE") -> list[tuple]:
    return [_row(i * T, x, y, mode) for i, (x, y) in enumerate(points)]


def _line(a, b, seconds: float) -> list[tuple[float, float]]:
    n = int(round(seconds / T))
    return [(a[0] + (b[0] - a[0]) * i / n, a[1] + (b[1] - a[1]) * i / n) for i in range(n)]


def _circle(r: float, seconds: float, turns: int) -> list[tuple[float, float]]:
    n = int(round(seconds / T))
    return [(r * math.cos(2 * math.pi * turns * i / n), r * math.sin(2 * math.pi * turns * i / n)) for i in range(n)]


def test_a_robot_still_with_a_goal_and_no_cause_is_a_stall_and_a_cause_explains_it():
    pts = _line((0, 0), (2, 0), 4.0) + [(2.0, 0.0)] * int(6.0 / T) + _line((2, 0), (4, 0), 4.0)
    rows = _trace(pts)
    c = classify(rows, "timeout")
    assert c["failure"] == "stall" and c["still_unexplained_s"] == pytest.approx(6.0, abs=0.1)
    # the same stop while the supervisor yields to a mover (or in SAFE_STOP) is explained
    n0, n1 = int(4.0 / T), int(10.0 / T)
    sup = [1 if n0 <= i < n1 else 0 for i in range(len(rows))]
    with_mover = [(*r, 2.0 + 1.5, 0.5) for r in rows]          # a person 1.6 m away throughout
    assert classify(with_mover, "timeout", sup)["still_unexplained_s"] < 0.5   # the moving parts: a tick or two
    # ... but not yielding with no real mover near: a phantom (box 68 at 20 Hz: 62 s "cornered")
    assert classify(rows, "timeout", sup)["failure"] == "stall"
    far = [(*r, 2.0 + 3.5, 0.0) for r in rows]
    assert classify(far, "timeout", sup)["failure"] == "stall"
    stopped = [r if not n0 <= i < n1 else (*r[:4], "SAFE_STOP") for i, r in enumerate(rows)]
    assert classify(stopped, "timeout")["failure"] != "stall"
    # counted for a reached run too, without a failure class
    r = classify(rows, "reached")
    assert r["failure"] is None and r["still_unexplained_s"] > STALL_S


def test_turning_on_the_spot_or_creeping_within_5_cm_is_still():
    pts = [(0.001 * i, 0.0) for i in range(int(8.0 / T))]      # 2 cm/s for 8 s: 0.16 m, beyond 5 cm
    assert still_unexplained_s([i * T for i in range(len(pts))], [p[0] for p in pts], [p[1] for p in pts],
                               [False] * len(pts)) < 3.0
    pts = [(0.0002 * i, 0.0) for i in range(int(8.0 / T))]     # 4 mm/s: 3.2 cm in 8 s, still
    assert still_unexplained_s([i * T for i in range(len(pts))], [p[0] for p in pts], [p[1] for p in pts],
                               [False] * len(pts)) > 7.9


def test_round_and_round_is_a_loop_back_and_forth_an_oscillation_and_neither_a_wander():
    loop = classify(_trace(_circle(1.0, 90.0, 3)), "timeout")
    assert loop["failure"] == "loop" and loop["returns"] >= 2 and loop["returns_enclosing"] == loop["returns"]
    there_and_back = (_line((0, 0), (3, 0), 15.0) + _line((3, 0), (0, 0), 15.0)) * 3
    osc = classify(_trace(there_and_back), "timeout")
    assert osc["failure"] == "oscillation" and osc["returns"] >= 2 and osc["returns_enclosing"] == 0
    wander = classify(_trace(_line((0, 0), (3, 0), 20.0) + _line((3, 0), (3, 3), 20.0) + _line((3, 3), (6, 3), 20.0)),
                      "timeout")
    assert wander["failure"] == "wander" and wander["returns"] == 0
    assert classify(_trace(_circle(1.0, 90.0, 3)), "collision")["failure"] is None


def test_the_campaign_report_lists_the_classes_the_stalls_and_the_box_worlds():
    from hil.campaign.stats import format_report, report
    base = {"time_s": 10.0, "min_clearance_m": 0.1, "switches": [], "t_min_s": 0.375, "path_length_m": 1.0}
    rows = [dict(base, seed=1, outcome="reached", tags=["box", "arena"], failure=None, still_unexplained_s=6.5),
            dict(base, seed=2, outcome="timeout", tags=["box", "arena"], failure="loop", still_unexplained_s=1.0),
            dict(base, seed=3, outcome="timeout", tags=["box", "gap"], failure="stall", still_unexplained_s=12.0)]
    rep = report(rows, 1, 3, None, 20.0, "box")
    assert rep["failures"]["loop"] == [2] and rep["failures"]["stall"] == [3] and rep["failures"]["wander"] == []
    assert rep["stalls"] == [(12.0, 3, "timeout"), (6.5, 1, "reached")]
    assert rep["failures_by_feature"]["arena"] == {"loop": 1}
    text = format_report(rep)
    assert "timeouts by class (from the trace, hil.failures): stall 1 [3]; loop 1 [2]; oscillation 0; wander 0" in text
    assert "still > 5 s with a goal and no cause (yield, fault): 2 runs (1 reached), longest 12.0 s (seed 3)" in text
    assert "arena            2 worlds: reached 1 (50.0 %), collisions 0, timeouts 1 (loop 1)" in text


def test_box_worlds_are_hard_rooms_closed_by_an_arena_and_hard_worlds_are_unchanged():
    from hil.worlds import hard_world, world
    for seed in range(5):
        b = world("box", seed)
        assert b.name == f"box-{seed}" and b.tags[0] == "box" and "arena" in b.tags and len(b.world.walls) >= 4
    # the hard family's draws are the same as before the box family (seed 10000's features, 10010's count)
    assert world("hard", 10000).tags == ("hard", "facing_away", "on_line")
    assert world("hard", 10000) == hard_world(10000)


def test_the_classes_of_known_hard_worlds_at_20_hz():
    """From the traces of real runs: hard 10248 at 20 Hz is held still for 43.55 s with no cause and
    times out held: a stall; box 400 goes round and round: a loop; hard 10000 is reached with no
    long stop. (Hard 10109 and 10407 were the stall and the loop here until ``near_aim_m``,
    2026-12-25, took them to the target; 10107 was a stall until the route's fourth try. 10248 is
    run without the liveness rule and the free heading, which take it to the target.)"""
    from hil.loop import controller_params, run_closed_loop
    from hil.worlds import world
    got = {}
    for fam, seed in (("hard", 10248), ("box", 400), ("hard", 10000)):
        sc = world(fam, seed)
        off = {"stall_time_s": 0.0, "free_heading": False} if seed == 10248 else {}
        got[seed] = run_closed_loop(sc, controller_params(sc, off), 20.0).summary()
    assert got[10248]["failure"] == "stall" and got[10248]["still_unexplained_s"] > 12.0
    assert got[400]["failure"] == "loop" and got[400]["returns"] >= 2
    assert got[10000]["outcome"] == "reached" and got[10000]["failure"] is None
    assert got[10000]["still_unexplained_s"] < STALL_S
