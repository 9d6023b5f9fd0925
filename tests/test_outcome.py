"""Honest outcomes (issue 25 #7): 'reached' is judged against the scenario's own target by the plant's
truth, not by the controller's word, and GOAL frames from anyone are noted."""

from __future__ import annotations

from pathlib import Path

from can_db.codec import Codec, CtrlStatus, Goal
from hil.loop import controller_params, run_closed_loop
from plant_sim import load_scenario
from plant_sim.node import GOAL_REACHED_MODE, REACH_TOL_M, PlantNode

ROOT = Path(__file__).resolve().parents[1]
SC = load_scenario(ROOT / "hil" / "scenarios" / "paper.toml")


def test_the_controller_saying_reached_far_from_the_scenario_target_is_off_target():
    plant = PlantNode(SC, 0.01)
    plant.last_status = CtrlStatus(tick=0, mode=GOAL_REACHED_MODE)   # what the controller says
    assert plant.goal_reached() and plant.outcome_at_goal() == "off_target"   # the robot is at its start
    tx, ty, tr = SC.target
    plant.plant.state.x, plant.plant.state.y = tx + tr + REACH_TOL_M * 0.9, ty
    assert plant.outcome_at_goal() == "reached"


def test_a_goal_frame_on_the_bus_is_noted_by_the_plant():
    plant = PlantNode(SC, 0.01)
    codec = Codec()
    plant.receive(codec.encode(Goal(9.0, -3.0, 0.1)))
    assert len(plant.goals_seen) == 1 and plant.goals_seen[0][1:] == (9.0, -3.0, 0.1)


def test_a_forged_goal_driven_to_is_off_target_not_reached():
    """Without a key a forged GOAL is obeyed: the controller says GOAL_REACHED at the forged goal; the
    outcome says where that is (before: 'reached', 9.77 m from the scenario's target)."""
    run = run_closed_loop(SC, controller_params(SC), time_limit_s=40.0, faults="forge:msg=GOAL,at=2,x=4,y=-2,r=0.1")
    last = run.rows[-1]
    assert run.outcome == "off_target"
    assert abs(last[1] - 4.0) < 0.2 and abs(last[2] + 2.0) < 0.2      # it stopped at the forged goal


def test_an_unforged_run_is_still_reached():
    assert run_closed_loop(SC, controller_params(SC)).outcome == "reached"


def test_sil_says_off_target_and_that_the_goal_was_changed_on_the_bus(tmp_path):
    """Before: the plant and hil.sil printed 'reached' at a forged goal, 9.77 m from the target."""
    import json
    import subprocess
    import sys

    import pytest

    from tests.test_sil import _netns_ok
    if not _netns_ok():
        pytest.skip("cannot create a private network namespace (unshare -n)")
    out = tmp_path / "sil"
    # the forwarder's fault times are wall seconds since it started, before the other processes:
    # realtime, and late enough (8 s) that on a loaded machine the plant is up to see it too (at 1 s
    # in lockstep, under stress-ng, the plant did not see it: probably not up yet)
    r = subprocess.run([sys.executable, "-m", "hil.sil", str(ROOT / "hil" / "scenarios" / "paper.toml"), "--bus",
                        "udp_multicast", "--mode", "realtime", "--faults", "forge:msg=GOAL,at=8,x=4,y=-2,r=0.1",
                        "--out", str(out)], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    s = json.loads((out / "summary.json").read_text())
    plant = json.loads((out / "plant" / "summary.json").read_text())
    assert s["outcome"] == "off_target" and plant["goal_frames_seen"] <= 1
    # the controller's own account (issue 30 #5: the plant, on the other side of the forwarder or not up
    # yet, may not see the frame; the report no longer depends on it)
    c = s["sil"]["controller_stats"]
    assert c["goals_accepted"] == 1 and c["last_goal"][1:] == [4.0, -2.0, 0.1]
    assert "the goal was changed on the bus: the controller took 1 GOAL frame" in r.stdout and "off_target" in r.stdout
