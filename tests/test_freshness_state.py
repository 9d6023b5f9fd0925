"""Freshness that outlives the receiver's restarts, and a freshness state that goes wrong (issue 25 #1, #2).

A recorded authentic frame replayed after the receiver restarts must be stale; a lost, empty,
negative, foreign, used-up or unwritable state must refuse to start naming the file and the remedy
(never start from 1); ``python -m can_db keygen / resync`` are the documented ways to fresh state."""

from __future__ import annotations

import errno
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from can_db import secoc
from can_db.__main__ import main as can_db_main
from can_db.secoc import (FV_BLOCK, RX_MARGIN, FreshnessError, SecurityConfig, make_authenticator, new_state,
                          read_state)

KEY_HEX = "2b7e151628aed2a6abf7158809cf4f3c"
ENC = 0x120   # any authenticated ID: the verifier keys its references by ID


@pytest.fixture
def keyed(tmp_path):
    assert can_db_main(["keygen", str(tmp_path / "k.key")]) == 0
    return SecurityConfig(key_file=str(tmp_path / "k.key"), authenticate=("WHEEL_CMD", "GOAL", "ENCODERS"))


def _send(sender, payload: bytes) -> tuple[bytes, int, int]:
    fv, tag = sender.signer.sign(ENC, payload)
    return payload, fv, tag


def _accepts(receiver, frame) -> bool:
    payload, fv, tag = frame
    receiver.verifier.new_period()        # one frame per period, as the node's tick does
    receiver.verifier.hold(ENC, payload)
    return receiver.verifier.verify(ENC, fv, tag) == payload


def test_keygen_makes_a_private_key_and_a_fresh_state_for_each_role(keyed, tmp_path, capsys):
    k = Path(keyed.key_file)
    assert stat.S_IMODE(k.stat().st_mode) == 0o600 and len(secoc.load_key(k)) == 16
    for role in ("controller", "base"):
        st = read_state(f"{k}.{role}.fv", secoc.load_key(k))
        assert st.tx_next == 1 and st.rx == {} and st.clean
    assert can_db_main(["keygen", str(k)]) == 2          # never replaces a key
    assert "exists" in capsys.readouterr().err
    missing = tmp_path / "no" / "such" / "robot.key"      # a newcomer's first try: says what to do
    assert can_db_main(["keygen", str(missing)]) == 2
    assert "no such directory (make it first: mkdir -p" in capsys.readouterr().err and not missing.parent.exists()


@pytest.mark.parametrize("clean", [True, False], ids=["clean stop", "killed"])
def test_a_frame_recorded_before_the_receiver_restarts_is_stale_after_it(keyed, clean):
    base = make_authenticator(keyed, "base")
    ctrl = make_authenticator(keyed, "controller")
    recorded = []
    for i in range(200):                  # a run: every frame accepted, the shell checkpoints after each tick
        f = _send(base, bytes([i % 256]) * 8)
        assert _accepts(ctrl, f)
        recorded.append(f)
        ctrl.checkpoint()
    if clean:
        assert ctrl.close() == ""
    # (killed: no close; the references on disk lag the last accepted by less than RX_MARGIN)
    ctrl2 = make_authenticator(keyed, "controller")
    stale = sum(not _accepts(ctrl2, f) for f in recorded)
    assert stale == len(recorded)         # every recorded frame, the last ones too
    assert ctrl2.verifier.rejected_stale == len(recorded) and ctrl2.verifier.rejected_mac == 0
    # the sender goes on: after a clean stop its next frame is accepted at once; after a kill, at
    # most RX_MARGIN of its next values fall in the margin (stale), then it is accepted again
    lost = 0
    while not _accepts(ctrl2, _send(base, b"\x55" * 8)):
        lost += 1
        assert lost <= RX_MARGIN
    assert lost == 0 if clean else lost <= RX_MARGIN


def test_a_restarted_sender_is_accepted_by_a_restarted_receiver(keyed):
    base, ctrl = make_authenticator(keyed, "base"), make_authenticator(keyed, "controller")
    for i in range(5):
        assert _accepts(ctrl, _send(base, bytes([i]) * 8))
    assert ctrl.close() == "" and base.close() == ""
    base, ctrl = make_authenticator(keyed, "base"), make_authenticator(keyed, "controller")
    assert _accepts(ctrl, _send(base, b"\x01" * 8))    # its new block is above every reference


def _state_path(keyed, role="controller") -> Path:
    return Path(f"{keyed.key_file}.{role}.fv")


