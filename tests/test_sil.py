"""SIL: two processes on a real bus. Two tiers, same tests:

- udp_multicast inside a private network namespace the launcher creates (wherever ``unshare -n``
  works: root, or user namespaces);
- SocketCAN vcan0 (marked ``socketcan``): wherever vcan0 exists (``ip link add vcan0 type vcan``);
  CI runs this tier inside the vcan VM (``.ci/run``), since the host kernel has no AF_CAN.
"""

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import can
import pytest

from hil.loop import controller_params, run_closed_loop, trace_csv
from hil.sil import socketcan_available
from plant_sim import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SCEN = ROOT / "hil" / "scenarios"


def _netns_ok() -> bool:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return False
    return any(subprocess.run(["unshare", *f, "true"], capture_output=True).returncode == 0 for f in (["-n"], ["-r", "-n"]))


UDP = pytest.param("udp_multicast", marks=pytest.mark.skipif(not _netns_ok(), reason="cannot create a private "
                                                                                      "network namespace (unshare -n)"))
VCAN = pytest.param("vcan0", marks=[pytest.mark.socketcan, pytest.mark.skipif(
    not socketcan_available("vcan0"), reason="no SocketCAN vcan0 here (the host kernel has no AF_CAN); "
                                             "CI runs this tier in the vcan VM")])


def sil(tmp_path: Path, scenario: str, bus: str, *extra: str) -> tuple[dict, Path]:
    out = tmp_path / f"sil-{scenario}-{bus}"
    r = subprocess.run([sys.executable, "-m", "hil.sil", str(SCEN / f"{scenario}.toml"), "--bus", bus,
                        "--out", str(out), *extra], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    print(r.stdout.strip())
    return json.loads((out / "summary.json").read_text()), out


@pytest.mark.parametrize("bus", [UDP, VCAN])
@pytest.mark.parametrize("scenario", ["paper", "gap", "corridor"])
def test_lockstep_over_the_bus_equals_the_in_process_loop(tmp_path, bus, scenario):
    s, out = sil(tmp_path, scenario, bus)
    sc = load_scenario(SCEN / f"{scenario}.toml")
    ref = run_closed_loop(sc, controller_params(sc))
    assert (out / "trace.csv").read_text() == trace_csv(ref.rows)
    assert s["outcome"] == ref.outcome == "reached"
    assert s["switches"] == ref.summary()["switches"]
    assert s["sil"]["cmd_e2e_errors"] == 0 and s["sil"]["cmd_timeouts"] == 0
    cs = s["sil"]["controller_stats"]
    assert cs["malformed"] == 0 and cs["e2e_errors"] == 0 and cs["ticks"] == len(ref.rows)
    # the bus log is candump format, readable by python-can, and the figures were redrawn from it
    frames = list(can.LogReader(str(out / "bus.log")))
    assert len(frames) == s["sil"]["bus_log"]["frames"] > 1000
    assert (out / "bus_lyapunov.png").exists() and (out / "bus_trajectory.png").exists()
    # ...and the bus alone carries the figures' data: every tick's V (= ThetaTilde^2 / 2) and k1
    from hil.buslog import read_bus_log
    bt = read_bus_log(out / "bus.log")
    assert bt.tick == list(range(len(ref.records)))
    for rec, V, k1 in zip(ref.records, bt.V, bt.k1):
        assert abs(V - rec.V) <= 0.5e-4 * abs(rec.theta_tilde) + 1e-8 and abs(k1 - rec.k1) <= 0.01 + 1e-9


@pytest.mark.parametrize("bus", [UDP, VCAN])
def test_realtime_sil_reaches_the_target(tmp_path, bus):
    s, out = sil(tmp_path, "paper", bus, "--mode", "realtime")
    assert s["outcome"] == "reached"
    print(f"realtime SIL: controller says {s['sil']['controller_stderr']}")


@pytest.mark.parametrize("bus", [UDP, VCAN])
def test_plant_stops_when_the_controller_is_killed(tmp_path, bus):
    s, out = sil(tmp_path, "paper", bus, "--mode", "realtime", "--time-limit", "6", "--kill-controller-after", "3")
    assert s["outcome"] == "timeout" and s["sil"]["cmd_timeouts"] >= 1
    rows = list(csv.DictReader((out / "truth.csv").open()))
    tail = rows[-100:]   # the last simulated second: the wheels are stopped, the robot does not move
    assert max(float(r["x_m"]) for r in tail) - min(float(r["x_m"]) for r in tail) < 1e-3
    assert max(float(r["y_m"]) for r in tail) - min(float(r["y_m"]) for r in tail) < 1e-3
    moved = ((float(rows[-1]["x_m"]) - float(rows[0]["x_m"])) ** 2 + (float(rows[-1]["y_m"]) - float(rows[0]["y_m"])) ** 2)
    assert moved > 0.1 ** 2   # it did drive before the kill
    states = [m.data[0] & 3 for m in can.LogReader(str(out / "bus.log")) if m.arbitration_id == 0x400]
    assert 1 in states        # BASE_STATUS reported CMD_TIMEOUT


@pytest.mark.parametrize("bus", [UDP, VCAN])
def test_sigterm_sends_a_zero_command_before_exit(tmp_path, bus):
    s, out = sil(tmp_path, "paper", bus, "--mode", "realtime", "--time-limit", "4", "--kill-controller-after", "2",
                 "--kill-signal", "TERM")
    cmds = [m for m in can.LogReader(str(out / "bus.log")) if m.arbitration_id == 0x100]
    from can_db.codec import Codec
    last = Codec().decode(cmds[-1])
    assert (last.left_rad_s, last.right_rad_s) == (0.0, 0.0)
    assert s["sil"]["controller_rc"] == 0
