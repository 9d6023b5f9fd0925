"""The emulated bases as hosts the vendors wrote would drive them: each framing, built by hand from
the published descriptions (ODrive's CANSimple description and DBC, the message lengths ros_odrive's
node and ros2_control plugin send, the AgileX Scout/Tracer manuals and ugv_sdk's layout; facts
only, no vendor code), brings the emulation to closed loop / command mode and moves its wheels. A
frame a device would not read is ignored and counted, never a crash."""

import dataclasses
import math
import struct
from pathlib import Path

import can
import pytest

from can_db.bases import BaseConfig, build_database
from can_db.codec import Codec
from plant_sim import load_scenario
from plant_sim.node import PlantNode

ROOT = Path(__file__).resolve().parents[1]
SC = load_scenario(ROOT / "hil" / "scenarios" / "paper.toml")
T = 0.01
# CANSimple command IDs (arbitration ID = node_id << 5 | cmd)
CLEAR_ERRORS, SET_AXIS_STATE, SET_CONTROLLER_MODE, SET_INPUT_VEL = 0x18, 0x07, 0x0B, 0x0D
HEARTBEAT, ENCODER_ESTIMATES = 0x01, 0x09
CLOSED_LOOP, VELOCITY, PASSTHROUGH = 8, 2, 1


def _frame(fid: int, data: bytes = b"", rtr: bool = False) -> can.Message:
    return can.Message(arbitration_id=fid, data=data, is_extended_id=False, is_remote_frame=rtr,
                       dlc=0 if rtr else len(data))


def _plant(profile: str) -> tuple[PlantNode, Codec]:
    base = BaseConfig(profile=profile)
    codec = Codec(build_database(base))
    return PlantNode(dataclasses.replace(SC, base=base), T, codec, base=base), codec


def _run(plant: PlantNode, frames_at, n: int) -> list[can.Message]:
    """n periods: the host's frames of each period in, the plant's out (all of them returned)."""
    out = []
    for k in range(n):
        for f in frames_at(k):
            plant.receive(f)
        out += plant.frames()
        plant.advance()
    return out


def _vel(rev_s: float) -> bytes:
    return struct.pack("<ff", rev_s, 0.0)


# each ODrive host: its bring-up frames for one axis (in its order), as the vendor's tools send them
ODRIVE_HOSTS = {
    # ODrive's own DBC: Clear_Errors with its one Identify byte, the others with eight
    "odrive_dbc": lambda n: [_frame(n << 5 | CLEAR_ERRORS, b"\x00"),
                             _frame(n << 5 | SET_CONTROLLER_MODE, struct.pack("<II", VELOCITY, PASSTHROUGH)),
                             _frame(n << 5 | SET_AXIS_STATE, struct.pack("<II", CLOSED_LOOP, 0))],
    # the ros2_control plugin: Clear_Errors, the state, then the controller mode (msg_length 1, 8, 8)
    "ros2_control": lambda n: [_frame(n << 5 | CLEAR_ERRORS, b"\x00"),
                               _frame(n << 5 | SET_AXIS_STATE, struct.pack("<II", CLOSED_LOOP, 0)),
                               _frame(n << 5 | SET_CONTROLLER_MODE, struct.pack("<II", VELOCITY, PASSTHROUGH))],
    # the ros_odrive node: the controller mode, Clear_Errors, the state
    "ros_odrive_node": lambda n: [_frame(n << 5 | SET_CONTROLLER_MODE, struct.pack("<II", VELOCITY, PASSTHROUGH)),
                                  _frame(n << 5 | CLEAR_ERRORS, b"\x00"),
                                  _frame(n << 5 | SET_AXIS_STATE, struct.pack("<II", CLOSED_LOOP, 0))],
    # hand-packed hosts: the state as one uint32 ('<I', DLC 4), Clear_Errors as a remote frame (DLC 0)
    "packed_by_hand": lambda n: [_frame(n << 5 | CLEAR_ERRORS, rtr=True),
                                 _frame(n << 5 | SET_CONTROLLER_MODE, struct.pack("<II", VELOCITY, PASSTHROUGH)),
                                 _frame(n << 5 | SET_AXIS_STATE, struct.pack("<I", CLOSED_LOOP))],
}


