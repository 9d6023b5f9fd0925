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
    ctrl.checkpoint()
    assert ctrl.store.error == "disk gone" and "disk gone" in caplog.text
    monkeypatch.undo()
    ctrl.checkpoint()
    assert ctrl.store.error == "" and read_state(_state_path(keyed), ctrl.signer.key).rx[ENC] >= 1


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
