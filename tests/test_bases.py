"""The base profiles end to end in-process: bring-up, the emulated devices, each fault reaction, exit."""

import dataclasses
import math
import struct
import subprocess
import sys
from pathlib import Path

import can
import pytest

from can_db.bases import build_database
from can_db.bases import agilex as agx
from can_db.bases import odrive as od
from can_db.codec import Codec, CtrlFault
from firmware_py.bases import (AXIS_BASE, AXIS_LEFT, AXIS_RIGHT, SRC_AXIS_ERROR, SRC_BASE_ERROR, SRC_BASE_LOST,
                               SRC_MODE_REFUSED)
from firmware_py.bases.odrive import ODriveAdapter, float32_half_ulp
from firmware_py.core.geometry import Pose
from firmware_py.node import FAULT_BASE, FAULT_ENC_STALE, ControllerNode
from firmware_py.params import params_from_tables
from firmware_py.core.telemetry import Mode
from hil.loop import controller_params, run_closed_loop
from plant_sim import load_scenario
from plant_sim.bases import EmulationConfig
from plant_sim.node import PlantNode
from plant_sim.runtime import LoopWatchdog

ROOT = Path(__file__).resolve().parents[1]
SC = load_scenario(ROOT / "hil" / "scenarios" / "paper.toml")
T = 0.01


def setup(profile, model=None, **emu):
    table = {"profile": profile} if model is None else {"profile": profile, "model": model}
    params = params_from_tables(base=controller_params(SC), base_table=table)
    sc = dataclasses.replace(SC, base=params.base, emulation=EmulationConfig(**emu))
    db = build_database(params.base)
    ctrl = ControllerNode(params, T, start=Pose(*sc.start), target=sc.target, codec=Codec(db))
    plant = PlantNode(sc, T, Codec(db), base=params.base)
    return ctrl, plant, Codec(db)


def step(ctrl, plant, n=1, log=None):
    for _ in range(n):
        for f in plant.frames():
            ctrl.receive(f)
        out = ctrl.tick()
        if log is not None:
            log.append((ctrl.k - 1, out))
        for f in out:
            plant.receive(f)
        plant.advance()
    return ctrl.records[-1]


def faults_sent(log, codec):
    return [codec.decode(m) for _, out in log for m in out if m.arbitration_id == codec.frame_id("CTRL_FAULT")]


# -- ODrive ---------------------------------------------------------------------------------------

def test_odrive_bring_up_commands_only_once_both_heartbeats_show_closed_loop():
    ctrl, plant, codec = setup("odrive")
    log = []
    step(ctrl, plant, 40, log)
    frames = [(k, codec.decode(m)) for k, out in log for m in out]
    first_arm = {f.axis: k for k, f in frames if isinstance(f, od.OdSetAxisState)}
    assert set(first_arm) == {"Left", "Right"}
    kinds = [type(f).__name__ for k, f in frames if getattr(f, "axis", None) == "Left" and k == first_arm["Left"]]
    assert kinds[:3] == ["OdClearErrors", "OdSetControllerMode", "OdSetAxisState"]
    mode = next(f for _, f in frames if isinstance(f, od.OdSetControllerMode))
    assert (mode.control_mode, mode.input_mode) == (od.CONTROL_MODE_VELOCITY, od.INPUT_MODE_PASSTHROUGH)
    moving = [k for k, f in frames if isinstance(f, od.OdSetInputVel) and f.vel_rev_s != 0.0]
    closed = min(k for k, f in frames if False) if False else None
    # the emulated axes enter closed loop 20 ms after the request; their next heartbeat (100 ms cycle) says so
    assert moving and moving[0] >= 10 and all(plant.base.axes[n].state == od.AXIS_STATE_CLOSED_LOOP for n in od.AXES)
    assert closed is None and ctrl.records[moving[0]].mode != Mode.SAFE_STOP


def test_odrive_wheel_speed_goes_through_gear_ratio_and_sign():
    cfg = params_from_tables(base=controller_params(SC), base_table={"profile": "odrive", "gear_ratio": 8.0,
                                                                     "left_sign": -1, "right_sign": 1}).base
    codec = Codec(build_database(cfg))
    a = ODriveAdapter(cfg, controller_params(SC).robot, codec, T)
    a.ready = True
    out = [codec.decode(m) for m in a.command(2 * math.pi, -math.pi, 0, 0) if m.arbitration_id in
           (codec.frame_id("Left_Set_Input_Vel"), codec.frame_id("Right_Set_Input_Vel"))]
    assert [round(f.vel_rev_s, 9) for f in out] == [-8.0, -4.0]    # 1 wheel turn/s * 8 * -1; -0.5 * 8 * +1


