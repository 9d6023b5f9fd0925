"""The bring-up tool against the emulated bases (same process, python-can's virtual bus, the emulated
base's realtime loop in a thread): finds them, measures their cycles, spins the wheels, and catches a
wheel wired backwards."""

import dataclasses
import io
import re
import threading
import time
from pathlib import Path

import can
import pytest

from can_db.bases import build_database
from can_db.codec import Codec
from can_db.link import BusLink
from firmware_py.commission import CONFIRM, main
from firmware_py.params import params_from_tables
from hil.loop import controller_params
from plant_sim import load_scenario
from plant_sim.bases import EmulationConfig
from plant_sim.node import PlantNode
from plant_sim.runtime import run_realtime

ROOT = Path(__file__).resolve().parents[1]
SC = load_scenario(ROOT / "hil" / "scenarios" / "paper.toml")


def base_in_a_thread(profile, channel, **emu):
    params = params_from_tables(base=controller_params(SC), base_table={"profile": profile})
    sc = dataclasses.replace(SC, base=params.base, emulation=EmulationConfig(**emu))
    node = PlantNode(sc, 0.01, Codec(build_database(params.base)), base=params.base)
    link = BusLink(can.Bus(interface="virtual", channel=channel, receive_own_messages=False))
    stop = threading.Event()
    th = threading.Thread(target=run_realtime, args=(link, node, 10**9, stop), daemon=True)
    th.start()
    return stop, th, node


def commission(capsys, profile, channel, answers="", extra=(), **emu):
    stop, th, node = base_in_a_thread(profile, channel, **emu)
    try:
        rc = main(["-i", "virtual", "-c", channel, "--base", profile, "--listen", "0.6", "--spin-s", "0.5", *extra],
                  stdin=io.StringIO(answers))
        time.sleep(0.3)   # the emulated base's loop takes the tool's last frames
    finally:
        stop.set()
        th.join(5)
    return rc, capsys.readouterr().out, node


@pytest.mark.parametrize("profile", ["odrive", "agilex", "lcnav"])
def test_it_finds_the_base_and_measures_its_cycles(capsys, profile):
    rc, out, _ = commission(capsys, profile, f"find-{profile}")
    assert rc == 0, out
    def period(label):
        """The measured cycle (wall clock of a realtime emulation: checked within a wide band only)."""
        m = re.search(re.escape(label) + r" every ([0-9.]+) ms", out)
        assert m, (label, out)
        return float(m.group(1))
    if profile == "odrive":
        assert "ODrive node 0 (left): IDLE" in out and "ODrive node 1 (right): IDLE" in out
        assert 50 < period("heartbeat") < 200 and 5 < period("encoder estimates") < 20
        assert "left_node_id = 0" in out and "right_node_id = 1" in out
    elif profile == "agilex":
        assert "AgileX base: vehicle state 0, control mode 0" in out and 10 < period("ODOMETRY") < 40
    else:
        assert 50 < period("BASE_STATUS") < 200


@pytest.mark.parametrize("profile", ["odrive", "agilex"])
def test_spin_checks_direction_and_scale(capsys, profile):
    rc, out, node = commission(capsys, profile, f"spin-{profile}", CONFIRM + "\n", ["--spin"])
    assert rc == 0, out
    # ODrive: each wheel on its own; AgileX (v, omega): both wheels straight, then on the spot
    assert out.count("direction OK") == (2 if profile == "odrive" else 4) and "AGAINST" not in out
    if profile == "odrive":
        assert all(a.state == 1 for a in node.base.axes.values())   # left in IDLE afterwards


@pytest.mark.parametrize("profile", ["odrive", "agilex"])
def test_a_wheel_wired_backwards_is_detected(capsys, profile):
    rc, out, _ = commission(capsys, profile, f"back-{profile}", CONFIRM + "\n", ["--spin"], wheel_backwards="left")
    assert rc == 1, out
    assert "left wheel's feedback runs against its command" in out


def test_nothing_turns_without_the_typed_confirmation(capsys):
    rc, out, node = commission(capsys, "odrive", "noconfirm", "yes\n", ["--spin"])
    assert rc == 1 and "nothing turned" in out
    assert all(a.requests == 0 for a in node.base.axes.values())


def test_a_wheel_the_person_saw_turn_backwards_gets_its_sign_flipped_in_the_suggestion(capsys):
    rc, out, _ = commission(capsys, "odrive", "ask", CONFIRM + "\nn\ny\n", ["--spin", "--ask"])
    assert rc == 1 and "left_sign = -1" in out and "right_sign = -1" in out   # right was -1 already, confirmed


def test_a_missing_device_is_reported(capsys):
    rc = main(["-i", "virtual", "-c", "empty-bus", "--base", "odrive", "--listen", "0.3"], stdin=io.StringIO(""))
    out = capsys.readouterr().out
    assert rc == 1 and "no ODrive heartbeat" in out and "the left axis (node 0) is not on the bus" in out
