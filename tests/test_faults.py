"""Each fault kind of hil.faults through the in-process loop: exact (seeded), fast, and able to fail."""

import dataclasses
import math
from pathlib import Path

import can
import pytest

from can_db.bases import build_database
from can_db.codec import Codec, CtrlFault, Goal
from can_db.secoc import SecurityConfig
from firmware_py.bases import SRC_GOAL_REJECTED
from firmware_py.node import GOAL_NOT_AUTHENTIC, GOAL_TOO_FAR
from hil.faults import DOWN, UP, FaultLayer, SpecError, parse_spec
from hil.loop import controller_params, run_closed_loop
from plant_sim import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SC = load_scenario(ROOT / "hil" / "scenarios" / "paper.toml")
PARAMS = controller_params(SC)


def keyed(frames, tmp_path):
    key = tmp_path / "k.key"
    key.write_text("2b7e151628aed2a6abf7158809cf4f3c\n")
    key.chmod(0o600)
    return dataclasses.replace(PARAMS, security=SecurityConfig(key_file=str(key), authenticate=tuple(frames)))


def run(spec, params=PARAMS, limit=None):
    return run_closed_loop(SC, params, time_limit_s=limit, faults=spec)


def at_target(r):
    last = r.rows[-1]
    return r.outcome == "reached" and math.hypot(last[1] - SC.target[0], last[2] - SC.target[1]) <= SC.target[2] + 0.02


@pytest.mark.parametrize("spec,msg", [
    ("nope:p=1", "unknown fault kind"), ("drop", "needs p"), ("drop:p=2", "p"), ("drop:q=0.1", "no key 'q'"),
    ("delay:ms=-1", "ms"), ("drop:p=0.1,ids=NOPE", "NOPE"), ("drop:p=0.1,dir=left", "dir"),
    ("replay:ids=ENCODERS,capture=5,at=6,for=3", "capture"), ("forge:msg=CTRL_STATUS,at=1", "forge knows"),
    ("babble:id=0x900,share=0.1", "11-bit"), ("seed=x", "number"),
])
def test_bad_specs_name_the_problem(spec, msg):
    with pytest.raises(SpecError, match=msg):
        parse_spec(spec, Codec())


def test_the_layer_is_seeded_and_exact():
    def losses(seed):
        layer = FaultLayer(f"drop:p=0.3;seed={seed}", Codec)
        m = can.Message(arbitration_id=0x200, data=bytes(8), is_extended_id=False)
        out = []
        for k in range(200):
            layer.send([m], k * 0.01, UP)
            out.append(len(layer.due(k * 0.01, UP)))
        return out
    assert losses(1) == losses(1) != losses(2)
    assert 40 < 200 - sum(losses(1)) < 80


def test_delay_delivers_at_the_first_tick_at_or_after_the_due_time():
    layer = FaultLayer("delay:ms=25", Codec)
    m = can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False)
    layer.send([m], 0.0, DOWN)
    assert [layer.due(t, DOWN) for t in (0.0, 0.01, 0.02)] == [[], [], []] and layer.due(0.03, DOWN) == [m]


def test_burst_losses_come_in_runs_at_the_same_mean_rate():
    layer = FaultLayer("drop:p=0.2,burst=5;seed=3", Codec)
    m = can.Message(arbitration_id=0x200, data=bytes(8), is_extended_id=False)
    got = []
    for k in range(20000):
        layer.send([m], k * 0.01, UP)
        got.append(bool(layer.due(k * 0.01, UP)))
    lost = got.count(False) / len(got)
    runs = [len(r) for r in "".join("x" if not g else " " for g in got).split()]
    assert 0.17 < lost < 0.23 and 4.0 < sum(runs) / len(runs) < 6.0


