"""The DBC contract of every base profile: loads cleanly, every frame round-trips, byte vectors
computed by hand from the protocol descriptions, E2E rejects what it must, one sender per ID."""

import math
import struct
import subprocess
import sys

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from can_db import load_database
from can_db.bases import BASES, BaseConfig, ProfileError, base_from_table, build_database, dbc_path
from can_db.bases.agilex import AgxMotionCommand, AgxOdometry, AgxSystemState
from can_db.bases.odrive import OdEncoderEstimates, OdHeartbeat, OdSetAxisState, OdSetInputVel
from can_db.busload import frame_bits, report
from can_db.codec import (FRAMES, Auth, BaseStatus, Codec, CtrlFault, CtrlPose, CtrlStatus, CtrlTelem, Encoders,
                          FrameError, Goal, RangePart, Sync, WheelCmd, split_scan)
from can_db.e2e import E2EStatus

DB = load_database()
PROFILE_DBS = {p: build_database(BaseConfig(profile=p)) for p in BASES}
ALL_MESSAGES = [(p, m.name) for p, db in PROFILE_DBS.items() for m in db.messages]


@pytest.mark.parametrize("profile", [None, *BASES])
def test_cantools_dump_is_clean(profile):
    path = dbc_path(profile)
    r = subprocess.run([sys.executable, "-m", "cantools", "dump", str(path)], capture_output=True, text=True)
    assert r.returncode == 0 and r.stderr == "", r.stderr
    want = {None: ("SYNC", "RANGES_0", "GOAL", "GOAL_AUTH", "CTRL_STATUS", "CTRL_TELEM", "CTRL_FAULT"),
            "lcnav": ("WHEEL_CMD", "WHEEL_CMD_AUTH", "ENCODERS", "BASE_STATUS"),
            "odrive": ("Heartbeat", "Set_Axis_State", "Get_Encoder_Estimates", "Set_Controller_Mode", "Set_Input_Vel",
                       "Clear_Errors"),
            "agilex": ("MOTION_COMMAND", "SYSTEM_STATE", "MOTION_STATE", "ODOMETRY", "CTRL_MODE_CONFIG")}[profile]
    for name in want:
        assert f"Name:           {name}\n" in r.stdout, name


@pytest.mark.parametrize("profile", BASES)
def test_every_signal_has_unit_or_comment_and_cyclic_frames_a_cycle_time(profile):
    for m in PROFILE_DBS[profile].messages:
        assert m.comment, m.name
        for s in m.signals:
            assert s.comment or s.unit, f"{m.name}.{s.name}"
            assert s.minimum is not None and s.maximum is not None
        assert (m.send_type == "Event") == (not m.cycle_time), m.name


@pytest.mark.parametrize("profile", BASES)
def test_every_message_has_a_typed_frame(profile):
    c = Codec(PROFILE_DBS[profile])
    for m in PROFILE_DBS[profile].messages:
        assert c._cls_by_name[m.name][0] in FRAMES, m.name


@pytest.mark.parametrize("profile", BASES)
def test_no_id_on_the_bus_has_two_senders_with_the_defaults(profile):
    db = PROFILE_DBS[profile]
    ids = [m.frame_id for m in db.messages]
    assert len(ids) == len(set(ids))
    assert all(len(m.senders) == 1 for m in db.messages)
    names = {m.name for m in db.messages}
    if profile == "agilex":   # lcnav's own frames keep off AgileX's fixed IDs
        own = {m.frame_id for m in db.messages if m.senders[0] in ("Controller", "RangeSensor", "GoalSource",
                                                                   "SimHarness") and m.name not in
               ("MOTION_COMMAND", "CTRL_MODE_CONFIG", "STATE_RESET")}
        agx = {0x111, 0x121, 0x131, 0x141, 0x211, 0x221, 0x231, 0x241, 0x311, 0x421, 0x441}
        assert own.isdisjoint(agx)
    if profile == "odrive":
        assert {"Left_Heartbeat", "Right_Set_Input_Vel"} <= names


def _values(sig):
    if sig.is_float:
        lo, hi = max(float(sig.minimum), -1e6), min(float(sig.maximum), 1e6)
        return st.floats(lo, hi, allow_nan=False, width=32)
    lo = math.ceil(round(sig.minimum / sig.scale, 6))
    hi = math.floor(round(sig.maximum / sig.scale, 6))
    return st.integers(lo, hi).map(lambda r: r * sig.scale + sig.offset)


