"""Every path given on the command line is checked before the run, and a failure during the run is a
message with its own exit code, not a traceback (issue 30 #4).

Before: ``--rate 5e-324`` was a ValueError traceback, ``--out`` a symlink loop or under /sys a
traceback (one after the whole run), ``--record /dev/full`` and ``--stats /dev/full`` tracebacks, a
full disk during ``hil.closed_loop`` a traceback, ``hil.sil`` on a full disk exit 3 (the no-bus code)."""

from __future__ import annotations

import errno
import io
import os
import subprocess
import sys
from pathlib import Path

import pytest

from can_db import cliargs

ROOT = Path(__file__).resolve().parents[1]
PAPER = str(ROOT / "hil" / "scenarios" / "paper.toml")


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=120, cwd=ROOT)


@pytest.mark.parametrize("rate", ["5e-324", "0.01", "1e9", "nan"])
def test_a_rate_outside_what_a_period_can_be_is_a_usage_error(tmp_path, rate):
    r = _run("hil.closed_loop", PAPER, "--rate", rate, "--out", str(tmp_path / "o"), "--no-plots")
    assert r.returncode == 2 and "--rate" in r.stderr and "Traceback" not in r.stderr


def test_an_out_dir_in_a_symlink_loop_is_refused_before_the_run(tmp_path):
    (tmp_path / "a").symlink_to(tmp_path / "b")
    (tmp_path / "b").symlink_to(tmp_path / "a")
    r = _run("hil.closed_loop", PAPER, "--out", str(tmp_path / "a" / "x"), "--no-plots")
    assert r.returncode == 2 and "--out" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs /proc")
def test_an_out_dir_the_kernel_refuses_is_refused_before_the_run():
    r = _run("hil.closed_loop", PAPER, "--out", "/proc/self/lcnav-out", "--no-plots")
    assert r.returncode == 2 and "cannot write to /proc/self/lcnav-out" in r.stderr and "Traceback" not in r.stderr


def test_the_out_check_leaves_nothing_behind(tmp_path):
    import argparse
    cliargs.check_out_dir(argparse.ArgumentParser(), tmp_path / "new" / "deeper")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
@pytest.mark.parametrize("option", ["--record", "--stats"])
def test_a_record_or_stats_file_that_cannot_be_written_is_refused_before_the_run(option):
    r = _run("firmware_py", "--interface", "virtual", "--channel", "x", "--max-ticks", "3", option, "/dev/full")
    assert r.returncode == 2 and f"{option}: cannot write /dev/full: No space left" in r.stderr
    assert "Traceback" not in r.stderr and "READY" not in r.stdout


class _FillsUp(io.StringIO):
    """A record file on a disk that fills after ``room`` writes."""

    def __init__(self, room: int):
        super().__init__()
        self.room = room

    def write(self, s: str) -> int:
        if self.room <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.room -= 1
        return super().write(s)


def test_a_record_that_fills_the_disk_stops_recording_not_the_controller():
    from firmware_py import Params
    from firmware_py.node import ControllerNode
    from firmware_py.runtime import RecordWriter
    node = ControllerNode(Params(), 0.01)
    f = _FillsUp(room=6)
    rec = RecordWriter(f)
    for _ in range(10):
        node.tick()
        rec.write(node)
    assert rec.error == os.strerror(errno.ENOSPC) and rec.lost_rows == 5 and not node.records
    assert f.getvalue().count("\n") == 6       # the header and the five ticks before the disk filled


def test_closed_loop_on_a_disk_that_fills_during_the_run_says_so_with_exit_5(tmp_path, monkeypatch, capsys):
    from hil import closed_loop

    def full(*a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    monkeypatch.setattr(closed_loop, "write_outputs", full)
    rc = closed_loop.main([PAPER, "--out", str(tmp_path / "o"), "--no-plots", "--time-limit", "0.2"])
    assert rc == cliargs.EXIT_OUTPUT == 5
    assert "cannot write the outputs" in capsys.readouterr().err


def test_replay_refuses_a_file_over_its_limit_at_once(tmp_path, monkeypatch, capsys):
    from hil import replay
    big = tmp_path / "bus.log"
    big.write_bytes(b"(0.0) vcan0 110#00\n" * 100)
    monkeypatch.setattr(replay, "MAX_INPUT_BYTES", 1000)
    assert replay.main([str(big), "--out", str(tmp_path / "r.html")]) == 2
    assert "over the replay's limit" in capsys.readouterr().err and not (tmp_path / "r.html").exists()