def test_twenty_percent_loss_still_reaches_the_goal():
    r = run("drop:p=0.2;seed=7")
    assert at_target(r) and r.min_clearance_m > 0.0
    c = r.faults["controller"]
    assert c["lost_frames"] > 100 and c["partial_scans"] > 100   # used with the data it had, not thrown away
    assert r.time_s <= 1.2 * 21.07


def test_a_base_that_stopped_for_lost_commands_is_not_taken_for_bad_odometry():
    """At 20 % loss the base sometimes misses 3 commands in a row and stops itself; its wheels then
    run short of the commands. Before the allowance towards zero, 8-10 samples per run were rejected
    as implausible (each a SAFE_STOP; the gap run took 1.55x the fault-free time)."""
    gap = load_scenario(ROOT / "hil" / "scenarios" / "gap.toml")
    r = run_closed_loop(gap, controller_params(gap), faults="drop:p=0.2;seed=1", fault_seed=1)
    assert r.faults["base"]["cmd_timeouts"] > 0          # the stops did happen
    assert r.faults["controller"]["feedback_implausible"] == 0
    assert r.outcome == "reached" and r.time_s <= 1.2 * 19.3


def test_all_frames_lost_for_a_while_stops_by_staleness_and_recovers():
    r = run("down:at=4,for=1")
    assert at_target(r) and r.zero_after_onset_s is not None and r.zero_after_onset_s <= 0.05
    modes = [x.mode.name for x in r.records]
    stopped = [i for i, m in enumerate(modes) if m == "SAFE_STOP"]
    assert stopped and 400 <= stopped[0] <= 405 and stopped[-1] < 520


@pytest.mark.parametrize("state,src", [("busoff", 16), ("passive", 17)])
def test_bus_off_and_error_passive_stop_within_a_period_and_recover_with_fresh_commands(state, src):
    """Issue 34 #2 through the fault layer: the error frame at 4 s is SAFE_STOP with its cause by the next
    tick (100 Hz: tick 400 or 401); after the recovery frame at 5 s the robot drives again, and reaches."""
    r = run(f"buserror:state={state},at=4,for=1")
    modes = [x.mode.name for x in r.records]
    stopped = [i for i, m in enumerate(modes) if m == "SAFE_STOP"]
    assert stopped and 400 <= stopped[0] <= 401 and r.records[stopped[0]].fault_source == src
    assert all(modes[i] == "SAFE_STOP" for i in range(stopped[0], 500))     # held for the whole fault
    assert stopped[-1] < 520 and at_target(r)
    assert r.faults["counts"]["bus_errors"] == 2
    bus = r.faults["controller"]["bus"]
    assert bus["state"] == "error-active" and bus["stopped_s"] >= 1.0
    assert bus["bus_off_events" if state == "busoff" else "passive_events"] == 1


def test_a_bus_error_spec_is_checked():
    with pytest.raises(SpecError, match="busoff or passive"):
        parse_spec("buserror:state=warning,at=1,for=1", Codec())
    with pytest.raises(SpecError, match="needs"):
        parse_spec("buserror:state=busoff", Codec())


def test_duplicates_and_reordering_are_rejected_as_stale_not_stopped_for():
    for spec in ("dup:p=0.1;seed=1", "reorder:p=0.1;seed=1"):
        r = run(spec)
        assert at_target(r) and r.faults["controller"]["e2e_errors"] > 20
        assert sum(1 for x in r.records if x.mode.name == "SAFE_STOP") <= 5


def test_corrupted_frames_are_never_acted_on():
    r = run("corrupt:p=0.05;seed=2")
    assert r.faults["tainted"] > 400 and r.acted_on_bad_ticks == 0 and r.base_obeyed_bad_ticks == 0
    assert at_target(r)


