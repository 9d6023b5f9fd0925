"""Bus-log completeness (hil.buslog): exact accounting against the senders' counts, gaps located."""

import math
from pathlib import Path

import can

from can_db.codec import Codec
from firmware_py import Params
from firmware_py.core.geometry import Pose
from firmware_py.node import ControllerNode
from firmware_py.core.step import Target
from hil.buslog import check_log, describe, expected_frames, read_bus_log, with_breaks
from plant_sim import load_scenario
from plant_sim.node import PlantNode

ROOT = Path(__file__).resolve().parents[1]
SC = load_scenario(ROOT / "hil" / "scenarios" / "paper.toml")


def frames_of_a_run(n_ticks=60):
    """(tick, frame) in the order a lockstep run puts them on the bus."""
    ctrl = ControllerNode(Params(), 0.01, start=Pose(*SC.start), target=Target(*SC.target))
    plant = PlantNode(SC, 0.01)
    out = []
    for k in range(n_ticks):
        inputs = plant.frames() + [plant.sync()]
        for f in inputs:
            out.append((k, f))
            ctrl.receive(f)
        for f in ctrl.tick():
            out.append((k, f))
            plant.receive(f)
        plant.advance()
    return out


def write_log(path, frames):
    w = can.Logger(str(path), channel="udp0")
    for i, (_, f) in enumerate(frames):
        f.timestamp = 1000.0 + i * 1e-4
        w.on_message_received(f)
    w.stop()


def counts(frames):
    c = {}
    for _, f in frames:
        c[f.arbitration_id] = c.get(f.arbitration_id, 0) + 1
    return c


def test_complete_log_is_reported_complete(tmp_path):
    frames = frames_of_a_run()
    write_log(tmp_path / "bus.log", frames)
    chk = check_log(tmp_path / "bus.log", counts(frames), last_tick=59)
    assert chk["complete"] and chk["log_frames_missing"] == 0 and chk["missing_controller_ticks"] == []
    assert chk["frames"] == chk["log_frames_expected"] == len(frames)
    assert describe(chk).startswith("bus log complete")


def test_lost_frames_are_counted_per_id_and_located(tmp_path):
    frames = frames_of_a_run()
    lost = [(k, f) for k, f in frames if 30 <= k <= 39 or (k == 50 and f.arbitration_id == 0x200) or k >= 57]
    kept = [x for x in frames if x not in lost]
    write_log(tmp_path / "bus.log", kept)
    chk = check_log(tmp_path / "bus.log", counts(frames), last_tick=59)
    assert not chk["complete"]
    assert chk["missing_by_id"] == {f"0x{k:03X}": v for k, v in sorted(counts(lost).items())}
    assert chk["log_frames_missing"] == len(lost) and chk["frames"] == len(kept)
    assert chk["missing_controller_ticks"] == [[30, 39], [57, 59]]   # the end of the run is missing too
    line = describe(chk)
    assert "INCOMPLETE" in line and "30-39" in line and "57-59" in line and f"{len(lost)} of {len(frames)}" in line
    # figures drawn from this log break at the gaps
    bt = read_bus_log(tmp_path / "bus.log")
    assert bt.gaps() == [(30, 39)] and bt.tick[-1] == 56
    ticks, V = with_breaks(bt.tick, bt.V)
    assert sum(1 for v in V if math.isnan(v)) == 1 and len(V) == len(bt.V) + 1


def test_a_log_missing_its_beginning_reports_it(tmp_path):
    frames = frames_of_a_run(20)
    write_log(tmp_path / "bus.log", [x for x in frames if x[0] >= 5])
    chk = check_log(tmp_path / "bus.log", counts(frames), last_tick=19)
    assert chk["missing_controller_ticks"] == [[0, 4]]


def test_frames_no_sender_claimed_are_listed(tmp_path):
    frames = frames_of_a_run(10)
    foreign = can.Message(arbitration_id=0x7AB, data=b"\x01", is_extended_id=False)
    write_log(tmp_path / "bus.log", frames + [(9, foreign)])
    chk = check_log(tmp_path / "bus.log", counts(frames), last_tick=9)
    assert chk["complete"] and chk["unclaimed_by_id"] == {"0x7AB": 1}
    assert describe(chk).endswith("(and 1 more that no process of the run claims sending: 0x7AB 1)")


def test_expected_counts_come_from_the_senders_or_say_where_from():
    plant = {"link": {"tx_by_id": {"0x200": 10, "0x080": 10}, "rx_by_id": {"0x100": 9, "0x110": 9, "0x200": 10}}}
    ctrl = {"link": {"tx_by_id": {"0x100": 11, "0x110": 10}}}
    codec = Codec()
    ctrl_ids = {codec.frame_id("WHEEL_CMD"), codec.frame_id("CTRL_STATUS")}
    exp, src = expected_frames(ctrl, plant, ctrl_ids)
    assert exp == {0x200: 10, 0x080: 10, 0x100: 11, 0x110: 10} and "transmit counters" in src["controller"]
    exp, src = expected_frames(None, plant, ctrl_ids)   # the controller was killed: what the plant received
    assert exp == {0x200: 10, 0x080: 10, 0x100: 9, 0x110: 9} and "did not exit normally" in src["controller"]


def test_a_killed_controller_makes_the_count_a_lower_bound_and_the_line_says_so(tmp_path):
    """Issue 25 #7: after a SIGKILL the count is what the plant received of the controller's frames, so
    a log with more frames than that is not 'complete: 6075 of 4911'."""
    frames = frames_of_a_run(20)
    write_log(tmp_path / "bus.log", frames)
    codec = Codec()
    ctrl_ids = {codec.frame_id(n) for n in ("WHEEL_CMD", "CTRL_STATUS", "CTRL_TELEM", "CTRL_POSE", "CTRL_FAULT")}
    c = counts(frames)
    plant = {"link": {"tx_by_id": {f"0x{i:03X}": n for i, n in c.items() if i not in ctrl_ids},
                      "rx_by_id": {f"0x{codec.frame_id('WHEEL_CMD'):03X}": c[codec.frame_id("WHEEL_CMD")]}}}
    exp, src = expected_frames(None, plant, ctrl_ids)
    chk = check_log(tmp_path / "bus.log", exp, src, last_tick=19)
    assert chk["complete"] and chk["expected_is_lower_bound"] and chk["frames"] > chk["log_frames_expected"]
    line = describe(chk)
    assert "complete:" not in line and "own count is lost" in line
    assert f"{chk['frames']} frames logged, none missing of the {chk['log_frames_expected']}" in line