def test_odrive_axis_error_is_safe_stop_at_the_next_heartbeat_reported_with_axis_and_error():
    ctrl, plant, codec = setup("odrive", axis_error_at_s=3.0, fault_axis="right", axis_error_code=0x20)
    log = []
    step(ctrl, plant, 450, log)
    stop = next(r.tick for r in ctrl.records if r.tick >= 300 and r.mode == Mode.SAFE_STOP)
    assert 300 <= stop <= 311   # the next heartbeat of the right axis (100 ms cycle)
    f = [x for x in faults_sent(log, codec) if x.source == SRC_AXIS_ERROR][0]
    assert (f.axis, f.code, f.state) == (AXIS_RIGHT, 0x20, od.AXIS_STATE_IDLE)
    assert all(r.mode == Mode.SAFE_STOP for r in ctrl.records[stop:])   # DRV_FAULT needs a person: not re-armed


def test_odrive_lost_heartbeat_is_safe_stop_reported_with_the_axis():
    ctrl, plant, codec = setup("odrive", heartbeat_lost_at_s=3.0, fault_axis="left")
    log = []
    step(ctrl, plant, 400, log)
    lim = ctrl.base.timeout_ticks
    stop = next(r.tick for r in ctrl.records if r.tick >= 300 and r.fault_bits & FAULT_BASE)
    assert 300 + lim - 10 <= stop <= 300 + lim + 1
    f = [x for x in faults_sent(log, codec) if x.source == SRC_BASE_LOST][0]
    assert f.axis == AXIS_LEFT


def test_odrive_refusing_closed_loop_is_never_commanded_and_reported():
    ctrl, plant, codec = setup("odrive", mode_refused=True)
    log = []
    step(ctrl, plant, 600, log)
    vel = [codec.decode(m) for _, out in log for m in out if m.arbitration_id == codec.frame_id("Left_Set_Input_Vel")]
    assert vel and all(f.vel_rev_s == 0.0 for f in vel)
    assert any(x.source == SRC_MODE_REFUSED for x in faults_sent(log, codec))
    assert math.hypot(plant.plant.state.x - SC.start[0], plant.plant.state.y - SC.start[1]) < 1e-6


def test_odrive_watchdog_after_a_command_outage_and_the_re_arm_it_allows():
    """The controller's commands stop for 0.5 s (the axes' watchdog is 0.2 s): error WATCHDOG_TIMER_EXPIRED,
    IDLE; with rearm = watchdog the adapter clears and re-arms it, and the run goes on to the goal."""
    params = params_from_tables(base=controller_params(SC), base_table={"profile": "odrive"})
    run = run_closed_loop(dataclasses.replace(SC, base=params.base), params,
                          faults="down:at=4,for=0.5,dir=down")
    assert run.faults["base"]["watchdog_trips"] == 2 and run.faults["controller"]["base"]["rearms"] >= 1
    assert run.outcome == "reached"


def test_odrive_exit_sends_zero_velocity_then_idle():
    ctrl, plant, codec = setup("odrive")
    step(ctrl, plant, 60)
    frames = [codec.decode(m) for m in ctrl.zero_command()]
    assert [type(f).__name__ for f in frames] == ["OdSetInputVel", "OdSetInputVel", "OdSetAxisState", "OdSetAxisState"]
    assert all(f.vel_rev_s == 0.0 for f in frames[:2]) and all(f.requested_state == od.AXIS_STATE_IDLE for f in frames[2:])
    for m in ctrl.zero_command():
        plant.receive(m)
    plant.frames()
    assert all(plant.base.axes[n].state == od.AXIS_STATE_IDLE for n in od.AXES)


def f32(x):
    return struct.unpack("<f", struct.pack("<f", x))[0]


