"""Every numeric CLI value in every tool is checked: exit 2 with a message naming the option, no traceback;
an --out that cannot be written: exit 2, nothing written."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAPER = str(ROOT / "hil" / "scenarios" / "paper.toml")
BUS = ["-i", "virtual", "-c", "cli-values"]

CASES = [
    ("firmware_py", [*BUS, "--start", "0", "0", "inf"], "--start"),
    ("firmware_py", [*BUS, "--start", "0", "nan", "0"], "--start"),
    ("firmware_py", [*BUS, "--goal", "inf", "0", "0.1"], "--goal"),
    ("firmware_py", [*BUS, "--goal", "1e12", "0", "0.1"], "--goal"),
    ("firmware_py", [*BUS, "--goal", "30", "0", "0.1"], "goal_max_distance_m"),
    ("firmware_py", [*BUS, "--goal", "1", "nan", "0.1"], "--goal"),
    ("firmware_py", [*BUS, "--goal", "1", "0", "0"], "goal_radius_range_m"),
    ("firmware_py", [*BUS, "--idle-exit", "nan"], "--idle-exit"),
    ("firmware_py", [*BUS, "--rate", "0"], "--rate"),
    ("firmware_py", [*BUS, "--rate", "-5"], "--rate"),
    ("firmware_py", [*BUS, "--max-ticks", "-1"], "--max-ticks"),
    ("firmware_py", [*BUS, "--priority", "100"], "--priority"),
    ("firmware_py", [*BUS, "--spin-us", "-1"], "--spin-us"),
    ("firmware_py", [*BUS, "--base", "segway"], "--base"),
    ("plant_sim", [PAPER, *BUS, "--rate", "0"], "--rate"),
    ("plant_sim", [PAPER, *BUS, "--time-limit", "0"], "--time-limit"),
    ("plant_sim", [PAPER, *BUS, "--time-limit", "-3"], "--time-limit"),
    ("plant_sim", [PAPER, *BUS, "--cmd-timeout", "0"], "--cmd-timeout"),
    ("plant_sim", [PAPER, *BUS, "--emulation", "watchdog_timeout_s=-1"], "watchdog_timeout_s"),
    ("plant_sim", [PAPER, *BUS, "--emulation", "nonsense"], "--emulation"),
    ("hil.sil", [PAPER, "--rate", "0"], "--rate"),
    ("hil.sil", [PAPER, "--time-limit", "0"], "--time-limit"),
    ("hil.sil", [PAPER, "--kill-controller-after", "nan"], "--kill-controller-after"),
    ("hil.sil", [PAPER, "--faults", "drop:p=7"], "p"),
    ("hil.closed_loop", [PAPER, "--rate", "0"], "--rate"),
    ("hil.closed_loop", [PAPER, "--time-limit", "-3"], "--time-limit"),
    ("hil.closed_loop", [PAPER, "--faults", "explode:p=1"], "unknown fault kind"),
    ("hil.paper_figures", ["--rate", "0"], "--rate"),
    ("hil.campaign", ["--jobs", "0"], "--jobs"),
    ("hil.campaign", ["--count", "0"], "--count"),
    ("hil.campaign", ["--rate", "0"], "--rate"),
    ("hil.campaign", ["--family", "rooms"], "--family"),
    ("hil.campaign", ["--sweep", "controller.speed=1,2"], "controller.speed"),
    ("hil.campaign", ["--sweep", "controller.gain=constant,fast"], "controller.gain"),
    ("hil.campaign", ["--sweep", "controller.v_max_m_s=0.3,abc"], "controller.v_max_m_s"),
    ("hil.campaign", ["--set", "rate"], "--set"),
    ("hil.campaign", ["--progress-every", "-1"], "--progress-every"),
    ("hil.replay", ["hard:1", "--out", "x.html", "--rate", "0"], "--rate"),
    ("hil.timing", ["--rate", "0"], "--rate"),
    ("hil.timing", ["--duration", "0"], "--duration"),
    ("hil.probe", [*BUS, "--rate", "0"], "--rate"),
    ("hil.probe", [*BUS, "--duration", "inf"], "--duration"),
    ("hil.profile", ["step", "--repeat", "0"], "--repeat"),
    ("hil.profile", ["loop", "--family", "hard", "--count", "0"], "--count"),
    ("hil.profile", ["loop", "--rate", "0"], "--rate"),
    ("hil.profile", ["step", "--family", "hard"], "--family"),
    ("can_db", ["busload", "--rate", "0"], "--rate"),
    ("can_db", ["busload", "--bitrate", "-1"], "--bitrate"),
    ("can_db", ["busload", "--budget", "2"], "--budget"),
    ("hil.buslog", ["record", *BUS, "--out", "x.log", "--rcvbuf", "-1"], "--rcvbuf"),
    ("hil.faults", ["campaign", "--out", "o", "--jobs", "0"], "--jobs"),
]


def run(module, args, cwd):
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True, cwd=cwd, timeout=120)


@pytest.mark.parametrize("module,args,name", CASES, ids=[f"{m}:{' '.join(a[-2:])}" for m, a, _ in CASES])
def test_bad_values_exit_2_naming_the_option(tmp_path, module, args, name):
    r = run(module, args, tmp_path)
    assert r.returncode == 2, r.stdout + r.stderr
    assert name in r.stderr and "Traceback" not in r.stderr, r.stderr


@pytest.mark.parametrize("module,args", [
    ("hil.closed_loop", [PAPER]), ("hil.sil", [PAPER]), ("hil.paper_figures", []), ("hil.campaign", ["--count", "1"]),
    ("hil.timing", ["--duration", "1"]), ("hil.faults", ["campaign"]), ("plant_sim", [PAPER, *BUS])])
def test_an_out_that_cannot_be_written_exits_2_and_writes_nothing(tmp_path, module, args):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    for out in (blocker, blocker / "sub"):
        r = run(module, [*args, "--out", str(out)], tmp_path)
        assert r.returncode == 2, r.stdout + r.stderr
        assert "--out" in r.stderr and "Traceback" not in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]
