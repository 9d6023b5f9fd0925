"""SocketCAN features the product relies on, on a real vcan0 (tier 'socketcan'; CI runs it in the vcan VM)."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from can_db.codec import Codec, Encoders, WheelCmd
from can_db.link import BusLink
from firmware_py import Params
from firmware_py.node import ControllerNode
from hil.sil import socketcan_available

pytestmark = [pytest.mark.socketcan, pytest.mark.skipif(
    not socketcan_available("vcan0"), reason="no SocketCAN vcan0 here (the host kernel has no AF_CAN); "
                                             "CI runs this tier in the vcan VM")]
ROOT = Path(__file__).resolve().parents[1]


def test_controller_filters_drop_frames_it_does_not_consume_in_the_kernel():
    node = ControllerNode(Params(), 0.01)
    codec = Codec()
    with can.Bus(interface="socketcan", channel="vcan0") as tx, \
            can.Bus(interface="socketcan", channel="vcan0", receive_own_messages=False) as rx:
        assert BusLink(rx).use_kernel_filters(node.listen_ids)   # SocketCAN filters in the kernel
        rx.send(codec.encode(WheelCmd(0.5, 0.5)))                 # its own: never given back to it
        tx.send(can.Message(arbitration_id=0x555, data=b"\x00", is_extended_id=False))
        tx.send(codec.encode(WheelCmd(1.0, 1.0)))                 # another node on its command ID: seen
        t0 = time.time()
        tx.send(codec.encode(Encoders(1, 2)))
        got = [m for m in iter(lambda: rx.recv(0.2), None)]
        t1 = time.time()
    assert [m.arbitration_id for m in got] == [0x100, 0x200]
    # kernel receive timestamps (SO_TIMESTAMP): after the send, before we read it
    assert t0 <= got[1].timestamp <= t1


def test_bus_recorder_stopped_during_a_burst_still_logs_every_frame(tmp_path):
    """The recorder's enlarged kernel buffer holds a 20k-frame burst sent while the recorder is not
    running at all (SIGSTOP); with the default buffer about a fifth of such a burst is lost."""
    log = tmp_path / "bus.log"
    rec = subprocess.Popen([sys.executable, "-m", "hil.buslog", "record", "-i", "socketcan", "-c", "vcan0",
                            "--out", str(log)], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        ready = rec.stdout.readline()
        assert ready.startswith("READY"), ready
        assert json.loads(ready[5:])["rcvbuf_bytes"] >= 32 << 20
        rec.send_signal(signal.SIGSTOP)
        n = 20000
        with can.Bus(interface="socketcan", channel="vcan0") as tx:
            for i in range(n):
                while True:
                    try:
                        tx.send(can.Message(arbitration_id=0x123, data=i.to_bytes(4, "little"), is_extended_id=False))
                        break
                    except can.CanOperationError:   # ENOBUFS: the sender's own queue is full; pace it
                        time.sleep(0.001)
        rec.send_signal(signal.SIGCONT)
        rec.send_signal(signal.SIGTERM)
        out, _ = rec.communicate(timeout=120)
    finally:
        if rec.poll() is None:
            rec.kill()
    info = json.loads(out.strip().splitlines()[-1])
    frames = list(can.LogReader(str(log)))
    assert info["frames"] == len(frames) == n
    assert [int.from_bytes(m.data, "little") for m in frames] == list(range(n))


def test_plant_filters_drop_frames_it_does_not_consume_in_the_kernel():
    from plant_sim import load_scenario
    from plant_sim.node import PlantNode
    plant = PlantNode(load_scenario(ROOT / "hil" / "scenarios" / "paper.toml"), 0.01)
    codec = Codec()
    with can.Bus(interface="socketcan", channel="vcan0") as tx, can.Bus(interface="socketcan", channel="vcan0") as rx:
        assert BusLink(rx).use_kernel_filters(plant.listen_ids)
        tx.send(can.Message(arbitration_id=0x000, data=b"\x00" * 8, is_extended_id=False))   # a flood's frame
        tx.send(codec.encode(Encoders(1, 2)))
        tx.send(codec.encode(WheelCmd(1.0, 1.0)))
        got = [m.arbitration_id for m in iter(lambda: rx.recv(0.2), None)]
    assert got == [0x100]


def _wait_for_driving(frame_id: int, timeout_s: float, *also: int) -> bool:
    """True once the controller's command frames (and every ID in ``also``) are on vcan0, whatever the
    machine's start-up took."""
    want = {frame_id, *also}
    with can.Bus(interface="socketcan", channel="vcan0") as bus:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            m = bus.recv(0.5)
            if m is not None:
                want.discard(m.arbitration_id)
                if not want:
                    return True
    return False