def test_a_replayed_stream_after_a_freeze_is_not_odometry():
    """The measured attack: the base freezes, captured ENCODERS are replayed. Before, 599 of 600 were
    accepted and GOAL_REACHED came 0.65 m from the goal."""
    r = run("replay:ids=ENCODERS,capture=1,at=6,for=3,freeze=1")
    assert r.acted_on_bad_ticks == 0 and r.faults["controller"]["feedback_implausible"] > 250
    assert at_target(r)   # GOAL_REACHED only at the goal itself
    stopped = [x.tick for x in r.records if x.mode.name == "SAFE_STOP"]
    assert stopped and 600 <= stopped[0] <= 606


def test_without_a_key_a_forged_goal_is_followed_with_one_it_is_rejected_and_reported(tmp_path):
    spec = "forge:msg=GOAL,at=2,x=9,y=-9,r=0.1"
    r = run(spec)
    assert r.acted_on_bad_ticks == 1 and not at_target(r)      # any node can command an unauthenticated robot
    r = run(spec, keyed(["WHEEL_CMD", "GOAL"], tmp_path))
    assert r.acted_on_bad_ticks == 0 and at_target(r)
    assert r.faults["controller"]["goals_rejected"] == 1 and r.faults["controller"]["auth_failures"] >= 1
    assert any(x.fault_source == SRC_GOAL_REJECTED for x in r.records)


def test_forged_wheel_commands_after_each_genuine_one_latch_the_base_without_a_key_and_lose_with_one(tmp_path):
    """A forger that sends the next counter right after each genuine frame: the first forged frame is
    taken, then the second stream shows and lcnav's base latches (issue 30 #3; it won 300+ periods
    before); with a key every forged frame fails its authenticator."""
    spec = "forge:msg=WHEEL_CMD,at=3,for=4,after=1,left=12,right=12"
    r = run(spec, limit=8)
    assert r.base_obeyed_bad_ticks <= 1 and r.faults["base"]["second_sender_latches"] == 1
    r = run(spec, keyed(["WHEEL_CMD", "GOAL"], tmp_path))
    assert r.base_obeyed_bad_ticks == 0 and at_target(r)
    assert r.faults["base"]["unauthenticated"] >= 390 and r.faults["base"]["rejected_stops"] == 0   # no denial of service


def test_forged_encoders_are_rejected_when_authenticated(tmp_path):
    r = run("forge:msg=ENCODERS,at=3,for=3,rate_hz=100", keyed(["WHEEL_CMD", "GOAL", "ENCODERS"], tmp_path))
    assert r.acted_on_bad_ticks == 0 and at_target(r)


def test_a_babbling_node_is_counted_and_ignored():
    r = run("babble:id=0x7F0,share=0.3,at=2,for=2")
    assert at_target(r) and r.faults["counts"]["babbled"] > 1500 and r.faults["controller"]["malformed"] > 1500


def test_the_goal_limits_reject_a_far_goal_even_as_the_first_goal():
    from firmware_py.core.geometry import Pose
    from firmware_py.node import ControllerNode
    from firmware_py.params import ConfigError
    from can_db.codec import BaseStatus
    node = ControllerNode(PARAMS, 0.01)   # no goal yet: the first GOAL frame is checked too
    tx = Codec(build_database(PARAMS.base))
    node.receive(tx.encode(BaseStatus(0)))   # a base is there (else CTRL_FAULT reports its absence first)
    node.receive(tx.encode(Goal(30.0, 0.0, 0.1)))
    out = node.tick()
    fault = next(Codec().decode(m) for m in out if isinstance(Codec().decode(m), CtrlFault))
    assert node.goals_rejected == 1 and fault.source == SRC_GOAL_REJECTED and fault.code == GOAL_TOO_FAR
    assert node.state.target is None
    node.receive(tx.encode(Goal(3.0, 1.0, 0.1)))
    node.tick()
    assert node.state.target is not None and node.state.target.x_m == pytest.approx(3.0, abs=1e-3)
    with pytest.raises(ConfigError, match="goal_max_distance_m"):
        ControllerNode(PARAMS, 0.01, start=Pose(0, 0, 0), target=(25.0, 0.0, 0.1))
    with pytest.raises(ConfigError, match="goal_workspace_m"):
        ControllerNode(dataclasses.replace(PARAMS, runtime=dataclasses.replace(
            PARAMS.runtime, goal_workspace_m=(0.0, 0.0, 5.0, 5.0))), 0.01, target=(6.0, 1.0, 0.1))
    assert GOAL_NOT_AUTHENTIC == 5


