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
