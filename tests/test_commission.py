"""The bring-up tool against the emulated bases (same process, python-can's virtual bus, the emulated
base's realtime loop in a thread): finds them, measures their cycles, spins the wheels, and catches a
wheel wired backwards."""

import dataclasses
import io
import math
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


#: AgileX: the tool calls a configured heartbeat timeout a problem when the measured SYSTEM_STATE gaps
#: need a longer one; the emulation here runs on the wall clock in a thread, so on a loaded machine
#: its gaps are the machine's (155 ms measured under stress-ng: 0.36 s needed, 0.35 s the default) and
#: the tool rightly refused to spin. The tests give it a timeout no load reaches; the check itself is
#: tested with a short one (test_a_too_short_heartbeat_timeout_is_a_problem).
AGX_CONFIG = '[base]\nprofile = "agilex"\nheartbeat_timeout_s = 1.0\n'


def commission(capsys, profile, channel, answers="", extra=(), config=None, **emu):
    import tempfile
    stop, th, node = base_in_a_thread(profile, channel, **emu)
    cfg_args: list[str] = []
    text = config if config is not None else (AGX_CONFIG if profile == "agilex" else None)
    if text:
        f = tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False)
        f.write(text)
        f.close()
        cfg_args = ["--config", f.name]
    try:
        rc = main(["-i", "virtual", "-c", channel, "--base", profile, "--listen", "0.6", "--spin-s", "0.5",
                   *cfg_args, *extra], stdin=io.StringIO(answers))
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
        assert "AgileX base ([base] model = scout2: Scout 2.0): vehicle state 0, control mode 0" in out
        assert 10 < period("ODOMETRY") < 40 and 60 < period("SYSTEM_STATE") < 200
        m = re.search(r"heartbeat_timeout_s = ([0-9.]+)", out)
        assert m and float(m.group(1)) >= 3 * period("SYSTEM_STATE") / 1000 - 0.01   # never under 3 cycles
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


# -- faults during the spin: the tool stops commanding at once, names the fault and the axis, exits 1

def _motion_after_fault(node):
    """The emulated AgileX base's last motion command (the tool's stop frame must be the last word)."""
    return node.base.cmd


@pytest.mark.parametrize("emu,words", [
    ({"axis_error_at_s": 1.6, "fault_axis": "left"}, ["left axis", "DRV_FAULT"]),
    ({"heartbeat_lost_at_s": 1.6, "fault_axis": "left"}, ["left axis", "base lost"]),
])
def test_an_odrive_fault_during_the_spin_stops_it_and_is_named(capsys, emu, words):
    rc, out, node = commission(capsys, "odrive", f"odfault-{sorted(emu)[0]}", CONFIRM + "\n", ["--spin"], **emu)
    assert rc == 1, out
    problems = out.split("PROBLEMS:", 1)[1]
    assert all(w in problems for w in words), out
    assert "did not move as commanded" not in problems


@pytest.mark.parametrize("emu,words", [
    ({"error_code_at_s": 1.6, "error_code": 0x0100}, ["base error", "MOTOR_DRIVER_FAILURE"]),
    ({"error_code_at_s": 0.0, "error_code": 0x0100}, ["MOTOR_DRIVER_FAILURE"]),
    ({"heartbeat_lost_at_s": 1.6}, ["base lost", "no SYSTEM_STATE"]),
])
def test_an_agilex_fault_or_silence_during_the_spin_stops_it_and_is_named(capsys, emu, words):
    # 2 s spins: silence from 1.6 s is "base lost" after the 1 s timeout, still within the spin
    rc, out, node = commission(capsys, "agilex", f"agxfault-{sorted(emu)[0]}-{emu.get('error_code_at_s')}",
                               CONFIRM + "\n", ["--spin", "--spin-s", "2.0"], **emu)
    assert rc == 1, out
    problems = out.split("PROBLEMS:", 1)[1]
    assert all(w in problems for w in words), out
    assert "did not move as commanded" not in problems and "no problem found" not in out
    assert _motion_after_fault(node) in (None, (0.0, 0.0))   # nothing but a stop after the fault