def test_a_keyed_base_under_a_forged_command_flood_is_never_stopped_by_it(tmp_path):
    """Issue 25 #5: a 1000 Hz flood of forged WHEEL_CMD frames (no authenticator) stopped a keyed
    base again and again (each unauthenticated frame counted towards its three-in-a-row stop)."""
    r = run("forge:msg=WHEEL_CMD,at=3,for=4,rate_hz=1000,left=12,right=12", keyed(["WHEEL_CMD", "GOAL"], tmp_path))
    base = r.faults["base"]
    assert base["rejected_stops"] == 0 and base["auth_unpaired"] >= 3500
    assert r.base_obeyed_bad_ticks == 0 and at_target(r)
    clean = run("", keyed(["WHEEL_CMD", "GOAL"], tmp_path))
    assert r.time_s == pytest.approx(clean.time_s, abs=0.02)     # it cost no time


@pytest.mark.parametrize("seed", [0, 1], ids=["clean stop", "killed"])
def test_the_restart_classes_see_no_replay_accepted_and_a_lost_state_refused(seed, monkeypatch):
    """Issue 25 deliverable: the campaign's restart classes. Also the other way round: with the
    receiver's references not persisted (as before the fix) the same runs accept the replays."""
    from hil.faults import run_one
    classes = (("restart:replay=GOAL", ("WHEEL_CMD", "GOAL")), ("restart:replay=ENCODERS", ("WHEEL_CMD", "GOAL", "ENCODERS")),
               ("restart:lose=state", ("WHEEL_CMD", "GOAL")))
    rows = [run_one(("c", spec, auth, "paper", seed)) for spec, auth in classes]
    assert [r["crash"] for r in rows] == [None] * 3
    assert [r["outcome"] for r in rows] == ["reached", "reached", "refused to start"]
    assert rows[0]["tainted"] == 1 and rows[1]["tainted"] == 50 and all(r["acted_on_bad_ticks"] == 0 for r in rows)
    assert "freshness state of this key is missing" in rows[2]["controller"]["refused"]
    import can_db.secoc as secoc
    orig = secoc.FreshnessStore.__init__

    def forgetful(self, path, state):
        state.rx = {}
        orig(self, path, state)
    monkeypatch.setattr(secoc.FreshnessStore, "__init__", forgetful)
    before = [run_one(("c", spec, auth, "paper", seed)) for spec, auth in classes[:2]]
    # GOAL: the challenge alone refuses it (the recorded GOAL covers a challenge of the first start,
    # issue 30); without the challenge either, the replayed goal is accepted and driven to
    assert before[0]["outcome"] == "reached" and before[0]["acted_on_bad_ticks"] == 0
    import itertools

    from firmware_py import node as ctrl_node
    orig_node, count = ctrl_node.ControllerNode.__init__, itertools.count(1)

    def no_challenge(self, *a, **k):
        orig_node(self, *a, **k)
        if self.auth is not None:
            self.auth.verifier.challenged.clear()

    def own_counter(self, frame_id, payload):     # the goal source signs as before: its own freshness counter
        fv = next(count)
        self.nonce = self.challenge = None
        return fv, secoc.mac(self.key, frame_id, payload, fv)
    with monkeypatch.context() as m:
        m.setattr(ctrl_node.ControllerNode, "__init__", no_challenge)
        m.setattr(secoc.ChallengeSigner, "sign", own_counter)
        unchallenged = run_one(("c", *classes[0], "paper", seed))
    assert unchallenged["outcome"] == "off_target" and unchallenged["acted_on_bad_ticks"] == 1
    # ENCODERS: the freshness handshake alone refuses them (the base's answer sets the reference at
    # the restart, issue 30 #1); without it either, all 50 are accepted
    assert before[1]["acted_on_bad_ticks"] == 0
    from firmware_py.bases import lcnav as ctrl_lcnav
    orig_init = ctrl_lcnav.LcnavAdapter.__init__

    def no_handshake(self, *a, **k):
        orig_init(self, *a, **k)
        if self.auth is not None:
            self.auth.verifier.sync.clear()
    monkeypatch.setattr(ctrl_lcnav.LcnavAdapter, "__init__", no_handshake)
    assert run_one(("c", *classes[1], "paper", seed))["acted_on_bad_ticks"] == 50


