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
import time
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
    (out / "hil_sil.stderr").write_text(r.stderr)
    return json.loads((out / "summary.json").read_text()), out


def _status_ticks(log: Path) -> list[int]:
    from can_db.codec import Codec, CtrlStatus
    codec = Codec()
    ticks = [codec.decode(m).tick for m in can.LogReader(str(log)) if m.arbitration_id == codec.frame_id("CTRL_STATUS")]
    assert all(isinstance(t, int) for t in ticks)
    return ticks   # the scenarios end before tick 65536: no unwrapping needed


def assert_log_accounted(s: dict, out: Path, n_ticks: int) -> set[int]:
    """Whatever the machine's load did to the recorder: the log's account adds up, and the ticks it
    says are missing are exactly those without a CTRL_STATUS in the log. Returns the logged ticks."""
    log = s["sil"]["bus_log"]
    for k, n in log["expected_by_id"].items():
        assert log["logged_by_id"].get(k, 0) + log["missing_by_id"].get(k, 0) == n, k
    assert log["unclaimed_by_id"] == {}
    assert log["log_frames_expected"] == sum(log["expected_by_id"].values())
    assert log["log_frames_missing"] == sum(log["missing_by_id"].values())
    assert log["complete"] == (log["log_frames_missing"] == 0)
    present = set(_status_ticks(out / "bus.log"))
    reported = {k for a, b in log["missing_controller_ticks"] for k in range(a, b + 1)}
    assert present.isdisjoint(reported) and present | reported == set(range(n_ticks))
    return present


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
    # every tick's command went out (+ the zero command at exit; a resent reply adds more)
    assert s["sil"]["bus_log"]["expected_by_id"]["0x100"] >= len(ref.rows) + 1
    # the bus log is candump format, readable by python-can, and the figures were redrawn from it
    frames = list(can.LogReader(str(out / "bus.log")))
    assert len(frames) == s["sil"]["bus_log"]["frames"]
    assert (out / "bus_lyapunov.png").exists() and (out / "bus_trajectory.png").exists()
    present = assert_log_accounted(s, out, len(ref.rows))
    # ...and the bus alone carries the figures' data: V (= ThetaTilde^2 / 2) and k1 of every tick it has
    from hil.buslog import read_bus_log
    bt = read_bus_log(out / "bus.log")
    if s["sil"]["bus_log"]["complete"]:
        assert bt.tick == list(range(len(ref.records)))
        # issue 26 #6: the bus trajectory marks the switches as Fig. 5 does, one per switch
        from hil.sil import switch_points_from_bus
        assert len(switch_points_from_bus(bt)) == len(ref.summary()["switches"]) > 0
    else:
        print(f"bus log incomplete on this run: {s['sil']['bus_log']['missing_by_id']}")
        assert set(bt.tick) <= present
    for k, V, k1 in zip(bt.tick, bt.V, bt.k1):
        rec = ref.records[k]
        assert abs(V - rec.V) <= 0.5e-4 * abs(rec.theta_tilde) + 1e-8 and abs(k1 - rec.k1) <= 0.01 + 1e-9


@pytest.mark.parametrize("bus", [UDP, VCAN])
@pytest.mark.parametrize("profile", ["odrive", "agilex"])
def test_lockstep_over_each_base_protocol_equals_the_in_process_loop(tmp_path, bus, profile):
    """No SYNC in these protocols: the emulated base steps on the controller's CTRL_STATUS of each tick
    (our harness frame, sent after the command frames), so lockstep needs nothing from the device's protocol."""
    s, out = sil(tmp_path, "paper", bus, "--base", profile)
    sc = load_scenario(SCEN / "paper.toml")
    import dataclasses
    from firmware_py.params import params_from_tables
    params = params_from_tables(base=controller_params(sc), base_table={"profile": profile})
    ref = run_closed_loop(dataclasses.replace(sc, base=params.base), params)
    assert (out / "trace.csv").read_text() == trace_csv(ref.rows)
    assert s["outcome"] == ref.outcome == "reached" and s["min_clearance_m"] > 0.05
    assert_log_accounted(s, out, len(ref.rows))