@pytest.mark.parametrize("host", sorted(ODRIVE_HOSTS))
def test_an_odrive_host_of_each_framing_reaches_closed_loop_and_drives(host):
    plant, codec = _plant("odrive")
    nodes = (0, 1)

    def frames_at(k):
        out = [f for n in nodes for f in ODRIVE_HOSTS[host](n)] if k == 5 else []
        if k >= 10:
            out += [_frame(n << 5 | SET_INPUT_VEL, _vel(2.0)) for n in nodes]   # every period, as a host's loop
        return out
    sent = _run(plant, frames_at, 80)
    states = {n: [m.data[4] for m in sent if m.arbitration_id == n << 5 | HEARTBEAT] for n in nodes}
    assert all(s[-1] == CLOSED_LOOP for s in states.values()), states
    vel = [struct.unpack("<ff", bytes(m.data))[1] for m in sent if m.arbitration_id == ENCODER_ESTIMATES]
    assert vel[-1] == pytest.approx(2.0, rel=0.05)                   # the left axis follows Input_Vel
    assert plant.malformed == 0 and plant.base.summary()["axes"]["Left"]["error"] == 0


def test_odrive_frames_of_other_lengths_are_read_as_the_firmware_reads_them_and_counted():
    plant, _ = _plant("odrive")
    _run(plant, lambda k: ODRIVE_HOSTS["packed_by_hand"](0) if k == 0 else [], 3)
    assert plant.base.padded == 2            # the DLC-4 state request and the remote Clear_Errors
    assert plant.malformed == 0


def test_lcnav_sends_every_odrive_command_with_the_length_of_odrives_dbc():
    """Set_Axis_State with 8 bytes (ODrive's DBC, and what cantools needs to decode a log with it),
    Clear_Errors with its one byte, Set_Controller_Mode and Set_Input_Vel with eight."""
    from firmware_py.params import Params, params_from_tables
    from firmware_py.node import ControllerNode
    params = params_from_tables(base=Params(), base_table={"profile": "odrive"})
    ctrl = ControllerNode(params, T)
    plant, _ = _plant("odrive")
    lengths = {}
    for k in range(30):
        for f in plant.frames():
            ctrl.receive(f)
        for m in ctrl.tick():
            lengths[m.arbitration_id & 0x1F] = m.dlc
            plant.receive(m)
        plant.advance()
    assert lengths[SET_AXIS_STATE] == 8 and lengths[CLEAR_ERRORS] == 1
    assert lengths[SET_CONTROLLER_MODE] == 8 and lengths[SET_INPUT_VEL] == 8


# -- AgileX -----------------------------------------------------------------------------------------

CTRL_MODE_CONFIG, MOTION_COMMAND, SYSTEM_STATE = 0x421, 0x111, 0x211


def _motion(v_m_s: float, w_rad_s: float) -> bytes:
    return struct.pack(">hhhh", round(v_m_s * 1000), round(w_rad_s * 1000), 0, 0)


@pytest.mark.parametrize("mode_frame", [b"\x01", b"\x01" + bytes(7)], ids=["manual_dlc1", "ugv_sdk_dlc8"])
def test_an_agilex_host_of_each_framing_gets_command_mode_and_drives(mode_frame):
    plant, codec = _plant("agilex")

    def frames_at(k):
        out = [_frame(CTRL_MODE_CONFIG, mode_frame)] if k == 2 else []
        if k >= 5:
            out.append(_frame(MOTION_COMMAND, _motion(0.2, 0.0)))
        return out
    sent = _run(plant, frames_at, 60)
    modes = [m.data[1] for m in sent if m.arbitration_id == SYSTEM_STATE]
    assert modes[-1] == 1                                  # CAN command mode
    assert plant.plant.state.w_left > 0.0 and plant.base.ignored == 0
    assert plant.base.padded == (1 if len(mode_frame) == 1 else 0)


def test_an_agilex_frame_shorter_than_the_device_reads_is_ignored_and_counted():
    plant, _ = _plant("agilex")
    _run(plant, lambda k: [_frame(CTRL_MODE_CONFIG, b"")] if k == 0 else [], 5)
    assert plant.malformed == 1 and plant.base.mode == 0
    m = _frame(MOTION_COMMAND, _motion(0.2, 0.0)[:4])      # a motion command needs its eight bytes
    plant.receive(m)
    assert plant.malformed == 2
