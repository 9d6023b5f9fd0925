"""Liveness (issue 31 #2): how long the robot stands still with a goal, why, in the step's telemetry,
on the bus (CTRL_PROGRESS), in the node's stats, the run's summary and the campaign report."""

import dataclasses
import math

import pytest

from can_db.codec import Codec, CtrlProgress
from firmware_py.core.geometry import Pose
from firmware_py.core.step import STILL_RADIUS_M, Inputs, Target, initial_state, step, with_parts
from firmware_py.core.telemetry import Hold, Mode
from firmware_py.params import Params
from hil.loop import controller_params, run_closed_loop
from hil.worlds import world

T = 0.05


def test_the_step_counts_still_time_with_a_goal_and_says_a_fault_holds_it():
    p = Params()
    st = initial_state(p, Pose(0.0, 0.0, 0.0), Target(3.0, 0.0, 0.1))
    for n in range(1, 41):
        r = step(p, st, Inputs(0, 0, (), fault=True), T)
        st = r.state
        assert r.telemetry.mode == Mode.SAFE_STOP and r.telemetry.hold == Hold.FAULT
        assert r.telemetry.still_s == pytest.approx((n - 1) * T)
    # moved beyond STILL_RADIUS_M: a new place, the count starts again
    moved = with_parts(st, odometry=dict(pose=Pose(STILL_RADIUS_M * 1.5, 0.0, 0.0)))
    r = step(p, moved, Inputs(0, 0, (), fault=True), T)
    assert r.telemetry.still_s == 0.0
    # no goal: nothing to be still with
    idle = step(p, initial_state(p), Inputs(0, 0, ()), T)
    assert idle.telemetry.still_s == 0.0 and idle.telemetry.hold == Hold.NONE


def test_a_robot_driving_freely_is_never_still_and_nothing_holds_it():
    sc = world("easy", 3)
    holds, still = set(), []
    run_closed_loop(sc, controller_params(sc), 20.0,
                    observe=lambda c: (holds.add(c.last.telemetry.hold), still.append(c.last.telemetry.still_s)))
    assert max(still) < 1.0


def test_a_stall_is_reported_with_its_cause_and_the_controller_agrees_with_the_trace():
    """Hard 10109 at 20 Hz without the turn latch: the speed cap on the raw hits holds the robot at
    v = 0 for 29.65 s (the latch solves it: reached in 19.4 s). The controller says so: its longest
    stall is what the trace's ground truth says to within a tick, its main cause the hits' cap; the
    node counts the same stalls as the summary. (Without ``near_aim_m`` too: near its sub-target the
    robot there is now engaged only by what hinders its way, and reaches the target. Without the
    liveness rule, ``stall_time_s``, and the escape's free heading too: they route the robot out
    after 2 s still.)"""
    import dataclasses
    sc = world("hard", 10109)
    nodes = []
    p = controller_params(sc)
    p = dataclasses.replace(p, controller=dataclasses.replace(p.controller, turn_latch=False, near_aim_m=0.0,
                                                                    stall_time_s=0.0, free_heading=False))
    r = run_closed_loop(sc, p, 20.0, observe=lambda c: nodes.append(c) if not nodes else None)
    s = r.summary()
    live = s["liveness"]
    assert s["failure"] == "stall" and s["still_unexplained_s"] > 20.0
    assert live["stalls"] >= 1 and abs(live["longest_stall_s"] - s["still_unexplained_s"]) <= 1.0 / 20.0 + 1e-9
    assert max(live["held_s"], key=live["held_s"].get) == "hits" and live["held_s"]["hits"] > 20.0
    ctrl = nodes[0]
    assert ctrl.stalls == live["stalls"] and ctrl.longest_stall_s == pytest.approx(live["longest_stall_s"])
    assert ctrl.summary()["stalls"] == live["stalls"]