@pytest.mark.parametrize("damage, match", [
    (lambda p: p.unlink(), "missing"),
    (lambda p: p.write_text(""), "empty"),
    (lambda p: p.write_text("-5\n"), "earlier version"),
    (lambda p: p.write_text("4294967301\n"), "earlier version"),
    (lambda p: p.write_text(p.read_text().replace("tx 1", "tx -5")), "outside"),
    (lambda p: p.write_text(p.read_text().replace("tx 1", "tx 4294967301")), "used up"),
    (lambda p: p.write_text(p.read_text().replace("tx 1", f"tx {2**64 - 2}")), "used up"),
    (lambda p: p.write_text(p.read_text().replace("tx 1", f"tx {2**70}")), "outside"),
    (lambda p: p.write_text(p.read_text() + "rx 0x120 banana\n"), "not a freshness entry"),
    (lambda p: p.write_text("hello\n"), "not a freshness state"),
    (lambda p: (p.unlink(), p.mkdir()), "regular"),
], ids=["deleted", "empty", "negative", "above 2^32 (old form)", "negative tx", "above 2^32", "2^64-2",
        "above 2^64", "garbage entry", "not a state", "a directory"])
def test_a_lost_or_damaged_state_refuses_to_start_naming_the_file_and_the_remedy(keyed, damage, match):
    p = _state_path(keyed)
    damage(p)
    with pytest.raises(FreshnessError, match=match) as e:
        make_authenticator(keyed, "controller")
    assert str(p) in str(e.value)
    assert "keygen" in str(e.value) or "resync" in str(e.value)


def test_the_state_of_another_key_is_refused(keyed, tmp_path):
    other = tmp_path / "other.key"
    assert can_db_main(["keygen", str(other), "--roles", "controller"]) == 0
    os.replace(f"{other}.controller.fv", _state_path(keyed))
    with pytest.raises(FreshnessError, match="another key"):
        make_authenticator(keyed, "controller")


def test_an_unwritable_place_refuses_to_start_and_leaves_no_temporary_file(keyed, tmp_path, monkeypatch):
    nowhere = SecurityConfig(key_file=keyed.key_file, freshness_file=str(tmp_path / "no-such-dir" / "c.fv"))
    with pytest.raises(FreshnessError, match="missing"):
        make_authenticator(nowhere, "controller")
    p = _state_path(keyed)
    real_write = os.write

    def full(fd, data):                      # a full disk: the write fails
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    monkeypatch.setattr(os, "write", full)
    with pytest.raises(FreshnessError, match="cannot write the freshness state: No space left"):
        make_authenticator(keyed, "controller")
    monkeypatch.setattr(os, "write", real_write)
    assert not p.with_name(p.name + ".tmp").exists()
    assert read_state(p, secoc.load_key(keyed.key_file)).tx_next == 1   # the old state is untouched