@pytest.mark.parametrize("bus", [UDP, VCAN])
def test_a_recorder_that_cannot_keep_up_is_reported_and_the_run_does_not_depend_on_it(tmp_path, bus):
    """The recorder is stopped for the whole run with the kernel's smallest buffer: nearly everything
    is lost, deterministically. The run is unaffected; the loss is counted, located and said."""
    out = tmp_path / "stalled"
    r = subprocess.run([sys.executable, "-m", "hil.sil", str(SCEN / "paper.toml"), "--bus", bus, "--out", str(out),
                        "--stall-logger", "100000", "--log-rcvbuf", "0"], capture_output=True, text=True, cwd=ROOT,
                       timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    s = json.loads((out / "summary.json").read_text())
    sc = load_scenario(SCEN / "paper.toml")
    ref = run_closed_loop(sc, controller_params(sc))
    assert (out / "trace.csv").read_text() == trace_csv(ref.rows) and s["outcome"] == "reached"
    log = s["sil"]["bus_log"]
    assert not log["complete"] and log["log_frames_missing"] > 0.9 * log["log_frames_expected"]
    assert "bus log INCOMPLETE" in r.stdout and "INCOMPLETE" in r.stdout.splitlines()[-1]
    assert_log_accounted(s, out, len(ref.rows))
    from hil.buslog import main as buslog_main
    assert buslog_main(["check", str(out)]) == 1   # the stand-alone check agrees


#: realtime on vcan0 runs in the one-vCPU VM: both nodes on one CPU at 100 Hz did not fit a host
#: 2.3x slower than 4 hours before (2026-12-24: realtime paper step p50 312 us against 135 us; the
#: controller held by its overload fault, a timeout in 141.5 s). What these cases test is the
#: SocketCAN path, not the rate: 20 Hz there, as the flood test (test_filters_flood)
VM_RATE = ("--rate", "20")


def _vm_rate(bus: str) -> tuple[str, ...]:
    """The rate flags for ``bus`` (a test receives the string, not the ``pytest.param`` VCAN: comparing
    with VCAN was never true, and the CI run of 068e5f1 ran vcan0 at 100 Hz again)."""
    return VM_RATE if bus == "vcan0" else ()


@pytest.mark.parametrize("bus", [UDP, VCAN])
def test_realtime_sil_reaches_the_target(tmp_path, bus):
    s, out = sil(tmp_path, "paper", bus, "--mode", "realtime", *_vm_rate(bus))
    assert s["rate_hz"] == (20.0 if bus == "vcan0" else 100.0), s["rate_hz"]
    assert s["outcome"] == "reached"
    # issue 26 #4: a run of 21 s simulated (>= 21 s wall in real time) says how far it is every 10 s
    lines = [ln for ln in (out / "hil_sil.stderr").read_text().splitlines() if ln.startswith("sil: running, ")]
    assert len(lines) >= 2 and int(lines[-1].split(", ")[2].split()[0]) > 0, lines
    print(f"realtime SIL: controller says {s['sil']['controller_stderr']}")


@pytest.mark.parametrize("bus", [UDP, VCAN])
def test_plant_stops_when_the_controller_is_killed(tmp_path, bus):
    """The kill is 5 s of wall time after the plant started, the run 10 simulated s: with 3 s of 6, the
    one-vCPU VM beside two busy cores (real-time factor 0.63) had not started driving when the
    controller died, and the robot's not having moved failed the test, not the plant's reaction."""
    s, out = sil(tmp_path, "paper", bus, "--mode", "realtime", "--time-limit", "10", "--kill-controller-after", "5",
                 *_vm_rate(bus))
    assert s["outcome"] == "timeout" and s["sil"]["cmd_timeouts"] >= 1
    rows = list(csv.DictReader((out / "truth.csv").open()))
    end = float(rows[-1]["t_s"])
    tail = [r for r in rows if float(r["t_s"]) >= end - 1.0]   # the last simulated second: the wheels are
    # stopped, the robot does not move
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


@pytest.mark.parametrize("bus", [UDP, VCAN])
def test_lockstep_with_a_dead_controller_ends_as_controller_lost_with_its_outputs(tmp_path, bus):
    """Before, --kill-controller-after in lockstep hung for ever and left no summary.json."""
    t0 = time.monotonic()
    # at 1 kHz the lockstep run lasts ~10x longer in wall time than at 100 Hz: the kill lands mid-run on a
    # fast machine too (at 100 Hz a run of 1.1 s could end before it)
    s, out = sil(tmp_path, "paper", bus, "--rate", "1000", "--kill-controller-after", "1")
    assert s["outcome"] == "controller_lost" and time.monotonic() - t0 < 120
    assert (out / "trace.csv").read_text().startswith("t_s,") and len((out / "trace.csv").read_text().splitlines()) > 10


@pytest.mark.parametrize("bus", [UDP, VCAN])
def test_lockstep_with_a_dead_plant_the_controller_exits_by_itself_and_says_why(tmp_path, bus):
    s, out = sil(tmp_path, "paper", bus, "--rate", "1000", "--kill-plant-after", "1")   # mid-run (above)
    assert s["outcome"] == "plant_lost"
    stats = s["sil"]["controller_stats"]
    assert stats is not None and stats["end_reason"].startswith("base lost") and s["sil"]["controller_rc"] == 0
    assert len((out / "controller.csv").read_text().splitlines()) > 10