def test_the_campaign_says_how_far_it_is(tmp_path):
    """Issue 26 #4: a campaign is never silent: progress on stderr (lines when not on a terminal),
    the report where it says."""
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "hil.faults", "campaign", "--out", str(tmp_path / "rel"), "--seeds", "1",
                        "--scenarios", "paper", "--classes", "none,drop 5 %", "--jobs", "1", "--progress", "lines"],
                       capture_output=True, text=True, timeout=300, cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 0, r.stderr
    assert "progress: 2/2 (100 %), reached 2" in r.stderr
    assert (tmp_path / "rel" / "reliability.md").exists()


@pytest.mark.parametrize("seed", [0, 1], ids=["clean stop", "killed"])
def test_the_base_restart_classes_obey_no_replayed_command(seed, monkeypatch):
    """Issue 30 #1: commands sent while the base was down, and commands obeyed since a restored backup
    of its state, replayed at its start: obeyed 0 periods with the freshness handshake; without it
    (the base taking its stored reference) most of them are obeyed."""
    from hil.faults import run_one
    specs = ("restart:base=down", "restart:base=restored")
    rows = [run_one(("c", spec, ("WHEEL_CMD", "GOAL"), "paper", seed)) for spec in specs]
    assert [r["crash"] for r in rows] == [None, None]
    assert [r["outcome"] for r in rows] == ["reached", "reached"]
    assert [r["base_obeyed_bad_ticks"] for r in rows] == [0, 0] and all(r["tainted"] >= 100 for r in rows)
    assert all(r["controller"]["base_fv_sync"]["synced"] for r in rows)
    import plant_sim.bases.lcnav as pl
    orig = pl.LcnavEmulation.__init__

    def no_handshake(self, *a, **k):
        orig(self, *a, **k)
        if self.auth is not None:
            self.auth.verifier.sync.clear()
    monkeypatch.setattr(pl.LcnavEmulation, "__init__", no_handshake)
    before = [run_one(("c", spec, ("WHEEL_CMD", "GOAL"), "paper", seed)) for spec in specs]
    assert all(r["base_obeyed_bad_ticks"] > 30 for r in before), [r["base_obeyed_bad_ticks"] for r in before]


def test_the_babbler_sends_at_its_rate_on_a_simulated_clock():
    """``python -m hil.faults babble`` (issue 30 #5's flood source): paced on its clock, in bursts when
    it falls behind; the count is exact on a simulated clock, whatever the machine's load."""
    import threading

    import can

    from hil.faults import babble
    now = [0.0]

    def sleep(s):
        now[0] += max(s, 1e-4) + 0.003       # a sleep that overshoots by 3 ms: bursts catch up
    rx = can.Bus(interface="virtual", channel="babble-test", receive_own_messages=False)
    res = babble({"interface": "virtual", "channel": "babble-test"}, 0x0FF, 3700.0, 2.0, threading.Event(),
                 clock=lambda: now[0], sleep=sleep)
    got = 0
    while rx.recv(timeout=0) is not None:
        got += 1
    rx.shutdown()
    assert res["sent"] == got == 7400 and res["refused"] == 0 and res["id"] == "0x0FF"
