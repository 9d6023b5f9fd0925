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

#: a person walking fast (1.44 m/s) at the robot as it starts: contact within 2 s, whatever the robot does
#: (a forged WHEEL_CMD no longer makes a collision: lcnav's base latches on a second sender, issue 30 #3)
CHASE = """name = "chase"
[start]
x = 0.0
y = 0.0
theta = 0.0
[target]
x = 5.5
y = 5.0
radius = 0.1
[[obstacle]]
x = 3.0
y = 3.1
radius = 0.45
[[mover]]
x = 3.0
y = 2.0
radius = 0.3
vx = -1.2
vy = -0.8
"""


@pytest.fixture
def chase(tmp_path):
    p = tmp_path / "chase.toml"
    p.write_text(CHASE)
    return p


def last_row_clearance(text: str, sc) -> float:
    """The last row's clearance to the static world and to each mover where the trace has it then."""
    rows = list(csv.DictReader(io.StringIO(text)))
    last = rows[-1]
    x, y = float(last["x_m"]), float(last["y_m"])
    r = sc.robot.robot_radius_m
    clr = sc.world.clearance(x, y, r)
    for i, m in enumerate(sc.world.movers):
        mx, my = float(last[f"mover{i}_x_m"]), float(last[f"mover{i}_y_m"])
        clr = min(clr, ((x - mx) ** 2 + (y - my) ** 2) ** 0.5 - r - m.radius)
    return clr


def test_the_trace_of_a_collision_ends_at_the_contact_pose(chase):
    sc = load_scenario(chase)
    run = run_closed_loop(sc, controller_params(sc))
    assert run.outcome == "collision" and run.collision["mover"] == 0
    text = trace_csv(run.rows)
    clr = last_row_clearance(text, sc)
    assert clr < 0.0
    assert clr == pytest.approx(run.min_clearance_m, abs=1e-6)   # the trace's minimum is the summary's
    assert float(text.splitlines()[-1].split(",")[0]) == pytest.approx(run.time_s)


def test_sil_collision_trace_ends_at_the_contact_pose(tmp_path, chase):
    from tests.test_sil import _netns_ok
    if not _netns_ok():
        pytest.skip("cannot create a private network namespace (unshare -n)")
    out = tmp_path / "sil"
    r = subprocess.run([sys.executable, "-m", "hil.sil", str(chase), "--bus", "udp_multicast", "--mode", "realtime",
                        "--out", str(out)], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["outcome"] == "collision"
    clr = last_row_clearance((out / "trace.csv").read_text(), load_scenario(chase))
    assert clr < 0.0 and clr == pytest.approx(s["min_clearance_m"], abs=1e-6)
