"""Goals under a challenge (issue 30, what was left of #1): a GOAL is accepted only when its MAC covers
a challenge the running controller opened, so no restart, restored backup or recording reopens a
replay window, and a goal source needs no freshness state of its own (docs/safety.md)."""

from __future__ import annotations

import dataclasses
import threading
import time
from pathlib import Path

import can
import pytest

from can_db import secoc
from can_db.bases import build_database
from can_db.codec import Codec
from can_db.secoc import (CHALLENGE_PERIODS, CHALLENGES, ChallengeSigner, SecurityConfig, SecurityError, Signer,
                          Verifier, make_authenticator, new_state, sync_mac)

KEY = bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c")
GOAL, GOAL_FV = 0x300, 0x303
PAYLOAD = bytes(range(8))


def _asked(v: Verifier, src: ChallengeSigner, nonce: int, k: int = 0, challenge: int | None = None) -> int:
    """A request with ``nonce`` answered by ``v`` with a challenge it drew; the challenge."""
    v.new_period()
    src.request(nonce)
    c, tag = v.challenge(GOAL, GOAL_FV, nonce, 0x5EED0000 + nonce if challenge is None else challenge, k)
    assert src.answer(c, tag)
    return c


def _offer(v: Verifier, fv: int, tag: int, payload: bytes = PAYLOAD) -> bytes | None:
    v.new_period()
    v.hold(GOAL, payload)
    return v.verify(GOAL, fv, tag)


def test_a_goal_is_accepted_under_an_open_challenge_once_and_never_without_one():
    v = Verifier(KEY, challenged={GOAL})
    src = ChallengeSigner(KEY, GOAL_FV)
    c = _asked(v, src, 0xA1)
    frame = src.sign(GOAL, PAYLOAD)
    assert frame[0] == c and _offer(v, *frame) == PAYLOAD
    assert _offer(v, *frame) is None and v.unchallenged == 1        # replayed: its challenge is used up
    with pytest.raises(SecurityError):
        src.sign(GOAL, PAYLOAD)                                     # one frame per answered challenge
    c2 = _asked(v, src, 0xA2)
    assert _offer(v, c2, 0x12345678) is None and v.rejected_mac == 1   # names the open challenge, forged MAC
    # signed as before (the source's own freshness counter, no challenge): names no open challenge
    assert _offer(v, *Signer(KEY, 10).sign(GOAL, PAYLOAD)) is None and v.unchallenged == 2
    assert _offer(v, *src.sign(GOAL, PAYLOAD)) == PAYLOAD            # the open one still works


def test_the_answer_is_for_the_sources_request_only_and_a_replayed_request_opens_another_challenge():
    v = Verifier(KEY, challenged={GOAL})
    src = ChallengeSigner(KEY, GOAL_FV)
    src.request(7)
    assert not src.answer(99999, 0x1234) and src.answers_rejected == 1   # forged: a MAC only the key makes
    assert not src.answer(5001, sync_mac(KEY, GOAL_FV, 8, 5001))         # an answer to another request
    c = _asked(v, src, 7, challenge=0xC0FFEE)
    recorded = src.sign(GOAL, PAYLOAD)
    assert _offer(v, *recorded) == PAYLOAD
    # an attacker replays the recorded request: the controller draws another challenge, so the
    # recorded GOAL (its challenge used up) is refused all the same
    v.new_period()
    c_new, _ = v.challenge(GOAL, GOAL_FV, 7, 0xBADC0DE, 1)
    assert c_new != c and _offer(v, *recorded) is None and v.unchallenged == 1


def test_challenges_expire_and_only_the_newest_few_stay_open():
    v = Verifier(KEY, challenged={GOAL})
    late = ChallengeSigner(KEY, GOAL_FV)
    _asked(v, late, 1, k=0)
    v.expire_challenges(CHALLENGE_PERIODS)                           # still open at its last period
    v.expire_challenges(CHALLENGE_PERIODS + 1)                       # a GOAL held back past it is refused
    assert _offer(v, *late.sign(GOAL, PAYLOAD)) is None and v.unchallenged == 1 and v.challenges_dropped == 1
    srcs = [ChallengeSigner(KEY, GOAL_FV) for _ in range(CHALLENGES + 1)]
    for i, s in enumerate(srcs):
        _asked(v, s, 100 + i, k=1000)
    assert _offer(v, *srcs[0].sign(GOAL, PAYLOAD)) is None            # the oldest was closed by a newer request
    assert _offer(v, *srcs[-1].sign(GOAL, PAYLOAD)) == PAYLOAD