@pytest.mark.parametrize("profile,name", ALL_MESSAGES)
@settings(max_examples=40)
@given(data=st.data())
def test_dbc_round_trip_within_min_max(profile, name, data):
    m = PROFILE_DBS[profile].get_message_by_name(name)
    values = {s.name: data.draw(_values(s), label=s.name) for s in m.signals}
    decoded = m.decode(m.encode(values, strict=True), decode_choices=False)
    for s in m.signals:
        tol = 1e-6 * max(1.0, abs(values[s.name])) if s.is_float else s.scale * 1e-6
        assert decoded[s.name] == pytest.approx(values[s.name], abs=tol), s.name


def test_byte_vectors_computed_by_hand_from_the_protocol_descriptions():
    od = Codec(PROFILE_DBS["odrive"])
    # ODrive Set_Input_Vel, 1.0 turn/s, to node 1: ID 1 << 5 | 0x0D; float32 LE 1.0 = 00 00 80 3F; torque FF 0
    m = od.encode(OdSetInputVel("Right", 1.0))
    assert (m.arbitration_id, bytes(m.data)) == (0x02D, bytes.fromhex("0000803f00000000"))
    # Set_Axis_State CLOSED_LOOP_CONTROL (8) to node 0: ID 0x007, uint32 LE
    m = od.encode(OdSetAxisState("Left", 8))
    assert (m.arbitration_id, bytes(m.data)) == (0x007, bytes.fromhex("0800000000000000"))   # 8 bytes, as ODrive's DBC
    # heartbeat of node 1: error 0x01000000 (watchdog), state IDLE
    hb = od.decode(can.Message(arbitration_id=0x021, data=bytes.fromhex("0000000101000000"), is_extended_id=False))
    assert hb == OdHeartbeat("Right", 0x01000000, 1, 0, 0)
    est = od.decode(can.Message(arbitration_id=0x009, data=struct.pack("<ff", 1.5, -0.25), is_extended_id=False))
    assert est == OdEncoderEstimates("Left", 1.5, -0.25)
    ag = Codec(PROFILE_DBS["agilex"])
    # AgileX motion command 0.4 m/s, -0.5 rad/s: int16 BE 400 mm/s = 01 90, -500 mrad/s = FE 0C
    m = ag.encode(AgxMotionCommand(0.4, -0.5))
    assert (m.arbitration_id, bytes(m.data)) == (0x111, bytes.fromhex("0190fe0c00000000"))
    # odometry: left +1000 mm, right -1000 mm, int32 BE
    odo = ag.decode(can.Message(arbitration_id=0x311, data=bytes.fromhex("000003e8fffffc18"), is_extended_id=False))
    assert odo == AgxOdometry(1000, -1000)
    st_ = ag.decode(can.Message(arbitration_id=0x211, data=bytes.fromhex("000100f500010003"), is_extended_id=False))
    assert st_ == AgxSystemState(0, 1, 24.5, 1, 3)


@settings(max_examples=200)
@given(l=st.integers(0, 2**32 - 1), r=st.integers(0, 2**32 - 1), left=st.floats(-32.0, 32.0), right=st.floats(-32.0, 32.0),
       tick=st.integers(0, 65535), ranges=st.lists(st.one_of(st.floats(0.0, 4.09), st.just(math.inf)), min_size=16, max_size=16))
def test_typed_frames_round_trip(l, r, left, right, tick, ranges):
    tx, rx = Codec(), Codec()
    e = rx.decode(tx.encode(Encoders(l, r)))
    assert (e.ticks_left, e.ticks_right) == (l & 0xFFFFFF, r & 0xFFFFFF)
    c = rx.decode(tx.encode(WheelCmd(left, right, tick)))
    assert abs(c.left_rad_s - left) <= 0.0005 + 1e-9 and abs(c.right_rad_s - right) <= 0.0005 + 1e-9 and c.tick == tick
    beams = [b for p in split_scan(tuple(ranges), 5) for b in rx.decode(tx.encode(p)).beams]
    for got, want in zip(beams, ranges):
        assert (math.isinf(got) and math.isinf(want)) or abs(got - want) <= 0.0005 + 1e-9


