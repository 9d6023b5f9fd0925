"""200 seeded random worlds in-process with the default parameters (perception from range beams)."""

from hil.campaign import format_report, run_campaign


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