def test_a_restored_backup_reopens_nothing_under_challenges(tmp_path):
    """Before: GOAL kept the ceiling only, and a restored backup of the controller's state made every
    goal accepted since the backup replayable (shown here with the ceiling-only protocol). Now a
    recorded goal names a challenge of an earlier start, and no state file is involved."""
    path = tmp_path / "k.controller.fv"
    new_state(path, KEY, role="controller")
    backup = path.read_bytes()

    def controller(challenged: bool) -> secoc.Authenticator:
        a = secoc.Authenticator.from_key(KEY, ("GOAL",), 1, secoc.FreshnessStore(path, secoc.read_state(path, KEY)))
        if challenged:
            a.verifier.challenged.add(GOAL)
        return a

    for challenged in (False, True):
        path.write_bytes(backup)
        ctrl = controller(challenged)
        if challenged:
            src = ChallengeSigner(KEY, GOAL_FV)
            _asked(ctrl.verifier, src, 0xBEEF)
            recorded = src.sign(GOAL, PAYLOAD)
        else:
            recorded = Signer(KEY, 1).sign(GOAL, PAYLOAD)            # the source's own counter
        assert _offer(ctrl.verifier, *recorded) == PAYLOAD
        ctrl.close()
        path.write_bytes(backup)                                     # restored: the old first recovery step
        again = controller(challenged)
        if challenged:                                               # even with the recorded request replayed
            again.verifier.new_period()
            again.verifier.challenge(GOAL, GOAL_FV, 0xBEEF, 0x0DDBA11, 0)
        replayed = _offer(again.verifier, *recorded)
        assert (replayed is None) is challenged, "the ceiling alone lets the restored state accept the replay"


# -- the controller node and the goal tool ---------------------------------------------------------
@pytest.fixture()
def keyed(tmp_path: Path) -> tuple[SecurityConfig, Path]:
    from can_db.__main__ import main as can_db_main
    key = tmp_path / "k.key"
    assert can_db_main(["keygen", str(key)]) == 0
    cfg_file = tmp_path / "params.toml"
    cfg_file.write_text(f'[security]\nkey_file = "{key}"\n')
    return SecurityConfig(key_file=str(key)), cfg_file


def _controller(cfg: SecurityConfig | None):
    from firmware_py import Params
    from firmware_py.core.geometry import Pose
    from firmware_py.node import ControllerNode
    params = dataclasses.replace(Params(), security=cfg) if cfg else Params()
    return ControllerNode(params, 0.01, start=Pose(0.0, 0.0, 0.0), target=None,
                          auth=make_authenticator(cfg, "controller") if cfg else None)


def test_the_controller_answers_a_request_in_its_next_tick_and_refuses_a_replay_naming_why(keyed):
    from firmware_py.goal import GoalSource
    cfg, _ = keyed
    ctrl = _controller(cfg)
    src = GoalSource(Codec(build_database(ctrl.params.base)), secoc.load_key(cfg.key_file))
    assert not src.ready                                           # keyed: nothing to sign with before an answer
    for m in src.request():
        ctrl.receive(m)
    out = ctrl.tick()
    answers = [m for m in out if m.arbitration_id == GOAL_FV]
    assert len(answers) == 1 and src.offer(answers[0]) and src.ready
    g = src.goal(1.0, 0.5, 0.1)
    for m in g:
        ctrl.receive(m)
    ctrl.tick()
    assert ctrl.goals_accepted == 1 and ctrl.last_goal[1:] == (1.0, 0.5, 0.1)
    for m in g:                                                    # the same frames again
        ctrl.receive(m)
    ctrl.tick()
    assert ctrl.goals_accepted == 1 and "no open challenge" in ctrl.last_goal_rejection
    s = ctrl.summary()["goal_challenges"]
    assert s["opened"] == 1 and s["refused_unchallenged"] == 1


def test_a_recorded_request_and_goal_replayed_to_a_restarted_controller_are_refused(keyed):
    """Black-box at the node (found on vcan0: a source-chosen nonce would let a replayed request
    reopen the recorded GOAL's challenge): the controller draws the challenge, so the replay fails."""
    from firmware_py.goal import GoalSource
    cfg, _ = keyed
    ctrl = _controller(cfg)
    src = GoalSource(Codec(build_database(ctrl.params.base)), secoc.load_key(cfg.key_file))
    recorded = src.request()
    for m in recorded:
        ctrl.receive(m)
    answer = [m for m in ctrl.tick() if m.arbitration_id == GOAL_FV]
    assert src.offer(answer[0])
    recorded += answer + src.goal(1.0, 0.5, 0.1)
    for m in recorded[2:]:
        ctrl.receive(m)
    ctrl.tick()
    assert ctrl.goals_accepted == 1
    ctrl.auth.close()
    again = _controller(cfg)                                           # restarted
    for m in recorded[:1]:                                             # the request, then what followed it
        again.receive(m)
    again.tick()
    for m in recorded[1:]:
        again.receive(m)
    again.tick()
    again.tick()
    assert again.goals_accepted == 0 and "no open challenge" in again.last_goal_rejection


