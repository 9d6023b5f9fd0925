"""200 seeded random worlds in-process with the default parameters (perception from range beams).

The two campaigns are marked ``slow`` (about 1 and 2/3 min on 2 idle cores): not in the README's test command; ``.ci/run``
runs them after it (``pytest -m slow``)."""

import pytest

from hil.campaign import format_report, run_campaign


@pytest.mark.slow
def test_200_random_worlds_no_collision_and_at_least_97_percent_reached(capsys):
    rep = run_campaign(first=0, count=200, jobs=2)
    with capsys.disabled():
        print("\n" + format_report(rep))
    assert rep["count"] == 200
    assert rep["collisions"] == 0, rep["failed_seeds"]
    assert rep["reached_ratio"] >= 0.97, rep["failed_seeds"]
    # The discrete gain's promise, measured on the real closed loop (lagged actuators, odometry,
    # perceived obstacles) rather than on the ideal model that test_properties checks exactly:
    # nearly every switch that was neither saturated nor superseded recovers within t_min (+1 tick).
    assert rep["unsaturated_jumps"] > 50
    assert rep["unsaturated_jumps_recovered_within_t_min"] >= 0.9 * rep["unsaturated_jumps"]


@pytest.mark.slow
def test_hard_worlds_subset_no_collision(capsys):
    """The first 200 hard worlds (rooms, gaps, pockets, targets near obstacles; solvable with 2 cm)
    at 20 Hz, where a period is 5x longer than at the default rate and a collision was found (hard
    world 107: a wall's end forgotten beside a stopped robot): no collision, and the reached share
    not below 94 % (193 of 200 at 69d0551 with the route at dead ends, 183 without; docs/hard_worlds.md). About 80 s on 2 cores."""
    rep = run_campaign(first=0, count=200, jobs=2, family="hard", rate_hz=20.0)
    with capsys.disabled():
        print("\n" + format_report(rep))
    assert rep["count"] == 200 and rep["family"] == "hard"
    assert rep["collisions"] == 0, rep["failed_seeds"]
    assert rep["min_clearance_m"] > 0.0
    assert rep["reached_ratio"] >= 0.94, rep["failed_seeds"]   # 193 of these 200 at 69d0551 (192 at b49c93c, 183 without the route)
    assert set(rep["by_feature"]) >= {"hard", "arena", "wall", "gap", "near_target", "facing_away"}
    # the guarantee's test on the hard worlds: every unsaturated, not superseded, set-point-stable
    # switch that raised V recovers within t_min + T
    assert rep["unsaturated_jumps"] > 50
    assert rep["unsaturated_jumps_recovered_within_t_min"] == rep["unsaturated_jumps"]


def test_a_switch_the_run_ended_too_soon_after_is_not_counted_as_late():
    """A timeout 0.06 s after a switch (easy world 100854) leaves its recovery unmeasurable: counted
    apart, not as a recovery that failed; one with its whole window and no recovery is late."""
    from hil.campaign import report
    sw = {"t_s": 90.23, "kind": "controller", "recovered_in_s": None, "saturated": False, "superseded": False,
          "setpoint_moved": False}
    run = {"outcome": "timeout", "time_s": 90.29, "t_min_s": 0.375, "switches": [sw], "tags": ["easy"],
           "min_clearance_m": 0.1, "seed": 1}
    rep = report([run], 1, 1, None, 100.0, "easy")
    assert rep["switches_unmeasured"] == 1 and rep["unsaturated_jumps"] == 0
    late = dict(run, time_s=95.0)
    rep = report([late], 1, 1, None, 100.0, "easy")
    assert rep["switches_unmeasured"] == 0 and rep["unsaturated_jumps"] == 1
    assert rep["unsaturated_jumps_recovered_within_t_min"] == 0
