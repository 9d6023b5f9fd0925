"""Scripted pass/fail timing checks on a real bus (not part of the default test run).

    pytest hil/test_timing_checks.py --can-interface socketcan --can-channel vcan0 [--timing-rate 1000 --timing-rt]
        [--timing-thresholds my_rig.toml] [--timing-gross-only]

Runs ``python -m hil.timing`` once and checks its report against the thresholds file; every
figure is printed whether it passes or not.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

ROOT = Path(__file__).resolve().parents[1]
KNOWN = {"max_period_jitter_p99_us", "max_latency_p99_us", "max_overruns", "max_exec_p99_us", "max_rss_mb",
         "min_command_ratio"}


@pytest.fixture(scope="session")
def thresholds(timing_options):
    path = Path(timing_options.getoption("--timing-thresholds") or Path(__file__).with_name("timing_thresholds.toml"))
    data = tomllib.loads(path.read_text())
    unknown = set(data) - KNOWN
    if unknown:
        pytest.fail(f"{path}: unknown threshold(s): {', '.join(sorted(unknown))} (known: {', '.join(sorted(KNOWN))})")
    return data


@pytest.fixture(scope="session")
def report(timing_options, tmp_path_factory):
    iface = timing_options.getoption("--can-interface")
    if iface is None:
        pytest.skip("timing checks need a bus: pass --can-interface and --can-channel (or --can-interface auto)")
    out = Path(timing_options.getoption("--timing-out") or tmp_path_factory.mktemp("timing"))
    cmd = [sys.executable, "-m", "hil.timing", "--out", str(out), "--rate", str(timing_options.getoption("--timing-rate")),
           "--duration", str(timing_options.getoption("--timing-duration"))]
    if iface != "auto":
        ch = timing_options.getoption("--can-channel")
        if ch is None:
            pytest.fail("--can-channel is needed with --can-interface")
        cmd += ["-i", iface, "-c", ch]
    if timing_options.getoption("--can-bitrate"):
        cmd += ["-b", str(timing_options.getoption("--can-bitrate"))]
    if timing_options.getoption("--timing-rt"):
        cmd.append("--rt")
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=timing_options.getoption("--timing-duration") + 180)
    print(r.stdout)
    assert r.returncode == 0, f"hil.timing failed ({r.returncode}): {r.stderr}"
    rep = json.loads((out / "report.json").read_text())
    rep["_gross_only"] = timing_options.getoption("--timing-gross-only")
    return rep


def check(rep, name, measured, limit, ok):
    print(f"{name}: measured {measured}, threshold {limit}")
    if rep["_gross_only"]:
        pytest.skip(f"gross-only mode: {name} measured {measured} (threshold {limit}) not asserted")
    assert ok, f"{name}: measured {measured} exceeds threshold {limit}"


def test_gross_command_frames_are_sent(report, thresholds):
    o = report["observed"]
    expected = o["window_s"] * report["rate_hz"]
    print(f"commands {o['commands']} in {o['window_s']} s (expected ~{expected:.0f})")
    assert o["commands"] > 0, "no WHEEL_CMD frames at all"
    if not report["_gross_only"]:
        assert o["commands"] >= thresholds["min_command_ratio"] * expected


def test_gross_controller_did_not_crash(report):
    assert report["controller"]["rc"] == 0 and report["controller"]["stats"] is not None


def test_period_jitter(report, thresholds):
    v = report["observed"]["period"]["jitter_us"]["p99"]
    check(report, "period jitter p99 [us]", v, thresholds["max_period_jitter_p99_us"],
          v is not None and v <= thresholds["max_period_jitter_p99_us"])


def test_latency(report, thresholds):
    v = report["observed"]["latency_us"]["p99"]
    check(report, "input->output latency p99 [us]", v, thresholds["max_latency_p99_us"],
          v is not None and v <= thresholds["max_latency_p99_us"])


def test_overruns(report, thresholds):
    v = report["observed"]["period"]["overruns_observed"]
    check(report, "overruns observed", v, thresholds["max_overruns"], v <= thresholds["max_overruns"])


def test_execution_time(report, thresholds):
    v = report["controller"]["stats"]["exec"]["p99_us"]
    check(report, "execution time p99 [us]", v, thresholds["max_exec_p99_us"], v <= thresholds["max_exec_p99_us"])


def test_rss(report, thresholds):
    v = report["controller"]["rss_mb_end"]
    check(report, "controller RSS [MB]", v, thresholds["max_rss_mb"], v is not None and v <= thresholds["max_rss_mb"])
