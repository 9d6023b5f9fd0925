"""The campaign engine: sweep points, the results store and --resume, executors (local pool and a
real Dask LocalCluster give the same rows), Ctrl-C, progress, comparisons and the report."""

from __future__ import annotations

import io
import json
import math
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil.campaign import stats
from hil.campaign.cli import main
from hil.campaign.engine import CampaignSpec, execute
from hil.campaign.executors import PoolExecutor, SerialExecutor
from hil.campaign.points import PointError, Task, grid, parse_sweep, parse_value, point_hash, run_task, validate
from hil.campaign.progress import Progress
from hil.campaign.store import ResultStore

ROOT = Path(__file__).resolve().parents[1]


def _strip(rows):
    """Rows without the one field that is not a function of the task (the worker's wall time)."""
    return sorted((json.dumps({k: v for k, v in r.items() if k != "wall_s"}, sort_keys=True) for r in rows))


# -- points and sweeps ------------------------------------------------------------------------

def test_values_are_toml_literals_or_bare_words():
    assert parse_value("0.3") == 0.3 and parse_value("7") == 7 and parse_value("true") is True
    assert parse_value("paper") == "paper" and parse_value("[1, 2]") == [1, 2] and parse_value('"a b"') == "a b"


def test_a_sweep_is_the_grid_of_its_axes_first_axis_slowest_and_rates_are_one_name():
    axes = parse_sweep(["controller.gain=constant,paper", "rate=10,100"])
    pts = grid({"rate": 100.0}, axes)
    assert [(p["controller.gain"], p["rate"]) for p in pts] == [
        ("constant", 10.0), ("constant", 100.0), ("paper", 10.0), ("paper", 100.0)]
    assert all(isinstance(p["rate"], float) for p in pts)
    assert point_hash("easy", pts[0]) == point_hash("easy", dict(reversed(list(pts[0].items()))))
    assert point_hash("easy", pts[0]) != point_hash("hard", pts[0])
    assert len(parse_sweep(["robot.sensor_poses=[[0.2, 0, 0]],[[0.1, 0, 0]]"])[0][1]) == 2


@pytest.mark.parametrize("spec,words", [
    (["foo.bar=1"], "unknown key"), (["controller.nope=1"], "unknown key"), (["controller.gain"], "KEY=V1"),
    (["controller.gain="], "KEY=V1"), (["rate=10", "rate=20"], "twice"), (["rate=10,10"], "repeated")])
def test_bad_sweeps_are_named(spec, words):
    with pytest.raises(PointError, match=words):
        parse_sweep(spec)


@pytest.mark.parametrize("point,words", [
    ({"rate": 100.0, "controller.gain": "fast"}, "controller.gain"),
    ({"rate": 100.0, "controller.v_max_m_s": "abc"}, "expected a number"),
    ({"rate": 0.0}, "rate"), ({"rate": "fast"}, "rate"),
    ({"rate": 100.0, "robot.range_noise_std_m": -1.0}, "range_noise_std_m")])
def test_a_point_of_the_wrong_type_fails_before_any_run(point, words):
    with pytest.raises(PointError, match=words):
        validate("easy", [point])


def test_a_robot_key_changes_the_plant_and_the_controller_s_belief_alike():
    noisy = run_task(Task("easy", 3, (("rate", 100.0), ("robot.range_noise_std_m", 0.02))))
    clean = run_task(Task("easy", 3, (("rate", 100.0),)))
    assert noisy["point"]["robot.range_noise_std_m"] == 0.02
    assert noisy["min_clearance_m"] != clean["min_clearance_m"] or noisy["time_s"] != clean["time_s"]


# -- store, resume, interruption -----------------------------------------------------------------

def test_rows_are_stored_as_they_finish_and_resume_runs_only_the_missing(tmp_path, capsys):
    out = tmp_path / "c"
    assert main(["--count", "3", "--jobs", "1", "--out", str(out), "--progress", "none"]) == 0
    with ResultStore(out) as st:
        assert st.count() == 3
        first = list(st.rows())
    # delete one row as an interruption would have left it; --resume runs that one alone
    db = sqlite3.connect(out / "results.sqlite")
    db.execute("DELETE FROM runs WHERE seed = 1")
    db.commit()
    db.close()
    assert main(["--count", "3", "--jobs", "1", "--out", str(out), "--progress", "none", "--resume"]) == 0
    assert "2 already stored, 1 to run" in capsys.readouterr().out
    with ResultStore(out) as st:
        assert _strip(st.rows()) == _strip(first)
    rep = json.loads((out / "campaign.json").read_text())
    assert rep["count"] == 3 and rep["outcomes"].get("reached", 0) + rep["outcomes"].get("timeout", 0) \
        + rep["outcomes"].get("collision", 0) == 3


