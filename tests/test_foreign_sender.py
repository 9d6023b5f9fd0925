"""A second sender on the controller's own IDs (issue 25 #4): detected on every profile within a few
periods, reported (CTRL_FAULT source 15, the ID, a count, a notice line), no motion sent, and the
base told its own stop (lcnav zero WHEEL_CMD, ODrive IDLE, AgileX standby); our own frames echoed
back by the bus (udp_multicast) are not foreign; a key that authenticates the command makes it a
report only (the base rejects the forged frames itself)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from can_db.bases.agilex import MODE_STANDBY, AgxCtrlModeConfig
from can_db.bases.odrive import AXIS_STATE_IDLE, OdSetAxisState
from can_db.codec import Codec
from can_db.secoc import SecurityConfig
from firmware_py.bases import SRC_FOREIGN_SENDER
from firmware_py.core.geometry import Pose
from firmware_py.core.step import Target
from firmware_py.node import ControllerNode
from firmware_py.params import params_from_tables
from hil.loop import controller_params, run_closed_loop
from plant_sim import load_scenario
from plant_sim.node import PlantNode

ROOT = Path(__file__).resolve().parents[1]
SC = load_scenario(ROOT / "hil" / "scenarios" / "paper.toml")
FORGE = {"lcnav": "forge:msg=WHEEL_CMD,at=3,for=2,rate_hz=100,left=12,right=12",
         "odrive": "forge:msg=Set_Input_Vel,at=3,for=2,rate_hz=100,left=2,right=-2",
         "agilex": "forge:msg=MOTION_COMMAND,at=3,for=2,rate_hz=100,v=1.0,w=0"}


def params_for(profile: str, key=None):
    p = params_from_tables(base=controller_params(SC), base_table={"profile": profile})
    return dataclasses.replace(p, security=key) if key is not None else p


@pytest.mark.parametrize("profile", ["lcnav", "odrive", "agilex"])
def test_a_forged_command_stream_is_detected_the_base_is_stopped_and_the_run_goes_on_after_it(profile):
    run = run_closed_loop(SC, params_for(profile), faults=FORGE[profile] + ";seed=1")
    fc = run.faults["controller"]
    assert fc["foreign_frames"] >= 150                          # 2 s at 100 Hz, every one seen
    recs = run.records
    first = next(r.tick for r in recs if r.fault_source == SRC_FOREIGN_SENDER)
    assert 300 <= first <= 302                                  # within a period or two of the onset (3 s)
    stopped = [r for r in recs if r.fault_source == SRC_FOREIGN_SENDER]
    assert all(r.mode.name == "SAFE_STOP" and r.w_left_rad_s == 0.0 == r.w_right_rad_s for r in stopped)
    assert stopped[-1].tick >= 500 + 99                         # held 1 s after the last foreign frame
    # the base obeyed the forger for at most a few periods (before our stop reached it)
    assert run.base_obeyed_bad_ticks <= 3, run.base_obeyed_bad_ticks
    assert run.outcome == "reached"                             # and drove on once it was quiet
    assert run.acted_on_bad_ticks == 0


def _tick_to(node, plant, n, echo=False):
    frames = []
    for _ in range(n):
        for f in plant.frames():
            node.receive(f)
        out = node.tick()
        for f in out:
            plant.receive(f)
            if echo:
                node.receive(f)                 # the bus gives our own frames back (udp_multicast)
        frames.append(out)
        plant.advance()
    return frames


@pytest.mark.parametrize("profile", ["lcnav", "odrive", "agilex"])
def test_our_own_frames_echoed_back_are_not_a_second_sender(profile):
    params = params_for(profile)
    node = ControllerNode(params, 0.01, start=Pose(*SC.start), target=Target(*SC.target))
    plant = PlantNode(SC, 0.01, Codec(node.codec.db), base=params.base)
    _tick_to(node, plant, 600, echo=True)
    assert node.foreign_frames == 0 and node.foreign_ticks == 0
    assert node.records[-1].mode.name != "SAFE_STOP"


@pytest.mark.parametrize("profile", ["lcnav", "odrive", "agilex"])
def test_the_lockout_is_the_bases_own_stop(profile):
    params = params_for(profile)
    node = ControllerNode(params, 0.01, start=Pose(*SC.start), target=Target(*SC.target))
    plant = PlantNode(SC, 0.01, Codec(node.codec.db), base=params.base)
    _tick_to(node, plant, 300)
    old = _tick_to(node, plant, 1)[0]
    cmd = next(f for f in old if f.arbitration_id in node._stop_on_foreign)
    # our own frame from long ago, sent again by someone else (beyond the echo window): foreign
    _tick_to(node, plant, 150)
    node.receive(cmd)
    out = _tick_to(node, plant, 1)[0]
    assert node.foreign_frames == 1 and node.records[-1].fault_source == SRC_FOREIGN_SENDER
    c = node.codec
    decoded = [c.decode(f) for f in out]
    if profile == "odrive":
        assert all(OdSetAxisState(a, AXIS_STATE_IDLE) in decoded for a in ("Left", "Right"))
    elif profile == "agilex":
        assert AgxCtrlModeConfig(MODE_STANDBY) in decoded
    fault = next(f for f in decoded if type(f).__name__ == "CtrlFault")
    assert fault.source == SRC_FOREIGN_SENDER and fault.code == cmd.arbitration_id and fault.state == 1
    assert any("another node is sending" in n and f"0x{cmd.arbitration_id:03X}" in n for n in node.notices)


def test_with_a_key_a_forged_command_is_reported_but_does_not_stop_the_robot(tmp_path):
    key = tmp_path / "k.key"
    key.write_text("2b7e151628aed2a6abf7158809cf4f3c\n")
    key.chmod(0o600)
    run = run_closed_loop(SC, params_for("lcnav", SecurityConfig(key_file=str(key), authenticate=("WHEEL_CMD", "GOAL"))),
                          faults=FORGE["lcnav"] + ";seed=1")
    assert run.faults["controller"]["foreign_frames"] >= 150
    assert run.faults["controller"]["foreign_ticks"] == 0 and run.base_obeyed_bad_ticks == 0
    assert any(r.fault_source == SRC_FOREIGN_SENDER for r in run.records)    # reported
    assert run.outcome == "reached"


def test_in_sil_through_the_forwarder_on_udp_multicast_no_frame_of_ours_comes_back_as_foreign(tmp_path):
    """udp_multicast echoes every frame to its sender; the fault forwarder and the controller each
    match echoes against what they sent. Before: the forwarder cleared its record (or expired it by
    count), let a few echoes through to the controller's side, which then saw them as foreign."""
    import json
    import subprocess
    import sys

    from tests.test_sil import _netns_ok
    if not _netns_ok():
        pytest.skip("cannot create a private network namespace (unshare -n)")
    out = tmp_path / "sil"
    r = subprocess.run([sys.executable, "-m", "hil.sil", str(ROOT / "hil" / "scenarios" / "paper.toml"), "--bus",
                        "udp_multicast", "--mode", "realtime", "--faults", "drop:p=0.02;seed=4", "--out", str(out)],
                       capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    st = json.loads((out / "controller_stats.json").read_text())
    assert st["foreign_frames"] == 0, st["foreign_by_id"]
    fwd = json.loads((out / "summary.json").read_text())["sil"]["faults"]["links"]["A"]["tx_by_id"]
    assert not {k for k in fwd if int(k, 16) in (0x100, 0x101, 0x110, 0x112, 0x113, 0x114)}, fwd


def test_a_controller_with_no_base_says_so_after_5_s_and_when_the_base_comes():
    """Issue 26 #4: a controller with no base printed READY and then nothing."""
    node = ControllerNode(params_for("lcnav"), 0.01, start=Pose(*SC.start), target=Target(*SC.target))
    for _ in range(500):       # periods 0..499: 4.99 s
        node.tick()
    assert not node.notices
    node.tick()
    assert len(node.notices) == 1 and "no feedback from the base for 5 s" in node.notices[0] and "0x200" in node.notices[0]
    node.notices.clear()
    plant = PlantNode(SC, 0.01, Codec(node.codec.db))
    _tick_to(node, plant, 3)
    assert any("feedback from the base arrived" in n for n in node.notices)


@pytest.mark.parametrize("spec,before", [
    ("forge:msg=WHEEL_CMD,at=3,for=2,rate_hz=100,left=12,right=12;seed=1", 0),
    # right after each genuine frame with the next counter: the first one is taken before the
    # second stream shows; none after
    ("forge:msg=WHEEL_CMD,at=3,for=2,after=1,left=12,right=12;seed=1", 1),
])
def test_lcnavs_base_latches_on_a_second_sender_and_obeys_it_no_more(spec, before):
    """Issue 30 #3: lcnav's base takes commands from one sender. A second stream on WHEEL_CMD (two
    interleaved E2E counter sequences, or the controller's foreign-sender report) latches it stopped
    (BASE_STATUS LATCHED) until one in-sequence stream alone has come for 1 s: the forger is obeyed
    in no period after that, and the run goes on to the goal once it is quiet."""
    run = run_closed_loop(SC, params_for("lcnav"), faults=spec, time_limit_s=60)
    b = run.faults["base"]
    assert b["second_sender_latches"] == 1 and b["latched_ignored"] > 100
    assert 2.0 <= b["latched_s"] <= 5.0                 # the forger's 2 s, the hold, the quiet second
    assert run.base_obeyed_bad_ticks == before
    assert run.outcome == "reached" and run.min_clearance_m > 0.0


def test_a_single_senders_lost_frames_or_restart_do_not_latch_lcnavs_base():
    """Lost frames (counter jumps forward, in bursts too), duplicates and swapped pairs are one stream,
    not two: only counters behind the last accepted one, twice within 10 periods, are a second sender."""
    for spec in ("drop:p=0.2,dir=down;seed=4", "drop:p=0.1,burst=4,dir=down;seed=2", "dup:p=0.1;seed=1",
                 "reorder:p=0.1;seed=1"):
        run = run_closed_loop(SC, params_for("lcnav"), faults=spec)
        assert run.faults["base"]["second_sender_latches"] == 0, spec
