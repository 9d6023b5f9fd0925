"""hil.bench, the benchmark of record: its world lists, its SAFE_STOP accounting, its reports (the
figures themselves are the machine's and are never asserted)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from firmware_py.core.telemetry import Event, Mode
from firmware_py.node import Record
from hil import bench

ROOT = Path(__file__).resolve().parents[1]


def test_world_lists():
    assert bench.parse_worlds("hard:10000-10002,paper,easy:5") == ["hard:10000", "hard:10001", "hard:10002",
                                                                   bench.PAPER, "easy:5"]
    assert bench.parse_worlds("hil/scenarios/gap.toml") == ["hil/scenarios/gap.toml"]
    for bad in ("hard:x", "hard:5-3", "mars:1", "", "hard:1-20000", "nothing"):
        with pytest.raises(bench.BenchError):
            bench.parse_worlds(bad)
    assert bench.parse_rates("20,100") == [20.0, 100.0]
    with pytest.raises(bench.BenchError, match="--rate"):
        bench.parse_rates("0")


def _rec(tick, mode, source=0):
    return Record(tick, mode, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1, Event.NONE, False, 0.0, 0.0, 0.0, False, 0,
                  source)


def test_safe_stops_before_the_robot_moves_and_after_the_run_are_explained_the_rest_named():
    S, A, G = Mode.SAFE_STOP, Mode.ATTRACTION, Mode.GOAL_REACHED
    recs = [_rec(0, S, 11), _rec(1, S, 11), _rec(2, A), _rec(3, S, 12), _rec(4, S, 14), _rec(5, A), _rec(6, G),
            _rec(7, S, 4), _rec(8, S, 4)]
    c = bench.classify_stops(recs)
    assert c["start_up"] == 2 and c["after_the_run"] == 2
    assert c["during"] == {"feedback lost": 1, "overload": 1} and c["unexplained"] == 2
    assert bench.classify_stops([_rec(0, S, 11)] * 3)["start_up"] == 3     # never moved: all start-up
    stuck = bench.classify_stops([_rec(0, S, 11), _rec(1, A), _rec(2, S, 7), _rec(3, S, 7)])
    assert stuck["during"] == {"feedback implausible": 2} and stuck["after_the_run"] == 0   # no goal: not over
    # a contact with a mover ends the run: the simulated base's stop after it is the run's end, not a fault
    hit = bench.classify_stops([_rec(0, S, 11), _rec(1, A), _rec(2, A), _rec(3, S, 4), _rec(4, S, 4)], end_tick=3)
    assert hit["after_the_run"] == 2 and hit["unexplained"] == 0
    early = bench.classify_stops([_rec(0, S, 11), _rec(1, A), _rec(2, S, 12), _rec(3, S, 4)], end_tick=3)
    assert early["during"] == {"feedback lost": 1}       # what came before the contact still counts


def test_the_run_ends_where_the_plant_ended_it_at_a_contact_or_its_time_limit():
    """A realtime run that timed out (crowd:4 at 100 Hz, both cores busy: the time limit at 128.08 s)
    ends there: the base stops when the plant's run ends, and its 16 SAFE_STOP ticks after it were
    counted as unexplained stops during the run."""
    assert bench.run_end_tick({"outcome": "collision", "collision": {"t_s": 7.415}}, 100.0) == 741
    assert bench.run_end_tick({"outcome": "timeout", "time_s": 128.08, "collision": None}, 100.0) == 12808
    assert bench.run_end_tick({"outcome": "reached", "time_s": 21.2, "collision": None}, 100.0) is None
    S, A = Mode.SAFE_STOP, Mode.ATTRACTION
    recs = [_rec(0, S, 11), _rec(1, A), _rec(2, A), _rec(3, A), _rec(4, S, 4), _rec(5, S, 4)]
    end = bench.run_end_tick({"outcome": "timeout", "time_s": 0.04}, 100.0)
    assert bench.classify_stops(recs, end_tick=end) == {"start_up": 1, "after_the_run": 2, "during": {},
                                                         "unexplained": 0}
    assert bench.classify_stops(recs)["unexplained"] == 2     # as it was counted before


def test_step_bench_reports_every_world_and_the_goals(tmp_path):
    r = subprocess.run([sys.executable, "-m", "hil.bench", "step", "--worlds", "hard:10001", "--rate", "100",
                        "--repeat", "1", "--out", str(tmp_path)], capture_output=True, text=True, cwd=ROOT,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    rep = json.loads((tmp_path / "report.json").read_text())
    assert rep["core"] and rep["machine"]
    b = rep["by_rate"]["100.0"]
    assert b["worlds"] == 1 and b["ticks"] > 1000 and b["work_max"] > 0
    assert set(b["goals"]) == {"max_us", "p99_us"} and set(rep["paper"]["goals"]) == {"p50_us", "p99_us"}
    assert [w["world"] for w in rep["worlds"]] == ["hard:10001"] and rep["worlds"][0]["outcome"] == "reached"
    assert "| 100 Hz | 1 |" in (tmp_path / "report.md").read_text()


@pytest.mark.parametrize("args, words", [(["step", "--worlds", "hard:x"], "--worlds"),
                                          (["step", "--rate", "-3"], "--rate"),
                                          (["realtime", "--load", "-1"], "--load"),
                                          (["step", "--worlds", "missing.toml"], "missing.toml")])
def test_bad_values_exit_2(args, words, tmp_path):
    r = subprocess.run([sys.executable, "-m", "hil.bench", *args, "--out", str(tmp_path / "o")], capture_output=True,
                       text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2 and words in r.stderr and "Traceback" not in r.stderr
