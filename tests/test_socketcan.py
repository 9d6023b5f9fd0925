"""SocketCAN features the product relies on, on a real vcan0 (tier 'socketcan'; CI runs it in the vcan VM)."""

import time
from pathlib import Path

import can
import pytest

from can_db.codec import Codec, Encoders, WheelCmd
from firmware_py import Params
from firmware_py.node import ControllerNode
from hil.sil import socketcan_available
from plant_sim import load_scenario
from plant_sim.node import PlantNode
from plant_sim.runtime import _start_heartbeat

pytestmark = [pytest.mark.socketcan, pytest.mark.skipif(
    not socketcan_available("vcan0"), reason="no SocketCAN vcan0 here (the host kernel has no AF_CAN); "
                                             "CI runs this tier in the vcan VM")]
ROOT = Path(__file__).resolve().parents[1]


def test_base_heartbeat_goes_through_the_kernel_bcm_and_modify_data_works():
    node = PlantNode(load_scenario(ROOT / "hil" / "scenarios" / "paper.toml"), 0.01)
    with can.Bus(interface="socketcan", channel="vcan0") as tx, \
            can.Bus(interface="socketcan", channel="vcan0", can_filters=[{"can_id": 0x400, "can_mask": 0x7FF}]) as rx:
        task = _start_heartbeat(tx, node)
        assert type(task).__module__.startswith("can.interfaces.socketcan")   # the BCM task, not a thread
        time.sleep(1.05)
        node.state = 1
        task.modify_data(node.heartbeat())
        time.sleep(0.5)
        task.stop()
        frames = []
        while (m := rx.recv(0.05)) is not None:
            frames.append(m)
    assert 13 <= len(frames) <= 18                       # 100 ms cycle over ~1.55 s
    assert frames[0].data[0] & 3 == 0 and frames[-1].data[0] & 3 == 1


def test_controller_filters_drop_frames_it_does_not_consume_in_the_kernel():
    from firmware_py.__main__ import use_kernel_filters
    node = ControllerNode(Params(), 0.01)
    codec = Codec()
    with can.Bus(interface="socketcan", channel="vcan0") as tx, can.Bus(interface="socketcan", channel="vcan0") as rx:
        assert use_kernel_filters(rx, node.listen_ids)   # SocketCAN filters in the kernel
        tx.send(codec.encode(WheelCmd(1.0, 1.0)))
        tx.send(can.Message(arbitration_id=0x555, data=b"\x00", is_extended_id=False))
        t0 = time.time()
        tx.send(codec.encode(Encoders(1, 2)))
        got = [m for m in iter(lambda: rx.recv(0.2), None)]
        t1 = time.time()
    assert [m.arbitration_id for m in got] == [0x200]
    # kernel receive timestamps (SO_TIMESTAMP): after the send, before we read it
    assert t0 <= got[0].timestamp <= t1
