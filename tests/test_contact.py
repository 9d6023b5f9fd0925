"""A run that ends in contact: the trace itself shows the contact (issue 11, item 7)."""

import csv
import io
import json
import subprocess
import sys
from pathlib import Path

import pytest

from hil.loop import controller_params, run_closed_loop, trace_csv
from plant_sim import load_scenario

ROOT = Path(__file__).resolve().parents[1]

GAP = ROOT / "hil" / "scenarios" / "gap.toml"
#: forged wheel commands at 12 rad/s after each of the controller's (no key): the base drives into the pair
FORGE = "forge:msg=WHEEL_CMD,at=3,for=5,after=1,left=12,right=12;seed=0"


def last_row_clearance(text: str, sc) -> float:
    rows = list(csv.DictReader(io.StringIO(text)))
    x, y = float(rows[-1]["x_m"]), float(rows[-1]["y_m"])
    return sc.world.clearance(x, y, sc.robot.robot_radius_m)


def test_the_trace_of_a_collision_ends_at_the_contact_pose():
    sc = load_scenario(GAP)
    run = run_closed_loop(sc, controller_params(sc), faults=FORGE, fault_seed=0)
    assert run.outcome == "collision"
    text = trace_csv(run.rows)
    clr = last_row_clearance(text, sc)
    assert clr < 0.0
    assert clr == pytest.approx(run.min_clearance_m, abs=1e-6)   # the trace's minimum is the summary's
    assert float(text.splitlines()[-1].split(",")[0]) == pytest.approx(run.time_s)


def test_sil_collision_trace_ends_at_the_contact_pose(tmp_path):
    from tests.test_sil import _netns_ok
    if not _netns_ok():
        pytest.skip("cannot create a private network namespace (unshare -n)")
    out = tmp_path / "sil"
    # the forwarder's fault times are wall seconds since it started, while the robot's progress
    # depends on the CPU the processes get: a 5 s forgery on a loaded machine can end before the robot
    # reaches the obstacle (the probable cause of a timeout seen once under load, issue 26 #5; not
    # reproduced here). Forged until the contact, the outcome no longer depends on how far it got.
    r = subprocess.run([sys.executable, "-m", "hil.sil", str(GAP), "--bus", "udp_multicast", "--mode", "realtime",
                        "--faults", FORGE.replace("for=5", "for=60"),
                        "--out", str(out)], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["outcome"] == "collision"
    clr = last_row_clearance((out / "trace.csv").read_text(), load_scenario(GAP))
    assert clr < 0.0 and clr == pytest.approx(s["min_clearance_m"], abs=1e-6)