def test_e2e_rejects_corrupted_repeated_and_skipped_frames():
    tx, rx = Codec(), Codec(e2e_max_delta=3)
    msgs = [tx.encode(Encoders(i, i)) for i in range(12)]
    assert rx.check(msgs[0]) == E2EStatus.INITIAL
    assert rx.check(msgs[1]) == E2EStatus.OK
    assert rx.check(msgs[1]) == E2EStatus.REPEATED                      # same counter again
    assert rx.check(msgs[3]) == E2EStatus.OK_SOME_LOST                  # msgs[2] lost: within max_delta, accepted
    assert rx.check(msgs[8]) == E2EStatus.WRONG_SEQUENCE                # 4 lost: more than max_delta - 1
    assert rx.check(msgs[9]) == E2EStatus.OK                            # resynchronised
    assert rx.receiver(0x200).lost == 1
    bad = bytearray(tx.encode(Encoders(9, 9)).data)
    bad[4] ^= 0x01
    assert rx.check(can.Message(arbitration_id=0x200, data=bytes(bad), is_extended_id=False)) == E2EStatus.CRC_ERROR
    # a frame protected with another frame's data IDs fails too (masquerade)
    goal = tx.encode(Goal(1.0, 2.0, 0.1))
    assert rx.check(can.Message(arbitration_id=0x200, data=goal.data, is_extended_id=False)) == E2EStatus.CRC_ERROR


def test_counter_wraps_after_15():
    tx, rx = Codec(), Codec()
    statuses = [rx.check(tx.encode(Encoders(i, i))) for i in range(40)]
    assert statuses[0] == E2EStatus.INITIAL and all(s == E2EStatus.OK for s in statuses[1:])


@pytest.mark.parametrize("msg,kind", [
    (can.Message(arbitration_id=0x7FF, data=b"\x00" * 8, is_extended_id=False), "unknown_id"),
    (can.Message(arbitration_id=0x200, data=b"\x00" * 5, is_extended_id=False), "dlc"),
    (can.Message(arbitration_id=0x200, data=b"\x00" * 8, is_extended_id=True), "unknown_id"),
])
def test_malformed_frames_raise_frame_error(msg, kind):
    with pytest.raises(FrameError) as e:
        Codec().decode(msg)
    assert e.value.kind == kind


def test_out_of_range_values_are_refused_by_the_encoder():
    with pytest.raises(Exception):
        Codec().encode(WheelCmd(40.0, 0.0))


def test_bus_load_within_budget_at_100_hz():
    text, total = report(DB, 500000)
    assert total <= 0.25, text
    assert frame_bits(8) == 135 and frame_bits(0) == 55
    r = subprocess.run([sys.executable, "-m", "can_db", "busload", "--bitrate", "500000", "--budget", "0.25"],
                       capture_output=True, text=True)
    assert r.returncode == 0 and "total" in r.stdout


def test_bus_load_decimation_applies_without_a_rate():
    from can_db.busload import bus_load
    full = {r.name: r for r in bus_load(DB, 500000)}
    half = {r.name: r for r in bus_load(DB, 500000, telemetry_every=2, status_every=5)}
    assert half["CTRL_MOVERS"].cycle_ms == 2 * full["CTRL_MOVERS"].cycle_ms
    assert half["CTRL_STATUS"].cycle_ms == 5 * full["CTRL_STATUS"].cycle_ms
    assert half["WHEEL_CMD"].cycle_ms == full["WHEEL_CMD"].cycle_ms


def test_all_frame_types_decode_to_their_dataclass():
    tx, rx = Codec(), Codec()
    for f in (Sync(7), CtrlStatus(mode=3, direction=-1, fault_bits=0x7FF, tick=9), CtrlTelem(-0.5, 12.34, 1e-4),
              CtrlPose(1.5, -2.25, 0.1, 3), CtrlFault(2, 1, 0x1000000, 1, 5), Goal(5.5, 5.0, 0.1), BaseStatus(5, 2, 3, 4),
              RangePart(2, 3, (0.5, math.inf, 1.0, 2.0)), Auth("WHEEL_CMD", 2**32 - 1, 12345), Auth("GOAL", 1, 2)):
        got = rx.decode(tx.encode(f))
        assert type(got) is type(f) and (got == f or isinstance(f, (CtrlTelem, CtrlPose, RangePart, Goal)))


def test_e2e_data_ids_are_unique_across_frames():
    from can_db.codec import e2e_data_ids
    seen = []
    for m in DB.messages:
        ids = e2e_data_ids(m)
        if ids:
            seen.extend(ids)
    assert len(seen) == len(set(seen)) and len(seen) == 16 * 10   # + SYNC, CTRL_STATUS, BASE_STATUS