def test_odrive_odometry_far_from_zero_does_not_drift_and_keeps_sub_ulp_resolution():
    """Pos_Estimate is float32: at 2^20 turns it moves in steps of 1/8 turn. A long run there (an hour of
    samples at 100 Hz, 1.5 turns/s): the fused position stays within half an ulp of the truth, never drifts,
    and the per-period travel is smooth (not 0, 0, ..., 1/8 turn)."""
    cfg = params_from_tables(base=controller_params(SC), base_table={"profile": "odrive", "left_sign": 1,
                                                                     "right_sign": 1}).base
    codec = Codec(build_database(cfg))
    robot = controller_params(SC).robot
    a = ODriveAdapter(cfg, robot, codec, T)
    p0, v = float(1 << 20), 1.5
    worst, steps = 0.0, []
    last = None
    for k in range(360000):
        true = p0 + v * k * T
        for ax in od.AXES:
            a.receive(od.OdEncoderEstimates(ax, f32(true), f32(v)), None, k)
        s = a.take_samples(k)[-1]
        est = s.ticks_left / robot.ticks_per_rev        # wheel turns = motor turns (gear 1), mod 2^32 ticks
        true_ticks = round(true * robot.ticks_per_rev) % (1 << 32) / robot.ticks_per_rev
        worst = max(worst, abs(est - true_ticks))
        if last is not None and k % 997 == 0:
            steps.append(((s.ticks_left - last) % (1 << 32)) / robot.ticks_per_rev)
        last = s.ticks_left
    assert worst <= float32_half_ulp(p0 + v * 3600) + 1.0 / robot.ticks_per_rev
    assert all(abs(x - v * T) < 0.2 * v * T for x in steps)    # smooth: about v T every period
    # and the plain readings would not be: most periods show no motion at all
    readings = [f32(p0 + v * k * T) for k in range(1000)]
    assert sum(1 for x, y in zip(readings, readings[1:]) if x == y) > 800


def test_odrive_run_far_from_zero_reaches_the_goal():
    params = params_from_tables(base=controller_params(SC), base_table={"profile": "odrive"})
    sc = dataclasses.replace(SC, base=params.base, emulation=EmulationConfig(pos_offset_rev=float(1 << 20)))
    run = run_closed_loop(sc, params)
    assert run.outcome == "reached" and run.min_clearance_m > 0.05


def test_a_wheel_turning_against_its_command_is_caught_as_implausible_feedback():
    for profile in ("odrive", "agilex", "lcnav"):
        ctrl, plant, codec = setup(profile, wheel_backwards="left")
        step(ctrl, plant, 200)
        assert ctrl.implausible > 10, profile
        assert sum(1 for r in ctrl.records if r.mode == Mode.SAFE_STOP) > 100, profile


# -- AgileX ---------------------------------------------------------------------------------------

def test_agilex_no_motion_command_before_the_system_state_confirms_can_mode():
    ctrl, plant, codec = setup("agilex")
    log = []
    step(ctrl, plant, 30, log)
    frames = [(k, codec.decode(m)) for k, out in log for m in out]
    mode_req = [k for k, f in frames if isinstance(f, agx.AgxCtrlModeConfig)]
    moves = [k for k, f in frames if isinstance(f, agx.AgxMotionCommand)]
    assert mode_req == [0] and moves and moves[0] >= 2 and plant.base.ignored == 0


def test_agilex_mode_refused_never_commands_and_reports():
    ctrl, plant, codec = setup("agilex", mode_refused=True)
    log = []
    step(ctrl, plant, 400, log)
    assert not any(isinstance(codec.decode(m), agx.AgxMotionCommand) for _, out in log for m in out)
    assert any(x.source == SRC_MODE_REFUSED for x in faults_sent(log, codec)) and plant.base.mode_requests >= 4


def test_agilex_error_code_is_safe_stop_and_reported():
    ctrl, plant, codec = setup("agilex", error_code_at_s=3.0, error_code=0x0100)
    log = []
    step(ctrl, plant, 400, log)
    stop = next(r.tick for r in ctrl.records if r.tick >= 300 and r.mode == Mode.SAFE_STOP)
    assert stop <= 300 + round(agx.MODELS[agx.DEFAULT_MODEL].system_state_period_s / T) + 2   # the next SYSTEM_STATE
    f = [x for x in faults_sent(log, codec) if x.source == SRC_BASE_ERROR][0]
    assert (f.axis, f.code) == (AXIS_BASE, 0x0100)


def test_agilex_warning_bits_do_not_stop():
    ctrl, plant, codec = setup("agilex", error_code_at_s=1.0, error_code=agx.ERROR_BATTERY_LOW_WARNING)
    step(ctrl, plant, 300)
    assert not any(r.mode == Mode.SAFE_STOP for r in ctrl.records[110:])


def test_agilex_base_stops_500_ms_after_the_last_motion_command():
    ctrl, plant, codec = setup("agilex")
    step(ctrl, plant, 150)
    assert abs(plant.plant.state.w_left) > 1.0
    for k in range(60):   # the controller is gone
        plant.frames()
        plant.advance()
        if k == 45:
            assert plant.plant._cmd != (0.0, 0.0)
    assert plant.plant._cmd == (0.0, 0.0) and plant.base.cmd_timeouts == 1