@pytest.mark.parametrize("profile", ["odrive", "agilex"])
def test_wheel_feedback_that_stops_while_the_heartbeat_goes_on_stops_the_spin(capsys, profile):
    """Issue 34 #3: the heartbeat keeps coming, the wheel feedback stops (ODrive encoder estimates,
    AgileX MOTION_STATE and odometry): the tool stops commanding within its feedback timeout, names it,
    sends the stop and exits 1. The timeout here is 0.5 s ([runtime] stale_encoder_periods = 50, the
    tool's tick 10 ms): the emulated base runs on the wall clock in a thread, and the default 3 periods
    would be the machine's load, not the base (see AGX_CONFIG)."""
    config = (AGX_CONFIG if profile == "agilex" else f'[base]\nprofile = "{profile}"\n') + \
        "[runtime]\nstale_encoder_periods = 50\n"
    rc, out, node = commission(capsys, profile, f"fblost-{profile}", CONFIRM + "\n", ["--spin", "--spin-s", "5.0"],
                               config=config, feedback_lost_at_s=1.6)
    assert rc == 1, out
    assert "STOPPED" in out and "feedback lost" in out and "no wheel feedback for" in out, out
    problems = out.split("PROBLEMS:", 1)[1]
    assert "feedback lost" in problems and "did not move as commanded" not in problems
    if profile == "agilex":
        assert _motion_after_fault(node) in (None, (0.0, 0.0))
    else:
        assert all(ax.input_vel == 0.0 for ax in node.base.axes.values())


def test_the_steady_speed_comes_from_the_frames_timestamps_not_an_assumed_rate():
    """A base that publishes 67 frames/s instead of 100 at an irregular pace: the speed measured over
    the frames' own timestamps is the true one."""
    from firmware_py.bases import Feedback
    from firmware_py.commission import _steady_speed
    tpr = 4096 / (2 * math.pi)
    t, samples = 0.0, []
    for i in range(60):
        t += (0.010, 0.020)[i % 2] * 1.0      # 15 ms on average: 67 frames/s
        ticks = round(2.0 * t * tpr)          # 2 rad/s
        samples.append(Feedback(ticks, ticks, i, 0, (can.Message(timestamp=t),)))
    assert _steady_speed(samples, 0, tpr, 32) == pytest.approx(2.0, rel=0.01)


def test_suggested_timeout_is_never_under_three_cycles():
    from firmware_py.commission import suggested_timeout
    assert suggested_timeout(0.1, 0.1) == pytest.approx(0.3)
    assert suggested_timeout(0.1, 0.25) == pytest.approx(0.45)
    assert suggested_timeout(0.02, None) == pytest.approx(0.06)


def test_an_unknown_agilex_model_is_exit_2_with_the_list(capsys):
    rc = main(["-i", "virtual", "-c", "nomodel", "--base", "agilex", "--model", "scout9", "--listen", "0.1"],
              stdin=io.StringIO(""))
    err = capsys.readouterr().err
    assert rc == 2 and "scout9" in err and all(n in err for n in ("scout2", "tracer", "generic"))


def test_a_too_short_heartbeat_timeout_is_a_problem(capsys):
    """A timeout the measured cycle does not allow is a problem (load can only lengthen the gaps, so a
    Scout's 100 ms cycle against 0.1 s, valid for a Tracer's 20 ms, is one on any machine)."""
    rc, out, _ = commission(capsys, "agilex", "agx-short",
                            config='[base]\nprofile = "agilex"\nmodel = "tracer"\nheartbeat_timeout_s = 0.1\n')
    assert rc == 1, out
    problems = out.split("PROBLEMS:", 1)[1]
    assert "heartbeat_timeout_s = 0.1 s is shorter than this base's measured SYSTEM_STATE cycle allows" in problems
    assert "it fits: scout2" in out