def test_an_existing_store_is_never_overwritten_and_a_resume_must_match(tmp_path):
    out = tmp_path / "c"
    assert main(["--count", "1", "--jobs", "1", "--out", str(out), "--progress", "none"]) == 0
    for argv in (["--count", "1"], ["--count", "2", "--resume"], ["--count", "1", "--rate", "50", "--resume"]):
        with pytest.raises(SystemExit) as e:
            main([*argv, "--jobs", "1", "--out", str(out), "--progress", "none"])
        assert e.value.code == 2
    with pytest.raises(SystemExit):
        main(["--count", "1", "--jobs", "1", "--out", str(tmp_path / "none"), "--resume"])
    with ResultStore(out) as st:
        assert st.count() == 1


def _sigint_default() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_keeps_every_finished_row_and_says_how_to_resume(tmp_path):
    """SIGINT to the process group after the second finished run, of a campaign far too long to end
    first (1000 worlds): exit 130, every finished row kept and equal to a fresh run of its seed, the
    resume command printed, and that command continues from the kept rows. Driven by the campaign's
    own progress lines, not by time, so the machine's load cannot change the outcome."""
    out = tmp_path / "c"
    cmd = [sys.executable, "-m", "hil.campaign", "--count", "1000", "--rate", "10", "--jobs", "2", "--out", str(out),
           "--progress", "lines", "--progress-every", "0"]
    # SIGINT as a terminal delivers it: a runner started in the background (``cmd &`` in a script)
    # passes SIGINT ignored to its children, and Python then leaves it ignored (the suite failed so
    # under such a loaded run: the campaign never saw the Ctrl-C and finished)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
                            start_new_session=True, preexec_fn=_sigint_default)
    seen = []
    for line in proc.stderr:                     # one line per finished run
        seen.append(line)
        if line.startswith("progress: 2/"):
            break
    os.killpg(proc.pid, signal.SIGINT)          # Ctrl-C reaches the whole process group
    stdout, rest = proc.communicate(timeout=300)
    stderr = "".join(seen) + rest
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "runs are kept" in stderr
    kept = int(stderr.split("interrupted: ")[1].split(" of ")[0])
    # the line after "resume with:" (other lines may follow at exit, e.g. multiprocessing's warnings)
    lines = stderr.splitlines()
    resume = lines[next(i for i, ln in enumerate(lines) if ln.endswith("resume with:")) + 1].strip()
    assert resume.startswith("python -m hil.campaign ") and resume.endswith(" --resume") and "--count 1000" in resume
    with ResultStore(out) as st:
        rows = list(st.rows())
    assert len(rows) == kept >= 2
    ref = [run_task(Task("easy", r["seed"], (("rate", 10.0),))) for r in rows]
    assert _strip(rows) == _strip(ref)
    # the printed command resumes: it starts from the kept rows (stopped again once it says so)
    again = subprocess.Popen([sys.executable, "-m", *resume.split()[2:]], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, cwd=tmp_path, start_new_session=True,
                             preexec_fn=_sigint_default)
    first = again.stdout.readline()
    os.killpg(again.pid, signal.SIGINT)
    again.communicate(timeout=300)
    assert f"{kept} already stored, {1000 - kept} to run" in first
    assert again.returncode == 130


# -- executors -------------------------------------------------------------------------------------

def test_a_dask_cluster_gives_the_rows_of_the_local_pool():
    distributed = pytest.importorskip("distributed")
    spec = CampaignSpec("hard", 0, 4, ({"rate": 50.0},))
    local: list = []
    with PoolExecutor(2) as ex:
        execute(spec.tasks(), ex, local.append)
    from hil.campaign.executors import DaskExecutor
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        dask_rows: list = []
        with DaskExecutor(cl.scheduler_address) as ex:
            assert ex.workers == 2
            execute(spec.tasks(), ex, dask_rows.append)
    assert len(local) == 4 and _strip(dask_rows) == _strip(local)