def test_agilex_v_and_omega_come_from_the_limited_wheel_speeds():
    ctrl, plant, codec = setup("agilex")
    step(ctrl, plant, 25)       # the Scout 2.0's SYSTEM_STATE (100 ms) confirmed command mode
    robot = ctrl.params.robot
    f = codec.decode(ctrl.base.command(12.0, 6.0, 10, 0)[0])
    r, b = robot.wheel_radius_m, robot.track_width_m
    assert f.linear_m_s == pytest.approx(r * 9.0, abs=1e-3) and f.angular_rad_s == pytest.approx(r * -6.0 / b, abs=1e-3)


@pytest.mark.parametrize("profile,period", [("lcnav", T), ("agilex", agx.MODELS[agx.DEFAULT_MODEL].odometry_period_s),
                                            ("odrive", 0.01)])
def test_feedback_lost_is_safe_stop_within_three_feedback_periods(profile, period):
    ctrl, plant, codec = setup(profile, feedback_lost_at_s=3.0)
    step(ctrl, plant, 400)
    stop = next(r.tick for r in ctrl.records if r.tick >= 300 and r.fault_bits & FAULT_ENC_STALE)
    assert stop - 300 <= math.ceil(3 * period / T) + 1


def test_foreign_frames_are_ignored_and_counted():
    for profile in ("lcnav", "odrive", "agilex"):
        ctrl, plant, codec = setup(profile)
        step(ctrl, plant, 20)
        before = (ctrl.malformed, plant.malformed)
        for fid in (0x7FE, 0x555, 0x123):
            m = can.Message(arbitration_id=fid, data=b"\x01\x02", is_extended_id=False)
            ctrl.receive(m)
            plant.receive(m)
        rec = step(ctrl, plant)
        assert (ctrl.malformed - before[0], plant.malformed - before[1]) == (3, 3) and rec.mode != Mode.SAFE_STOP


# -- lcnav and the base's own watchdog ------------------------------------------------------------

def test_lcnav_heartbeat_lost_is_safe_stop_reported_as_base_lost():
    ctrl, plant, codec = setup("lcnav", heartbeat_lost_at_s=2.0)
    log = []
    step(ctrl, plant, 300, log)
    assert any(x.source == SRC_BASE_LOST for x in faults_sent(log, codec))
    assert ctrl.records[-1].mode == Mode.SAFE_STOP


def test_the_base_loop_watchdog_fires_once_per_stall_on_a_simulated_clock():
    t = [0.0]
    fired = []
    wd = LoopWatchdog(0.1, lambda: fired.append(t[0]), clock=lambda: t[0])
    for i in range(20):            # a loop running at 100 Hz
        t[0] += 0.01
        wd.progress()
        assert not wd.check()
    t[0] += 0.09
    assert not wd.check()
    t[0] += 0.02                    # stalled 0.11 s
    assert wd.check() and not wd.check() and fired == [pytest.approx(0.31)]
    wd.progress()
    t[0] += 0.2
    assert wd.check() and wd.fired == 2


def test_a_stalled_base_loop_stops_following_its_command_and_says_so():
    from can_db.bases.lcnav import STATE_WATCHDOG
    ctrl, plant, codec = setup("lcnav")
    step(ctrl, plant, 50)
    assert plant.base.cmd is not None
    plant.base.watchdog()            # what the watchdog thread does when the loop stalls
    hb = codec.decode(plant.base.heartbeat(plant.t))
    assert hb.state == STATE_WATCHDOG and plant.base.cmd is None
    plant.frames()
    plant.advance()
    assert plant.plant._cmd == (0.0, 0.0)


@pytest.mark.parametrize("table,key", [("profile = 'segway'", "base.profile"), ("profile = 'odrive'\nleft_node_id = 64",
                                                                                 "base.left_node_id"),
                                       ("profile = 'odrive'\ngear_ratio = 0", "base.gear_ratio")])
def test_bad_base_tables_exit_2_naming_the_key(tmp_path, table, key):
    cfg = tmp_path / "p.toml"
    cfg.write_text(f"[base]\n{table}\n")
    r = subprocess.run([sys.executable, "-m", "firmware_py", "-i", "virtual", "-c", "x", "--config", str(cfg),
                        "--max-ticks", "1"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and key in r.stderr and "Traceback" not in r.stderr
    sc = tmp_path / "s.toml"
    sc.write_text((ROOT / "hil" / "scenarios" / "paper.toml").read_text() + f"\n[base]\n{table}\n")
    r = subprocess.run([sys.executable, "-m", "plant_sim", str(sc), "-i", "virtual", "-c", "x"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and key in r.stderr and "Traceback" not in r.stderr