def test_codec_without_crc_keeps_counters_and_values():
    a, b = Codec(), Codec(e2e_crc=False)
    for i in range(20):
        ma, mb = a.encode(Encoders(i, 2 * i)), b.encode(Encoders(i, 2 * i))
        assert ma.data[1:] == mb.data[1:]             # same counter and payload; only the CRC byte differs
        assert Codec().decode(ma) == Codec().decode(mb)


# -- the [base] table ------------------------------------------------------------------------------

@pytest.mark.parametrize("table,key", [
    ({"profile": "segway"}, "base.profile"),
    ({"profile": "odrive", "left_node_id": 64}, "base.left_node_id"),
    ({"profile": "odrive", "right_node_id": -1}, "base.right_node_id"),
    ({"profile": "odrive", "gear_ratio": 0}, "base.gear_ratio"),
    ({"profile": "odrive", "gear_ratio": float("nan")}, "base.gear_ratio"),
    ({"profile": "odrive", "left_sign": 2}, "base.left_sign"),
    ({"profile": "odrive", "left_node_id": 1, "right_node_id": 1}, "base.right_node_id"),
    ({"profile": "odrive", "left_node_id": 8}, "base.left_node_id"),        # 8 << 5 = 0x100..0x11F: CTRL_STATUS's 0x110
    ({"ids": {"CTRL_STATUS": 0x111}, "profile": "agilex"}, "base.ids.CTRL_STATUS"),   # AgileX's motion command
    ({"ids": {"CTRL_STATUS": 0x800}}, "base.ids.CTRL_STATUS"),
    ({"ids": {"NOPE": 0x123}}, "base.ids.NOPE"),
    ({"ids": {"WHEEL_CMD": 0x123}, "profile": "odrive"}, "base.ids.WHEEL_CMD"),       # not on an ODrive bus
    ({"colour": "red"}, "base.colour"),
])
def test_bad_base_tables_name_the_key(table, key):
    with pytest.raises(ProfileError, match=key.replace(".", r"\.")):
        base_from_table(table)


def test_lcnav_ids_are_configurable():
    cfg = base_from_table({"ids": {"CTRL_STATUS": 0x190, "RANGES_0": 0x220}})
    c = Codec(build_database(cfg))
    assert c.frame_id("CTRL_STATUS") == 0x190 and c.frame_id("RANGES_0") == 0x220
    assert c.decode(c.encode(CtrlStatus(1, tick=3))).tick == 3


@pytest.mark.parametrize("profile", ["lcnav", "odrive", "agilex"])
def test_the_whole_bus_dbc_decodes_every_frame_of_a_run_with_cantools_decode(tmp_path, profile):
    """Issue 26 #2: `cantools decode $(python -m can_db path) < bus.log` left WHEEL_CMD, ENCODERS and
    BASE_STATUS unknown (4,427 lines). `python -m can_db dbc` writes the whole bus."""
    import subprocess
    import sys

    import can

    from can_db.__main__ import main
    from firmware_py.core.geometry import Pose
    from firmware_py.core.step import Target
    from firmware_py.node import ControllerNode
    from firmware_py.params import params_from_tables
    from hil.loop import controller_params
    from plant_sim import load_scenario
    from plant_sim.node import PlantNode
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    sc = load_scenario(root / "hil" / "scenarios" / "paper.toml")
    params = params_from_tables(base=controller_params(sc), base_table={"profile": profile})
    ctrl = ControllerNode(params, 0.01, start=Pose(*sc.start), target=Target(*sc.target))
    plant = PlantNode(sc, 0.01, base=params.base)
    log = can.Logger(str(tmp_path / "bus.log"), channel="vcan0")
    for i in range(120):
        base_frames = plant.frames()
        for f in base_frames:
            ctrl.receive(f)
        out = ctrl.tick()
        for f in out:
            plant.receive(f)
        for f in base_frames + out:
            f.timestamp = 1000.0 + i * 0.01
            log.on_message_received(f)
        plant.advance()
    log.stop()
    assert main(["dbc", "--base", profile, "--out", str(tmp_path / "bus.dbc")]) == 0
    with open(tmp_path / "bus.log") as fin:
        r = subprocess.run([sys.executable, "-m", "cantools", "decode", str(tmp_path / "bus.dbc")], stdin=fin,
                           capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert len(lines) > 500 and not any("Unknown frame id" in ln for ln in lines)
    names = {"lcnav": "ENCODERS", "odrive": "Left_Get_Encoder_Estimates", "agilex": "ODOMETRY"}
    assert any(names[profile] in ln for ln in lines) and any("CTRL_STATUS" in ln for ln in lines)
