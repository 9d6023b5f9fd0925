"""hil.replay: one self-contained HTML from a run directory, a bus log alone, or a world run here."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import can
import pytest

from can_db.codec import Codec, CtrlPose, CtrlStatus, CtrlTelem
from hil.closed_loop import main as closed_loop
from hil.replay import main, render, decimate

ROOT = Path(__file__).resolve().parents[1]
PAPER = str(ROOT / "hil" / "scenarios" / "paper.toml")


def _data(html: str) -> dict:
    start = html.index("const D=") + len("const D=")
    return json.loads(html[start:html.index(";\nconst N=")].replace("<\\/", "</"))


def test_a_run_directory_replays_its_trace_and_world(tmp_path):
    assert closed_loop([PAPER, "--out", str(tmp_path / "run"), "--no-plots"]) == 0
    assert main([str(tmp_path / "run"), "--out", str(tmp_path / "r.html")]) == 0
    d = _data((tmp_path / "r.html").read_text())
    assert len(d["world"]["obstacles"]) == 3 and d["world"]["target"][:2] == [5.0, 5.0] or d["world"]["obstacles"]
    assert d["t"][0] == 0.0 and d["t"][-1] > 15 and len(d["switches"]) >= 3
    assert set(d["mode"]) >= {"ATTRACTION", "GOAL_REACHED"}
    assert "reached" in d["title"]


def test_a_world_run_here_shows_the_perceived_active_obstacle(tmp_path):
    assert main(["hard:17", "--rate", "50", "--out", str(tmp_path / "w.html")]) == 0
    d = _data((tmp_path / "w.html").read_text())
    avoiding = [i for i, m in enumerate(d["mode"]) if m.startswith("AVOIDANCE")]
    assert avoiding and all(d["active"][i] >= 0 for i in avoiding)
    assert all(d["active"][i] == -1 for i, m in enumerate(d["mode"]) if m == "ATTRACTION")
    assert all(len(s) >= 4 and s[0] == s[-1] for s in d["shapes"])      # closed outlines


def test_a_bus_log_alone_replays_the_controller_s_frames(tmp_path):
    """A log written with the codec (3 ticks of CTRL_STATUS / CTRL_TELEM / CTRL_POSE, one tick missing)."""
    codec = Codec()
    log = tmp_path / "bus.log"
    with can.Logger(str(log)) as lg:
        for k in (0, 1, 3):
            for f in (CtrlStatus(mode=1, tick=k, events=1 if k == 1 else 0, counter=k % 16),
                      CtrlTelem(theta_tilde=0.1 * k, k1=1.0 + k, V_bs=0.0), CtrlPose(x_m=0.01 * k, y_m=0.0, theta_rad=0.0)):
                m = codec.encode(f)
                m.timestamp = 1000.0 + 0.001 * k
                lg.on_message_received(m)
    assert main([str(log), "--rate", "10", "--out", str(tmp_path / "b.html")]) == 0
    d = _data((tmp_path / "b.html").read_text())
    assert d["t"] == [0.0, 0.1, 0.3] and d["x"] == [0.0, 0.01, 0.03] and d["k1"] == [1.0, 2.0, 4.0]
    assert d["bus"] is None and "wl" not in d       # no command frames in this log
    assert d["switches"] == [0.1] and d["world"] is None and "1 ticks missing" in d["title"]
    assert main([str(log), "--scenario", PAPER, "--out", str(tmp_path / "bw.html")]) == 0
    assert _data((tmp_path / "bw.html").read_text())["world"]["name"] == "paper"


@pytest.mark.parametrize("args,words", [
    (["nofamily:3"], "FAMILY:SEED"), (["hard:x"], "FAMILY:SEED"), (["missing.toml"], "missing.toml"),
])
def test_bad_sources_exit_2(tmp_path, args, words):
    r = subprocess.run([sys.executable, "-m", "hil.replay", *args, "--out", str(tmp_path / "x.html")],
                       capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert r.returncode == 2 and words in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x.html").exists()


def test_a_file_that_is_not_a_bus_log_or_an_empty_dir_exits_2(tmp_path):
    junk = tmp_path / "junk.log"
    junk.write_text("this is not a candump log\n")
    assert main([str(junk), "--out", str(tmp_path / "x.html")]) == 2
    (tmp_path / "empty").mkdir()
    assert main([str(tmp_path / "empty"), "--out", str(tmp_path / "x.html")]) == 2
    assert not (tmp_path / "x.html").exists()


def test_decimation_keeps_every_switch_and_the_page_escapes_its_data():
    n = 20000
    d = {"t": [i * 0.01 for i in range(n)], "x": [0.0] * n, "y": [0.0] * n, "th": [0.0] * n, "mode": ["ATTRACTION"] * n,
         "V": [0.0] * n, "k1": [1.0] * n, "events": [1 if i in (7, 9999) else 0 for i in range(n)],
         "world": None, "title": "</script><b>x"}
    out = decimate(d, 1000)
    assert len(out["t"]) <= 1000 + 3 and out["switches"] == [0.07, 99.99]
    assert 0.07 in out["t"] and 99.99 in out["t"]
    page = render(out)
    assert "</script><b>" not in page


def test_the_page_has_wheel_commands_and_the_bus_timing(tmp_path):
    """Issue 26 #6: wheel-command and bus-timing panels: the wheels from the trace (or lcnav's
    WHEEL_CMD by its tick), the gap before each command frame from the log's receive times."""
    from can_db.bases.lcnav import WheelCmd
    assert closed_loop([PAPER, "--out", str(tmp_path / "run"), "--no-plots"]) == 0
    assert main([str(tmp_path / "run"), "--out", str(tmp_path / "r.html")]) == 0
    d = _data((tmp_path / "r.html").read_text())
    assert len(d["wl"]) == len(d["wr"]) == len(d["t"]) and max(d["wl"]) > 1.0
    assert d["bus"] is None                          # an in-process run has no bus
    codec = Codec()
    log = tmp_path / "run" / "bus.log"
    with can.Logger(str(log)) as lg:
        for k, ts in enumerate((0.0, 0.010, 0.020, 0.045, 0.055)):
            for f in (CtrlStatus(mode=1, tick=k, events=0, counter=k % 16), CtrlTelem(theta_tilde=0.1, k1=1.0, V_bs=0.0),
                      CtrlPose(x_m=0.01 * k, y_m=0.0, theta_rad=0.0), WheelCmd(left_rad_s=k, right_rad_s=-k, tick=k)):
                m = codec.encode(f)
                m.timestamp = 500.0 + ts
                lg.on_message_received(m)
    assert main([str(log), "--out", str(tmp_path / "b.html")]) == 0
    b = _data((tmp_path / "b.html").read_text())
    assert b["wl"] == [0.0, 1.0, 2.0, 3.0, 4.0] and b["wr"] == [0.0, -1.0, -2.0, -3.0, -4.0]
    assert b["bus"]["name"] == "WHEEL_CMD 0x100" and b["bus"]["gap_ms"] == [10.0, 10.0, 25.0, 10.0]
    assert b["bus"]["max_ms"] == 25.0
    # a run directory with a bus.log (as hil.sil writes it) shows the same timing
    assert main([str(tmp_path / "run"), "--out", str(tmp_path / "r2.html")]) == 0
    assert _data((tmp_path / "r2.html").read_text())["bus"]["gap_ms"] == [10.0, 10.0, 25.0, 10.0]