def test_a_write_that_fails_during_the_run_is_logged_and_retried(keyed, monkeypatch, caplog):
    base, ctrl = make_authenticator(keyed, "base"), make_authenticator(keyed, "controller")
    assert _accepts(ctrl, _send(base, b"\x01" * 8))
    monkeypatch.setattr(secoc, "write_state", lambda *a: (_ for _ in ()).throw(FreshnessError("disk gone")))
    for _ in range(RX_MARGIN // 2 + 1):       # the last accepted comes within RX_MARGIN // 2 of the ceiling
        assert _accepts(ctrl, _send(base, b"\x01" * 8))
        ctrl.checkpoint()
    assert ctrl.store.error == "disk gone" and "disk gone" in caplog.text and ctrl.failure == "disk gone"
    monkeypatch.undo()
    ctrl.checkpoint()                          # retried after the next tick, though nothing moved
    assert ctrl.store.error == "" and ctrl.failure == ""
    assert read_state(_state_path(keyed), ctrl.signer.key).rx[ENC] >= ctrl.verifier.last_fv[ENC] + RX_MARGIN // 2


def _enospc(*a):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


@pytest.mark.parametrize("restart", ["killed", "close fails"])
def test_a_checkpoint_that_cannot_be_written_opens_no_replay_window(keyed, monkeypatch, restart):
    """Issue 30 #1: the state folder fills mid-run. Before: the node went on accepting, and after a
    restart a frame recorded during the run was accepted again (2 of 2). Now nothing above the ceiling
    on disk is accepted, the failure is named, and every recorded frame is stale after the restart."""
    base, ctrl = make_authenticator(keyed, "base"), make_authenticator(keyed, "controller")
    for i in range(10):
        assert _accepts(ctrl, _send(base, bytes([i]) * 8))
        ctrl.checkpoint()
    monkeypatch.setattr(os, "write", _enospc)   # the disk is full from here on
    recorded, accepted = [], 0
    for i in range(300):
        f = _send(base, bytes([i % 256]) * 8)
        if _accepts(ctrl, f):
            recorded.append(f)
            accepted += 1
        ctrl.checkpoint()
    assert 0 < accepted <= RX_MARGIN                  # what was already written ahead, then nothing
    assert ctrl.verifier.rejected_ceiling == 300 - accepted
    assert "No space left" in ctrl.failure and ctrl.store.failures > 0
    if restart == "close fails":
        assert "No space left" in ctrl.close()
    monkeypatch.undo()                                  # space again (or a restart after a cleanup)
    ctrl2 = make_authenticator(keyed, "controller")
    assert sum(_accepts(ctrl2, f) for f in recorded) == 0   # no frame obeyed before is obeyed again
    # (the frames refused while the disk was full were never obeyed: a recording of them is the class
    # "sent while the receiver did not accept", which a ceiling cannot tell from a live frame: docs/safety.md)
    for _ in range(RX_MARGIN + 1):                      # the live sender is accepted again past the ceiling
        if _accepts(ctrl2, _send(base, b"\x77" * 8)):
            break
    else:
        pytest.fail("the sender was not accepted again after the restart")


def test_the_first_frame_of_an_id_is_written_ahead_before_it_is_accepted(keyed, monkeypatch):
    """A new key or a resync: the first authentic frame of an ID has no ceiling yet; accepting it
    writes one first, and a write that fails refuses it (else a restart would accept it again)."""
    base, ctrl = make_authenticator(keyed, "base"), make_authenticator(keyed, "controller")
    monkeypatch.setattr(os, "write", _enospc)
    f = _send(base, b"\x01" * 8)
    assert not _accepts(ctrl, f) and ctrl.verifier.rejected_ceiling == 1 and ctrl.failure
    monkeypatch.undo()
    f2 = _send(base, b"\x02" * 8)
    assert _accepts(ctrl, f2)
    assert read_state(_state_path(keyed), ctrl.signer.key).rx[ENC] == f2[1] + RX_MARGIN
    ctrl2 = make_authenticator(keyed, "controller")     # killed: neither frame is accepted again
    assert not _accepts(ctrl2, f) and not _accepts(ctrl2, f2)


def test_a_state_names_its_role_and_another_nodes_copy_is_refused(keyed):
    """Issue 30 #3: ``cp robot.key.base.fv robot.key.controller.fv`` started. Now exit 2 naming it."""
    base_fv = _state_path(keyed, "base")
    assert "role base" in base_fv.read_text()
    _state_path(keyed).write_text(base_fv.read_text())
    with pytest.raises(FreshnessError, match="state of the base node, not of the controller") as e:
        make_authenticator(keyed, "controller")
    assert "resync" in str(e.value)


@pytest.mark.parametrize("value", [2**64 - 1, 2**63, secoc.TX_LIMIT + 3 * RX_MARGIN])
def test_an_impossible_reference_is_refused(keyed, value):
    """A receive reference near 2^64 made every later frame stale; no sender gets past TX_LIMIT."""
    p = _state_path(keyed)
    p.write_text(p.read_text() + f"rx 0x120 {value}\n")
    with pytest.raises(FreshnessError, match="impossible") as e:
        make_authenticator(keyed, "controller")
    assert str(p) in str(e.value)


def test_an_earlier_version_state_is_read_with_its_lag_as_a_ceiling(keyed):
    key = secoc.load_key(keyed.key_file)
    p = _state_path(keyed)
    p.write_text(f"lcnav-freshness 2\nkey {secoc.key_id(key)}\ntx 7\nclean 0\nrx 0x120 1000\n")
    st = read_state(p, key, "controller")
    assert st.rx == {0x120: 1000 + RX_MARGIN} and st.tx_next == 7 and st.role == "controller"
    p.write_text(f"lcnav-freshness 2\nkey {secoc.key_id(key)}\ntx 7\nclean 1\nrx 0x120 1000\n")
    assert read_state(p, key, "controller").rx == {0x120: 1000}


def test_a_signer_that_cannot_reserve_a_block_never_reuses_a_value(keyed, monkeypatch):
    base, ctrl = make_authenticator(keyed, "base"), make_authenticator(keyed, "controller")
    base.signer.freshness = base.signer._limit - 1
    assert _accepts(ctrl, _send(base, b"\x01" * 8))
    monkeypatch.setattr(base.store, "reserve", lambda: (_ for _ in ()).throw(FreshnessError("read-only")))
    for _ in range(3):
        assert not _accepts(ctrl, _send(base, b"\x02" * 8))   # unsigned: rejected (the receiver stops)
    assert base.signer.failed == "read-only"
    monkeypatch.undo()
    f = _send(base, b"\x03" * 8)
    assert _accepts(ctrl, f) and f[1] == 1 + FV_BLOCK and base.signer.failed == ""   # the next block's first


def test_resync_is_the_explicit_way_back_after_a_lost_state(keyed, capsys):
    base, ctrl = make_authenticator(keyed, "base"), make_authenticator(keyed, "controller")
    assert _accepts(ctrl, _send(base, b"\x01" * 8)) and ctrl.close() == ""
    _state_path(keyed).unlink()
    assert can_db_main(["resync", keyed.key_file, "--role", "controller"]) == 2   # the counter is lost too
    assert "--tx-start" in capsys.readouterr().err
    assert can_db_main(["resync", keyed.key_file, "--role", "controller", "--tx-start", str(3 * FV_BLOCK)]) == 0
    ctrl = make_authenticator(keyed, "controller")
    assert ctrl.signer.freshness == 3 * FV_BLOCK
    assert _accepts(ctrl, _send(base, b"\x02" * 8))   # the first authentic frame is the reference again
    assert can_db_main(["freshness", str(_state_path(keyed))]) == 0
    assert "key id" in capsys.readouterr().out


def test_the_controller_process_refuses_a_lost_state_with_exit_2(keyed, tmp_path):
    cfg = tmp_path / "params.toml"
    cfg.write_text(f'[security]\nkey_file = "{keyed.key_file}"\n')
    _state_path(keyed).unlink()
    r = subprocess.run([sys.executable, "-m", "firmware_py", "--config", str(cfg), "--interface", "virtual",
                        "--channel", "x", "--max-ticks", "1"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "freshness state of this key is missing" in r.stderr and "Traceback" not in r.stderr


def test_the_controller_process_reserves_before_it_sends_and_closes_its_state_cleanly(keyed, tmp_path):
    cfg = tmp_path / "params.toml"
    cfg.write_text(f'[security]\nkey_file = "{keyed.key_file}"\n')
    p, key = _state_path(keyed), secoc.load_key(keyed.key_file)
    for run in (1, 2):
        r = subprocess.run([sys.executable, "-m", "firmware_py", "--config", str(cfg), "--interface", "virtual",
                            "--channel", "x", "--mode", "realtime", "--max-ticks", "3"],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        st = read_state(p, key)
        assert st.tx_next == 1 + run * FV_BLOCK and st.clean   # one block per start; a clean stop says so


def test_a_controller_that_cannot_write_its_state_stops_naming_it_and_resumes_when_it_can(keyed, tmp_path):
    """A checkpoint that cannot be written stops the node with a named fault, never silently: with
    ENCODERS authenticated, the ceiling the controller raises every 32 accepted ENCODERS cannot be
    written, the controller is in SAFE_STOP with CTRL_FAULT source 18 (FRESHNESS) and FAULT_FRESHNESS,
    nothing above the ceiling on disk is accepted, and it drives again once a write succeeds. (Keyed
    GOALs need no ceiling: each is accepted under a challenge of the running controller.)"""
    import dataclasses

    from can_db.codec import Codec
    from can_db.bases import build_database
    from firmware_py import Mode, Params
    from firmware_py.bases import SRC_FRESHNESS
    from firmware_py.core.geometry import Pose
    from firmware_py.core.step import Target
    from firmware_py.fault_bits import FAULT_FRESHNESS
    from firmware_py.node import ControllerNode
    from plant_sim import load_scenario
    from plant_sim.node import PlantNode

    sc = load_scenario(Path(__file__).resolve().parents[1] / "hil" / "scenarios" / "paper.toml")
    cfg = dataclasses.replace(keyed, authenticate=("WHEEL_CMD", "GOAL", "ENCODERS"))
    params = dataclasses.replace(Params(), security=cfg)
    plant = PlantNode(sc, 0.01, Codec(build_database(params.base)), base=params.base,
                      auth=make_authenticator(cfg, "base"))
    ctrl = ControllerNode(params, 0.01, start=Pose(*sc.start), target=Target(*sc.target),
                          auth=make_authenticator(cfg, "controller"))

    def tick():
        for f in plant.frames():
            ctrl.receive(f)
        for f in ctrl.tick():
            plant.receive(f)
        ctrl.auth.checkpoint()
        plant.advance()
        return ctrl.records[-1]

    for _ in range(30):
        rec = tick()
    assert rec.mode != Mode.SAFE_STOP
    good = ctrl.auth.store.path
    ctrl.auth.store.path = tmp_path / "gone" / "c.fv"           # its filesystem is gone
    recs = [tick() for _ in range(100)]                         # the next ceilings cannot be written
    stopped = [r for r in recs if r.mode == Mode.SAFE_STOP]
    assert stopped and all(r.fault_bits & FAULT_FRESHNESS and r.fault_source == SRC_FRESHNESS for r in stopped[1:])
    assert ctrl.auth.verifier.rejected_ceiling >= 1
    s = ctrl.summary()["freshness"]
    assert s["write_failures"] >= 1 and "cannot write the freshness state" in s["first_error"]
    ctrl.auth.store.path = good                                  # writable again: the retry after a tick
    modes = [tick().mode for _ in range(20)]
    assert modes[-1] != Mode.SAFE_STOP and ctrl.auth.failure == ""


# -- the freshness handshake (issue 30 #1, second half) -------------------------------------------
RESP = 0x103   # the answer's own frame ID (WHEEL_CMD_FV's)


def _synced(receiver, sender, nonce: int = 0x1234ABCD) -> bool:
    receiver.verifier.new_period()
    receiver.verifier.sync_request(ENC, nonce)
    fv, tag = sender.signer.sync_reply(RESP, nonce, ENC)
    return receiver.verifier.sync_answer(ENC, RESP, fv, tag)


def test_frames_sent_while_the_receiver_was_down_are_stale_once_it_synchronises(keyed):
    """Before: frames a sender sent while no receiver ran were accepted when it started (308 periods,
    0.77 m driven). Now the receiver takes its reference from the sender's answer to its nonce."""
    ctrl, base = make_authenticator(keyed, "controller"), make_authenticator(keyed, "base")
    base.verifier.sync.add(ENC)
    recorded = [_send(ctrl, bytes([i % 256]) * 8) for i in range(308)]   # the base is not running
    assert sum(_accepts(base, f) for f in recorded) == 0 and base.verifier.unsynced == 308   # not synchronised
    assert _synced(base, ctrl)
    assert sum(_accepts(base, f) for f in recorded) == 0                     # older than the answer
    assert _accepts(base, _send(ctrl, b"\x42" * 8))                          # the live sender's next frame


def test_a_restored_backup_reopens_no_replay_window_with_the_handshake(keyed, tmp_path):
    """Before: restoring an older state file made every frame accepted since the backup replayable (1 of 1)."""
    ctrl, base = make_authenticator(keyed, "controller"), make_authenticator(keyed, "base")
    base.verifier.sync.add(ENC)
    assert _synced(base, ctrl)
    for i in range(20):
        assert _accepts(base, _send(ctrl, bytes([i]) * 8))
        base.checkpoint()
    backup = _state_path(keyed, "base").read_bytes()          # the nightly backup
    recorded = []
    for i in range(200):
        f = _send(ctrl, bytes([i % 256]) * 8)
        assert _accepts(base, f)
        base.checkpoint()
        recorded.append(f)
    assert base.close() == ""
    _state_path(keyed, "base").write_bytes(backup)            # restored
    base2 = make_authenticator(keyed, "base")
    base2.verifier.sync.add(ENC)
    assert _synced(base2, ctrl, nonce=7)
    assert sum(_accepts(base2, f) for f in recorded) == 0
    assert _accepts(base2, _send(ctrl, b"\x43" * 8))


def test_a_sender_whose_state_went_back_is_heard_again_and_its_old_frames_never_are(keyed):
    """Before (issue 30, "the sender's own restored state"): a sender restored from a backup reused
    values it had sent; a receiver that restarted took the restored value as its reference and frames
    recorded before the restore, with values above it, were accepted (100 of 100 replayed base periods
    obeyed in the campaign's class). Now each handshake opens a session: every frame is MAC'd under the
    receiver's nonce, so a frame of an earlier session never verifies, and the receiver asks again at
    the first refusal, so the restored sender (values lower than before) is heard in the new session."""
    sender, base = make_authenticator(keyed, "controller"), make_authenticator(keyed, "base")
    base.verifier.sync.add(ENC)
    assert _synced(base, sender, nonce=1)
    for i in range(10):
        assert _accepts(base, _send(sender, bytes([i]) * 8))
    restored_fv = sender.signer.freshness                    # the backup
    recorded = [_send(sender, bytes([i]) * 8) for i in range(100)]   # sent while the base was down
    sender.signer.freshness = restored_fv                    # restored: these values are used again
    sender.signer.sessions.clear()                           # and it restarted: no session
    base2 = make_authenticator(keyed, "base")                # the base restarts too
    base2.verifier.sync.add(ENC)
    assert _synced(base2, sender, nonce=2)
    assert sum(_accepts(base2, f) for f in recorded) == 0 and base2.verifier.rejected_mac == 100
    assert _accepts(base2, _send(sender, b"\x44" * 8))        # the live sender, values below the recording's
    # the sender restarts while the receiver runs: refused once, asked again, heard
    sender.signer.sessions.clear()
    assert not _accepts(base2, _send(sender, b"\x45" * 8)) and base2.verifier.stalled(ENC)
    assert _synced(base2, sender, nonce=3) and base2.verifier.resyncs == 1
    assert _accepts(base2, _send(sender, b"\x46" * 8)) and not base2.verifier.stalled(ENC)


@pytest.mark.parametrize("how", ["old nonce", "forged MAC", "no request open"])
def test_an_answer_that_is_not_to_this_request_is_refused(keyed, how):
    ctrl, base = make_authenticator(keyed, "controller"), make_authenticator(keyed, "base")
    base.verifier.sync.add(ENC)
    old = ctrl.signer.sync_reply(RESP, 1111, ENC)                 # an answer recorded from an earlier start
    if how != "no request open":
        base.verifier.sync_request(ENC, 2222)
    fv, tag = old if how != "forged MAC" else (old[0] + 5, old[1])
    if how == "forged MAC":
        base.verifier.sync_request(ENC, 1111)                 # even with the right nonce: the MAC covers fv
    assert not base.verifier.sync_answer(ENC, RESP, fv, tag)
    assert base.verifier.needs_sync(ENC) and not _accepts(base, _send(ctrl, b"\x01" * 8))


def test_the_simulated_base_obeys_no_command_recorded_while_it_was_down(keyed):
    """Black-box at the nodes: a controller drives with no base running (its frames recorded); a base
    starts and the recording is replayed to it before the live controller answers: 0 obeyed; then the
    controller's answer and its next command: obeyed."""
    import dataclasses

    from can_db.bases import build_database
    from can_db.codec import Codec
    from firmware_py import Params
    from firmware_py.core.geometry import Pose
    from firmware_py.core.step import Target
    from firmware_py.node import ControllerNode
    from plant_sim import load_scenario
    from plant_sim.node import PlantNode

    sc = load_scenario(Path(__file__).resolve().parents[1] / "hil" / "scenarios" / "paper.toml")
    cfg = dataclasses.replace(keyed, authenticate=("WHEEL_CMD", "GOAL"))
    params = dataclasses.replace(Params(), security=cfg)
    ctrl = ControllerNode(params, 0.01, start=Pose(*sc.start), target=Target(*sc.target),
                          auth=make_authenticator(cfg, "controller"))
    recorded = []
    for _ in range(50):                                        # no base: the controller sends anyway
        recorded += [m for m in ctrl.tick() if m.arbitration_id in (0x100, 0x101)]
    plant = PlantNode(sc, 0.01, Codec(build_database(params.base)), base=params.base,
                      auth=make_authenticator(cfg, "base"))
    first = plant.frames()                                     # its request goes out, and a forger replays
    for m in recorded:
        plant.receive(m)
    assert plant.base.cmd is None and plant.base.summary()["fv_sync"]["refused_before_sync"] == 50
    for f in first:                                            # now the live controller hears the request
        ctrl.receive(f)
    for m in ctrl.tick():
        plant.receive(m)
    assert plant.base.cmd is not None and plant.base.auth.verifier.needs_sync(0x100) is False
    live = plant.base.cmd_msg
    v = plant.base.auth.verifier
    for i in range(0, len(recorded), 2):                       # and the recording is stale after it
        v.new_period()
        plant.receive(recorded[i])
        plant.receive(recorded[i + 1])
        assert plant.base.cmd_msg is live
    assert v.rejected_mac == 50                                # MAC'd under no session of this base