def test_the_cli_runs_a_sweep_on_a_dask_cluster(tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=True, dashboard_address=None) as cl:
        rc = main(["--count", "2", "--sweep", "controller.gain=constant,discrete", "--scheduler", cl.scheduler_address,
                   "--out", str(tmp_path / "c"), "--progress", "none"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "Dask scheduler" in text and "| controller.gain |" in text
    doc = json.loads((tmp_path / "c" / "campaign.json").read_text())
    assert [p["point"]["controller.gain"] for p in doc["points"]] == ["constant", "discrete"]
    assert all(p["count"] == 2 for p in doc["points"])


def test_an_unreachable_scheduler_exits_2_naming_it(tmp_path):
    pytest.importorskip("distributed")
    r = subprocess.run([sys.executable, "-m", "hil.campaign", "--count", "1", "--scheduler", "tcp://127.0.0.1:9",
                        "--scheduler-timeout", "2", "--out", str(tmp_path / "c")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--scheduler tcp://127.0.0.1:9" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "c").exists()


# -- statistics -------------------------------------------------------------------------------------

def test_wilson_newcombe_and_mcnemar_against_known_values():
    lo, hi = stats.wilson(0, 10)
    assert lo == 0.0 and math.isclose(hi, 0.27753, abs_tol=1e-4)
    lo, hi = stats.wilson(97, 100)
    assert math.isclose(lo, 0.91543, abs_tol=1e-4) and math.isclose(hi, 0.98973, abs_tol=1e-4)
    # Newcombe (1998) table II example: 56/70 vs 48/80 -> difference 0.2, interval 0.0524..0.3339
    lo, hi = stats.newcombe(48, 80, 56, 70)
    assert math.isclose(lo, 0.0524, abs_tol=5e-4) and math.isclose(hi, 0.3339, abs_tol=5e-4)
    assert stats.mcnemar_p(0, 0) == 1.0 and math.isclose(stats.mcnemar_p(0, 6), 2 / 64)


def _row(seed, outcome, tags=("hard", "gap"), point=None):
    return {"seed": seed, "outcome": outcome, "tags": list(tags), "family": "hard", "point": point or {"rate": 100.0},
            "time_s": 10.0, "min_clearance_m": 0.05, "switches": []}


def test_compare_pairs_seeds_and_breaks_down_by_feature():
    a = [_row(s, "reached" if s < 90 else "timeout") for s in range(100)]
    b = [_row(s, "reached" if s >= 10 else "collision", tags=("hard", "gap") if s % 2 else ("hard",)) for s in range(100)]
    c = stats.compare(a, b)
    (p,) = c["pairs"]
    assert p["paired_seeds"] == 100 and p["lost"] == list(range(10)) and p["gained"] == list(range(90, 100))
    assert p["rates"]["reached"]["diff"] == 0.0 and p["rates"]["collision"]["b"] == 0.1
    assert p["rates"]["collision"]["diff_ci95"][0] > 0.0       # 0 vs 10 collisions of 100: a real difference
    assert set(p["by_feature"]) == {"hard", "gap"} and p["by_feature"]["gap"]["n_b"] == 50
    text = stats.format_compare(c)
    assert "collision" in text and "(differs)" in text and "McNemar" in text


def test_compare_cli_on_two_stores(tmp_path, capsys):
    for name, gain in (("a", "constant"), ("b", "discrete")):
        assert main(["--count", "2", "--jobs", "1", "--gain", gain, "--out", str(tmp_path / name), "--progress", "none"]) == 0
    capsys.readouterr()
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "b"), "--json", str(tmp_path / "cmp.json")]) == 0
    out = capsys.readouterr().out
    assert "controller.gain=constant" in out and "controller.gain=discrete" in out and "paired on 2 seeds" in out
    assert json.loads((tmp_path / "cmp.json").read_text())["pairs"][0]["n_a"] == 2
    with pytest.raises(SystemExit) as e:
        main(["compare", str(tmp_path / "a"), str(tmp_path / "missing")])
    assert e.value.code == 2


# -- progress and the report --------------------------------------------------------------------

def test_progress_lines_when_not_a_terminal_and_a_bar_when_asked():
    s = io.StringIO()
    p = Progress(3, mode="auto", interval_s=0.0, stream=s)
    assert p.mode == "lines"
    for o in ("reached", "timeout", "reached"):
        p.update({"outcome": o, "time_s": 5.0})
    lines = s.getvalue().splitlines()
    assert len(lines) == 3 and lines[-1].startswith("progress: 3/3 (100 %), reached 2, collision 0, timeout 1")
    s = io.StringIO()
    p = Progress(2, done=1, mode="bar", stream=s)
    p.update({"outcome": "collision", "time_s": 1.0})
    p.close()
    assert "2/2" in s.getvalue() and "collision=1" in s.getvalue()


def test_the_report_is_one_self_contained_html_with_its_pngs(tmp_path):
    out = tmp_path / "c"
    assert main(["--family", "hard", "--count", "3", "--rate", "50", "--jobs", "1", "--out", str(out),
                 "--report", str(tmp_path / "rep"), "--progress", "none"]) == 0
    html = (tmp_path / "rep" / "report.html").read_text()
    pngs = sorted(p.name for p in (tmp_path / "rep").glob("*.png"))
    assert {"p0_features.png", "p0_clearance.png", "p0_recovery.png"} <= set(pngs)
    assert len([n for n in pngs if n.startswith("p0_world_")]) == 3
    assert html.count("data:image/png;base64,") == len(pngs) and "Worst worlds" in html
    assert "src=\"http" not in html and "<script" not in html


def test_a_run_that_raises_is_a_row_counted_as_an_error_not_the_end_of_the_campaign():
    bad = run_task(Task("easy", 2, (("rate", 100.0), ("controller.gain", "fast"))))   # past validation on purpose
    assert bad["outcome"] == "error" and "controller.gain" in bad["error"] and bad["seed"] == 2
    good = run_task(Task("easy", 3, (("rate", 100.0),)))
    rep = stats.report([good, bad], 2, 2, None, 100.0, "easy")
    assert rep["errors"] == 1 and rep["reached_ratio"] <= 0.5 and (2, "error") in rep["failed_seeds"]
    assert rep["min_clearance_m"] == good["min_clearance_m"] and "ERRORS 1" in stats.format_report(rep)
    head, _, row = stats.sweep_table([({"rate": 100.0}, rep)], ["rate"]).splitlines()
    cols = [c.strip() for c in head.strip("|").split("|")]
    assert [c.strip() for c in row.strip("|").split("|")][cols.index("errors")] == "1"


def test_an_engine_that_fails_mid_campaign_keeps_the_rows_and_exits_1(tmp_path, monkeypatch, capsys):
    """A Dask worker lost for good raises out of the engine (KilledWorker): rows kept, resume printed."""
    from hil.campaign import cli

    class Failing(SerialExecutor):
        def imap_unordered(self, fn, tasks):
            for i, t in enumerate(tasks):
                if i == 2:
                    raise RuntimeError("worker tcp://10.0.0.7:4242 lost")
                yield fn(t)
    monkeypatch.setattr(cli, "make_executor", lambda *a, **k: Failing())
    out = tmp_path / "c"
    assert cli.main(["--count", "4", "--rate", "20", "--out", str(out), "--progress", "none"]) == 1
    err = capsys.readouterr().err
    assert "the engine failed (RuntimeError: worker tcp://10.0.0.7:4242 lost)" in err and "--resume" in err
    with ResultStore(out) as st:
        assert st.count() == 2


def test_runtime_keys_are_sweepable_and_checked():
    assert parse_sweep(["runtime.stale_encoder_periods=2,5"])[0] == ("runtime.stale_encoder_periods", (2, 5))
    validate("easy", [{"rate": 100.0, "runtime.stale_encoder_periods": 5}])
    with pytest.raises(PointError, match="runtime.stale_encoder_periods"):
        validate("easy", [{"rate": 100.0, "runtime.stale_encoder_periods": 0}])
    with pytest.raises(PointError, match="unknown key"):
        parse_sweep(["base.profile=odrive"])


def test_on_a_terminal_the_campaign_draws_a_bar_with_eta_and_counts(tmp_path):
    """In a pty (one that reports no size, as some consoles do: tqdm would then draw nothing)."""
    import pty
    master, slave = pty.openpty()
    p = subprocess.Popen([sys.executable, "-m", "hil.campaign", "--count", "3", "--rate", "20", "--jobs", "1",
                          "--out", str(tmp_path / "c")], stdin=slave, stdout=slave, stderr=slave, close_fds=True,
                         cwd=tmp_path)
    os.close(slave)
    buf = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:   # EIO: the child closed the terminal
            break
        if not chunk:
            break
        buf += chunk
    assert p.wait(timeout=120) == 0
    os.close(master)
    text = buf.decode(errors="replace")
    # a bar frame, whatever its rate reads: "run/s", or "s/run" when a run takes over a second (a
    # loaded machine), or "?run/s" before the first
    frames = [f for f in text.replace("\r\n", "\n").replace("\n", "\r").split("\r")
              if "run/s" in f or "s/run" in f]
    assert frames and "3/3" in frames[-1] and "reached=" in frames[-1] and "<" in frames[-1], text


def test_sigterm_is_handled_as_ctrl_c_exit_143_rows_kept(tmp_path):
    """A batch scheduler (or systemd) stops a job with SIGTERM to the main process: the workers are
    stopped, every finished row is kept, the resume command is printed, exit 143."""
    out = tmp_path / "c"
    cmd = [sys.executable, "-m", "hil.campaign", "--count", "1000", "--rate", "10", "--jobs", "2", "--out", str(out),
           "--progress", "lines", "--progress-every", "0"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
                            start_new_session=True)
    seen = []
    for line in proc.stderr:
        seen.append(line)
        if line.startswith("progress: 2/"):
            break
    proc.send_signal(signal.SIGTERM)
    _, rest = proc.communicate(timeout=300)
    stderr = "".join(seen) + rest
    assert proc.returncode == 143, stderr
    assert "Traceback" not in stderr and "terminated (SIGTERM): " in stderr and "resume with:" in stderr
    kept = int(stderr.split("terminated (SIGTERM): ")[1].split(" of ")[0])
    with ResultStore(out) as st:
        assert len(list(st.rows())) == kept >= 2


def test_wilson_holds_the_rate_for_every_n_up_to_1000_at_none_and_all():
    """At k = 0 and k = n the formula's bound is 0 or 1 only up to rounding; the report's error bars
    (rate - lo, hi - rate) must never be negative."""
    for n in range(1, 1001):
        lo, hi = stats.wilson(n, n)
        assert hi == 1.0 and 0.0 < lo <= 1.0, n
        lo, hi = stats.wilson(0, n)
        assert lo == 0.0 and 0.0 <= hi < 1.0, n
        for k in (1, n // 2, n - 1):
            if 0 < k < n:
                lo, hi = stats.wilson(k, n)
                assert lo <= k / n <= hi, (k, n)


@pytest.mark.parametrize("outcome", ["reached", "timeout"])
def test_the_feature_chart_draws_when_every_world_has_the_same_outcome(tmp_path, outcome):
    from hil.campaign.figures import _features_png
    rows = [_row(s, outcome, tags=("hard", "gap", "wall")) for s in range(7)]
    _features_png(tmp_path / "f.png", rows)
    assert (tmp_path / "f.png").stat().st_size > 1000


@pytest.mark.parametrize("tags", [["walls"], ["walls", "gap", "pocket", "corridor"]])
def test_the_feature_chart_legend_does_not_cover_its_title(tags):
    """Issue 26 #6: the legend (one row above the axes) and the title do not overlap."""
    import matplotlib.pyplot as plt

    from hil.campaign.figures import _features_fig
    rows = [{"tags": tags[: 1 + i % len(tags)], "outcome": o} for i, o in enumerate(["reached"] * 9 + ["timeout"])]
    fig = _features_fig(rows)
    try:
        fig.canvas.draw()
        r = fig.canvas.get_renderer()
        ax = fig.axes[0]
        legend, title = ax.get_legend().get_window_extent(r), ax.title.get_window_extent(r)
        assert not legend.overlaps(title), (legend, title)
        assert legend.y1 <= title.y0 + 0.5
    finally:
        plt.close(fig)