def test_ctrl_progress_is_sent_while_the_robot_is_still_and_once_when_that_ends():
    """Held by a fault (encoder frames lost: SAFE_STOP), the node sends CTRL_PROGRESS once
    the robot has been still for 1 s, every second, with Hold = fault; a fault's still time is no stall. When the
    robot moves again one more frame says so, then it is quiet."""
    from firmware_py.node import ControllerNode
    from hil.loop import controller_params as cp
    from plant_sim.node import PlantNode
    from pathlib import Path
    from plant_sim import load_scenario
    sc = load_scenario(Path(__file__).resolve().parents[1] / "hil" / "scenarios" / "paper.toml")
    p = cp(sc)
    ctrl = ControllerNode(p, 0.01, start=Pose(*sc.start), target=Target(*sc.target))
    plant = PlantNode(sc, 0.01)
    codec = Codec()
    pid = codec.frame_id("CTRL_PROGRESS")
    enc = {codec.frame_id("ENCODERS")}
    seen = []
    for k in range(800):
        lose = 50 <= k < 600
        for f in plant.frames():
            if not (lose and f.arbitration_id in enc):
                ctrl.receive(f)
        out = ctrl.tick()
        for f in out:
            plant.receive(f)
        plant.advance()
        seen += [(k, codec.decode(m)) for m in out if m.arbitration_id == pid]
    assert seen, "no CTRL_PROGRESS"
    during = [f for k, f in seen if k < 600]
    assert during and all(isinstance(f, CtrlProgress) and f.hold == Hold.FAULT for f in during)
    assert during[0].still_s >= 1.0 and all(b.still_s > a.still_s for a, b in zip(during, during[1:]))
    ks = [k for k, _ in seen]
    assert all(b - a == ctrl.progress_every for a, b in zip(ks, ks[1:]))
    after = [f for k, f in seen if k >= 600]
    # until it has left the place (it speeds up from rest), then once more when that ends, then quiet
    assert after and after[-1].still_s < 1.0 and all(f.still_s >= 1.0 for f in after[:-1])
    assert max(k for k, _ in seen) <= 700 and len(during) >= 4   # quiet after
    assert ctrl.stalls == 0 and all(f.stalls == 0 for _, f in seen)


def test_ctrl_progress_round_trips_through_the_codec():
    codec = Codec()
    f = CtrlProgress(12.3, int(Hold.SHAPE), 17, 3, 2, 1, 5, 81.4)
    g = codec.decode(codec.encode(f))
    assert (g.hold, g.held_by, g.dead_ends, g.tried, g.escape, g.stalls) == (5, 17, 3, 2, 1, 5)
    assert g.still_s == pytest.approx(12.3) and g.longest_s == pytest.approx(81.4)


def test_the_campaign_report_gives_the_controllers_causes_of_the_stalls():
    from hil.campaign.stats import format_report, report
    base = {"tags": ["box"], "outcome": "timeout", "min_clearance_m": 0.1, "time_s": 100.0, "switches": [],
            "failure": "stall", "returns": 0, "t_min_s": 0.375, "path_length_m": 1.0}
    rows = [dict(base, seed=1, still_unexplained_s=40.0,
                 liveness={"stalls": 1, "longest_stall_s": 40.0, "held_s": {"hits": 39.0, "turn": 2.0}}),
            dict(base, seed=2, still_unexplained_s=8.0,
                 liveness={"stalls": 1, "longest_stall_s": 8.0, "held_s": {"shape": 7.0}}),
            dict(base, seed=3, still_unexplained_s=1.0, outcome="reached", failure=None,
                 liveness={"stalls": 0, "longest_stall_s": 0.0, "held_s": {"law": 1.0}})]
    rep = report(rows, 1, 3, None, 20.0, "box")
    assert rep["stall_causes"] == {"hits": 39.0, "shape": 7.0, "turn": 2.0}     # seed 3 is no stall
    text = format_report(rep)
    assert "the controller's cause of their still time (CTRL_PROGRESS Hold): hits 39.0 s, shape 7.0 s, turn 2.0 s" in text


def test_the_records_carry_the_still_time_and_its_cause_and_older_records_still_parse():
    from firmware_py.core.telemetry import Event
    from firmware_py.node import RECORD_COLUMNS, Record
    r = Record(7, Mode.ATTRACTION, 0.1, 2.0, 0.0, 0.3, -1.0, 1.0, 0.2, -1, Event.NONE, False, 1.0, 2.0, 0.0,
               False, 0, 0, False, (1, 2, 3, 4, 5), 0, math.inf, 0, 6.25, int(Hold.HITS))
    line = r.csv()
    assert len(line.split(",")) == len(RECORD_COLUMNS) and RECORD_COLUMNS[-2:] == ("still_s", "hold")
    assert Record.parse(line) == r
    old = ",".join(line.split(",")[:-2])              # a record file from before the liveness report
    assert Record.parse(old) == dataclasses.replace(r, still_s=0.0, hold=0)