@pytest.mark.skipif(__import__("shutil").which("node") is None, reason="node is not installed: the page's script was not run")
def test_the_page_s_script_runs_and_draws_axes_panels_and_a_legend_off_the_map(tmp_path):
    """The player's script, run under node with a stub canvas (tests/replay_page_check.js): no
    exception; the map has axes in metres and a scale bar; the legend is HTML beside the canvas (it
    cannot cover a wall); a bus log without --scenario says the world is unknown."""
    assert main(["hard:17", "--rate", "50", "--out", str(tmp_path / "w.html")]) == 0
    r = subprocess.run(["node", str(ROOT / "tests" / "replay_page_check.js"), str(tmp_path / "w.html")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    drawn = r.stdout.splitlines()
    assert "x [m]" in drawn and "y [m]" in drawn and any(t.endswith(" m") for t in drawn)
    assert any(t.startswith("wheel commands [rad/s]") for t in drawn)
    assert any(t.startswith("bus: none") for t in drawn)
    legend = [t for t in drawn if t.startswith("LEGEND ")][0]
    assert "attraction" in legend and "world unknown" not in legend
    assert not any(t in ("attraction", "safe_stop") for t in drawn)     # no legend drawn on the canvas
    codec = Codec()
    log = tmp_path / "bus.log"
    with can.Logger(str(log)) as lg:
        for k in range(3):
            for f in (CtrlStatus(mode=1, tick=k, events=0, counter=k), CtrlTelem(theta_tilde=0.1, k1=1.0, V_bs=0.0),
                      CtrlPose(x_m=0.01 * k, y_m=0.0, theta_rad=0.0)):
                m = codec.encode(f)
                m.timestamp = 1.0 + 0.01 * k
                lg.on_message_received(m)
    assert main([str(log), "--out", str(tmp_path / "b.html")]) == 0
    r = subprocess.run(["node", str(ROOT / "tests" / "replay_page_check.js"), str(tmp_path / "b.html")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "world unknown" in r.stdout and "no data in this source" in r.stdout