@pytest.mark.parametrize("with_key", [True, False])
def test_goals_from_two_one_shot_sources_are_both_accepted(keyed, with_key):
    """Found on vcan0: each run of the goal tool starts its GOAL alive counter at 0, and the second
    goal was refused as "a repeated alive counter". GOAL is an event frame: its CRC is checked, not
    a stream's counter (with a key the challenge makes each GOAL one-shot)."""
    from firmware_py.goal import GoalSource
    cfg, _ = keyed
    ctrl = _controller(cfg if with_key else None)
    key = secoc.load_key(cfg.key_file) if with_key else None
    for x in (1.0, 2.0):
        src = GoalSource(Codec(build_database(ctrl.params.base)), key)   # a new process: a new codec
        for m in src.request():
            ctrl.receive(m)
        for m in ctrl.tick():
            src.offer(m)
        for m in src.goal(x, 0.5, 0.1):
            ctrl.receive(m)
        ctrl.tick()
        assert ctrl.last_goal is not None and ctrl.last_goal[1] == x, ctrl.last_goal_rejection
    assert ctrl.goals_accepted == 2 and ctrl.goals_rejected == 0


def test_a_flood_of_requests_costs_at_most_a_few_macs_a_period(keyed):
    from can_db.codec import ChallengeRequest
    cfg, _ = keyed
    ctrl = _controller(cfg)
    codec = Codec(build_database(ctrl.params.base))
    for i in range(50):
        ctrl.receive(codec.encode(ChallengeRequest("GOAL", i)))
    out = ctrl.tick()
    assert sum(m.arbitration_id == GOAL_FV for m in out) == 4
    assert ctrl.summary()["goal_challenges"]["requests_dropped"] == 46


class _LiveController:
    """A controller node ticking at 100 Hz on a python-can virtual bus, in a thread (the goal tool's
    peer), with its simulated base beside it in-process (a healthy base: CTRL_FAULT shows goal rejections)."""

    def __init__(self, cfg: SecurityConfig | None, channel: str):
        from plant_sim import load_scenario
        from plant_sim.node import PlantNode
        self.node = _controller(cfg)
        sc = load_scenario(Path(__file__).resolve().parents[1] / "hil" / "scenarios" / "paper.toml")
        sc = dataclasses.replace(sc, start=(0.0, 0.0, 0.0), time_limit_s=1e9)
        self.plant = PlantNode(sc, 0.01, Codec(build_database(self.node.params.base)), base=self.node.params.base,
                               auth=make_authenticator(cfg, "base") if cfg else None)
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            while (m := self.bus.recv(0.0)) is not None:
                self.node.receive(m)
            for m in self.plant.frames():
                self.node.receive(m)
            for m in self.node.tick():
                self.plant.receive(m)
                self.bus.send(m)
            self.plant.advance()
            time.sleep(0.01)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)
        self.bus.shutdown()


@pytest.mark.parametrize("with_key", [True, False])
def test_the_goal_tool_sends_a_goal_the_running_controller_accepts(keyed, with_key, capsys):
    from firmware_py.goal import main
    cfg, cfg_file = keyed
    live = _LiveController(cfg if with_key else None, "goal-tool-ok")
    try:
        args = ["-i", "virtual", "-c", "goal-tool-ok", "2.0", "1.0", "0.2", "--timeout", "10", "--wait", "0"]
        rc = main(args + (["--config", str(cfg_file)] if with_key else []))
        end = time.monotonic() + 20
        while live.node.goals_accepted == 0 and time.monotonic() < end:
            time.sleep(0.01)
    finally:
        live.close()
    assert rc == 0 and live.node.goals_accepted == 1 and live.node.last_goal[1:] == (2.0, 1.0, 0.2)
    assert ("under the controller's challenge" in capsys.readouterr().out) is with_key


def test_the_goal_tool_says_why_a_goal_was_rejected_or_no_answer_came(keyed, tmp_path, capsys):
    from firmware_py.goal import main
    cfg, cfg_file = keyed
    live = _LiveController(cfg, "goal-tool-bad")
    try:
        far = main(["-i", "virtual", "-c", "goal-tool-bad", "50", "0", "0.2", "--config", str(cfg_file),
                    "--timeout", "10", "--wait", "20"])
        err_far = capsys.readouterr().err
    finally:
        live.close()
    assert far == 1 and "rejected the goal: farther than runtime.goal_max_distance_m" in err_far
    other = tmp_path / "other.key"
    other.write_text("9f86d081884c7d659a2feaa0c55ad015\n")
    other.chmod(0o600)
    other_cfg = tmp_path / "other.toml"
    other_cfg.write_text(f'[security]\nkey_file = "{other}"\n')
    live = _LiveController(cfg, "goal-tool-key")
    try:
        rc = main(["-i", "virtual", "-c", "goal-tool-key", "1", "0", "0.2", "--config", str(other_cfg),
                   "--timeout", "1", "--tries", "2"])
    finally:
        live.close()
    err = capsys.readouterr().err
    assert rc == 1 and "no answer to the goal challenge" in err and "another key" in err
    assert main(["-i", "virtual", "-c", "x", "1", "0", "9", "--config", str(cfg_file)]) == 2   # R_T beyond the frame
