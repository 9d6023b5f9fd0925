"""Every tool ends with a word (issue 30 #4): SIGTERM and SIGINT end a run with its summary written
and marked interrupted, its children stopped, exit 128 + the signal, no traceback.

Before: SIGTERM to ``hil.sil`` exited 143 with no summary and left the recorder and the controller
running; SIGINT gave a KeyboardInterrupt traceback. The signal is sent once the tool says it runs
(a line on stderr, after its handlers are installed), so the test does not race its start-up."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil.loop import run_closed_loop
from hil.worlds import load_source

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "hil" / "scenarios" / "paper.toml"


def _netns_ok() -> bool:
    return any(subprocess.run(["unshare", *f, "true"], capture_output=True).returncode == 0
               for f in (["-n"], ["-r", "-n"]))


def _start_and_signal(cmd: list[str], word: str, sig: int, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    assert p.stderr is not None
    said = []
    t0 = time.monotonic()
    for line in p.stderr:                        # until the tool says it runs (its handlers are in)
        said.append(line)
        if word in line:
            break
        assert time.monotonic() - t0 < timeout_s, "".join(said)
    else:
        pytest.fail("the tool ended before it said it runs:\n" + "".join(said))
    p.send_signal(sig)
    out, err = p.communicate(timeout=timeout_s)
    return subprocess.CompletedProcess(cmd, p.returncode, out, "".join(said) + err)


def test_the_in_process_loop_stops_at_the_tick_asked_and_says_aborted():
    from threading import Event
    sc, params = load_source(str(PAPER)), None
    from firmware_py import Params
    params = Params()
    stop = Event()
    ticks = []

    def observe(ctrl):
        ticks.append(ctrl.k)
        if len(ticks) == 50:
            stop.set()
    run = run_closed_loop(sc, params, 100.0, stop=stop, observe=observe)
    assert run.outcome == "aborted" and len(ticks) == 50 and run.time_s == pytest.approx(0.5)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["TERM", "INT"])
def test_closed_loop_interrupted_writes_its_summary_and_exits_128_plus_the_signal(tmp_path, sig):
    out = tmp_path / "o"
    r = _start_and_signal([sys.executable, "-m", "hil.closed_loop", str(PAPER), "--rate", "1000", "--no-plots",
                           "--out", str(out)], "closed_loop: running", sig)
    assert r.returncode == 128 + sig, r.stderr
    assert "Traceback" not in r.stderr and "interrupted by" in r.stdout
    s = json.loads((out / "summary.json").read_text())
    assert s["outcome"] == "aborted" and s["interrupted"] == signal.Signals(sig).name
    assert (out / "trace.csv").read_text().startswith("t_s,")     # what ran is kept (perhaps no tick yet)


@pytest.mark.skipif(not _netns_ok(), reason="cannot create a private network namespace here (unshare -n)")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["TERM", "INT"])
def test_sil_interrupted_stops_its_processes_and_writes_its_summary(tmp_path, sig):
    out = tmp_path / "sil"
    r = _start_and_signal([sys.executable, "-m", "hil.sil", str(PAPER), "--bus", "udp_multicast", "--mode",
                           "realtime", "--rt", "off", "--out", str(out)], "sil: running", sig)
    assert r.returncode == 128 + sig, r.stderr[-2000:]
    assert "Traceback" not in r.stderr and "interrupted by" in r.stdout
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"] == signal.Signals(sig).name and s["outcome"] == "aborted"
    assert (out / "bus.log").stat().st_size > 0
    # no process of this run is left (the recorder, the controller and the plant name the out dir)
    left = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True).stdout.split()
    assert left == [], subprocess.run(["ps", "-fp", ",".join(left)], capture_output=True, text=True).stdout