def _what_the_controller_saw(s: dict) -> str:
    """A run's outcome with what explains it: the summary's failure class, the controller's faults,
    overload and stall counters and its link, for a failure in CI where the run's files are gone."""
    c = s.get("sil", {}).get("controller_stats", {})
    keys = ("ticks", "overruns", "skipped", "overload_ticks", "missed_deadlines", "stale_samples", "faults_raised",
            "last_fault", "watchdog_ticks", "stalls", "longest_stall_s", "supervisor_held_s", "cornered_events",
            "end_reason", "link")
    return json.dumps({"outcome": s.get("outcome"), "time_s": s.get("time_s"), "final_distance_m": s.get("final_distance_m"),
                       "failure": s.get("failure"), "liveness": s.get("liveness"),
                       "real_time_factor": s.get("sil", {}).get("real_time_factor"),
                       "plant_late_periods": s.get("sil", {}).get("plant_late_periods"),
                       "controller": {k: c.get(k) for k in keys}}, default=str)


def test_both_processes_survive_the_interface_going_down_and_reach_the_goal(tmp_path):
    """`ip link set vcan0 down; sleep 3; ip link set vcan0 up` during a realtime run.

    Not on a fixed wall-clock schedule: on a loaded machine (the one-vCPU VM beside other work) the
    start-up once outlasted a fixed 8 s, the outage fell before the nodes were on the bus and none was
    seen; the outage comes 2 s after the first command frame. The time limit is generous for the
    same reason: a realtime run on a starved CPU loses periods, and what is asserted is surviving
    the outage, not the time to the goal.

    At 20 Hz, like the forwarder's test: once in CI (2026-12-24, a host slower than this one) the run at
    100 Hz ended in a timeout that the four tries here since (two with the host's cores busy) did not
    repeat; the one vCPU runs both nodes, and what is tested is the link's recovery, not the rate. A
    failure now says what the controller saw (faults, overload, stalls, link) instead of the outcome
    alone."""
    out = tmp_path / "down"
    proc = subprocess.Popen([sys.executable, "-m", "hil.sil", str(ROOT / "hil" / "scenarios" / "paper.toml"),
                             "--bus", "vcan0", "--mode", "realtime", "--rate", "20", "--time-limit", "300",
                             "--out", str(out)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert _wait_for_driving(Codec().frame_id("WHEEL_CMD"), 240.0), "no WHEEL_CMD on vcan0 within 240 s"
        time.sleep(2.0)   # a few seconds of driving
        subprocess.run(["ip", "link", "set", "vcan0", "down"], check=True)
        time.sleep(3.0)   # 1 s once fell, in CI, while the starved plant was not scheduled: no outage seen
        subprocess.run(["ip", "link", "set", "vcan0", "up"], check=True)
        stdout, stderr = proc.communicate(timeout=600)
    finally:
        subprocess.run(["ip", "link", "set", "vcan0", "up"])
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stdout + stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["outcome"] == "reached", _what_the_controller_saw(s)
    assert s["sil"]["controller_rc"] == 0 and s["sil"]["plant_rc"] == 0
    cl = s["sil"]["controller_stats"]["link"]
    pl = json.loads((out / "plant" / "summary.json").read_text())["link"]
    assert cl["outages"] >= 1 and pl["outages"] >= 1, (cl, pl)
    assert any("ENETDOWN" in k for k in cl["errors"]) and any("ENETDOWN" in k for k in pl["errors"])
    print(f"outage: controller down {cl['down_s']} s, errors {cl['errors']}; plant down {pl['down_s']} s")


def test_sil_through_the_fault_forwarder_vcan0_to_vcan1(tmp_path):
    """At 20 Hz: in the one-vCPU VM the controller, the plant and the Python forwarder between them do
    not all fit 100 Hz periods; the controller then stops for overload (it says so) and the run
    times out. 20 Hz leaves the forwarder room, which is what is tested here, not the rate. The time
    limit is generous as in the outage test: in CI (2026-12-25, the host 1.5x slower than that
    morning) the starved VM missed 344 of 2,612 periods even at 20 Hz, the controller stopped for the
    stale inputs (it said so, 117 s held by faults) and the default 141.5 s ran out."""
    out = tmp_path / "fwd"
    r = subprocess.run([sys.executable, "-m", "hil.sil", str(ROOT / "hil" / "scenarios" / "paper.toml"), "--bus", "vcan0",
                        "--mode", "realtime", "--rate", "20", "--time-limit", "300", "--faults", "drop:p=0.2;seed=1",
                        "--out", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["outcome"] == "reached", _what_the_controller_saw(s)
    assert s["sil"]["faults"]["counts"]["dropped"] > 300
    assert s["sil"]["controller_stats"]["lost_frames"] > 0
    assert s["sil"]["controller_stats"]["foreign_frames"] == 0   # the forwarder never echoes ours back


def test_a_flood_on_id_0x000_does_not_starve_either_loop(tmp_path):
    """Before, a flood on 0x000 starved the base's loop (23 ENCODERS in 5 s) while its BCM heartbeat
    said RUNNING. Now both nodes filter in the kernel (the flood never reaches their sockets) and
    drain at most 256 frames a tick. What is asserted is the mechanism, not a rate: the base's loop
    follows the wall clock (it integrates every period that passed), so how many frames it sends in a
    starved VM is the machine's figure, not the flood's.

    The flood starts once both nodes are sending (their filters are set before their loops start).
    It started at a fixed 5 s before: in a loaded VM one flood frame once reached the controller's
    socket between its bind and its filters, before it sent anything.

    At 20 Hz, like the other realtime runs of this tier: in CI (2026-12-24, a host about 2.8x slower
    per step than this one) the one vCPU did not fit both nodes' 100 Hz periods for the whole run,
    not only during the 6 s flood (5,162 overruns in 6,913 ticks, held by the overload fault for
    62.8 s, a timeout); what is tested is the kernel filter, not the rate."""
    import shutil
    if shutil.which("cangen") is None:
        pytest.skip("cangen (can-utils) not installed")
    out = tmp_path / "flood"
    proc = subprocess.Popen([sys.executable, "-m", "hil.sil", str(ROOT / "hil" / "scenarios" / "paper.toml"),
                             "--bus", "vcan0", "--mode", "realtime", "--rate", "20", "--time-limit", "300",
                             "--out", str(out)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    codec = Codec()
    assert _wait_for_driving(codec.frame_id("WHEEL_CMD"), 240.0, codec.frame_id("ENCODERS")), \
        "no WHEEL_CMD and ENCODERS on vcan0 within 240 s"
    flood = subprocess.Popen(["cangen", "vcan0", "-I", "000", "-L", "8", "-D", "r", "-g", "0.5"])
    try:
        time.sleep(6.0)
    finally:
        flood.terminate()
        flood.wait()
    stdout, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 0, stdout + stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["outcome"] == "reached", _what_the_controller_saw(s)
    plant = json.loads((out / "plant" / "summary.json").read_text())["link"]
    ctrl = s["sil"]["controller_stats"]["link"]
    assert "0x000" not in plant["rx_by_id"] and "0x000" not in ctrl["rx_by_id"]   # filtered in the kernel
    assert plant["tx_by_id"]["0x200"] > 0 and s["sil"]["bus_log"]["by_id"].get("0x000", 0) > 1000   # it flooded


def test_a_foreign_sender_on_vcan0_is_seen_and_the_odrive_base_is_stopped_then_brought_up_again(tmp_path):
    """Issue 25 #4 on a real bus: a second process sends Set_Input_Vel to both axes at 100 Hz for 2 s
    during a realtime ODrive run at 20 Hz; the controller sees every one, stops (IDLE) for the 2 s
    and the 1 s hold, then brings the axes up again and reaches the goal."""
    out = tmp_path / "foreign"
    forger = subprocess.Popen([sys.executable, "-c", FORGER, "8", "2"], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    r = subprocess.run([sys.executable, "-m", "hil.sil", str(ROOT / "hil" / "scenarios" / "paper.toml"), "--bus", "vcan0",
                        "--mode", "realtime", "--rate", "20", "--base", "odrive", "--out", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=600)
    sent = int(forger.communicate(timeout=60)[0].split()[-1])
    assert r.returncode == 0, r.stdout + r.stderr
    st = json.loads((out / "controller_stats.json").read_text())
    assert st["foreign_frames"] == 2 * sent and set(st["foreign_by_id"]) == {"0x00D", "0x02D"}
    assert 55 <= st["foreign_ticks"] <= 70                       # 3 s at 20 Hz
    assert json.loads((out / "summary.json").read_text())["outcome"] == "reached"
    assert "a second sender on the controller's IDs" in r.stdout


FORGER = """
import sys, time
import can
from can_db.bases import BaseConfig, build_database
from can_db.bases.odrive import OdSetInputVel
from can_db.codec import Codec
c = Codec(build_database(BaseConfig(profile="odrive")))
frames = [c.encode(OdSetInputVel("Left", 2.0)), c.encode(OdSetInputVel("Right", -2.0))]
bus = can.Bus(interface="socketcan", channel="vcan0")
time.sleep(float(sys.argv[1]))
t0, n = time.monotonic(), 0
while time.monotonic() - t0 < float(sys.argv[2]):
    for f in frames:
        bus.send(f)
    n += 1
    time.sleep(0.01)
bus.shutdown()
print(n)
"""


def test_error_frames_from_the_interface_reach_the_controller_and_stop_it():
    """Issue 34 #2 on a real vcan0: error frames (sent here by a raw socket, as a driver would report
    them) are received beside the kernel filters, decoded, counted; bus-off stops the controller
    (SAFE_STOP, CTRL_FAULT source 16) in the next tick; restarted + fresh feedback resumes it."""
    from can_db import errframe as ef
    from firmware_py import Mode
    from plant_sim import load_scenario
    from plant_sim.node import PlantNode
    from firmware_py.core.geometry import Pose
    from firmware_py.core.step import Target
    sc = load_scenario(ROOT / "hil" / "scenarios" / "paper.toml")
    node = ControllerNode(Params(), 0.01, start=Pose(*sc.start), target=Target(*sc.target))
    plant = PlantNode(sc, 0.01)
    with can.Bus(interface="socketcan", channel="vcan0") as tx, \
            can.Bus(interface="socketcan", channel="vcan0", receive_own_messages=False) as rx:
        link = BusLink(rx)
        assert link.use_kernel_filters(node.listen_ids)

        def period(extra=()):
            for m in [*plant.frames(), *extra]:
                tx.send(m)
            time.sleep(0.005)
            link.drain(node.receive)
            for m in node.tick():
                plant.receive(m)
            plant.advance()
            return node.records[-1]
        for _ in range(20):
            rec = period()
        assert rec.mode != Mode.SAFE_STOP
        rec = period([ef.error_frame(ef.CAN_ERR_BUSOFF)])
        assert rec.mode == Mode.SAFE_STOP and rec.fault_source == 16
        assert node.summary()["bus"]["error_frames"] == {"bus-off": 1}
        rec = period([ef.error_frame(ef.CAN_ERR_RESTARTED)])
        assert rec.mode == Mode.SAFE_STOP
        modes = [period().mode for _ in range(5)]
    assert modes[-1] != Mode.SAFE_STOP and node.bus_state == ef.ACTIVE
    assert node.receive_errors == {} and node.malformed == 0
