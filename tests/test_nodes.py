"""The CAN node logic of both sides, without a bus: safety reactions, exact in ticks."""

from pathlib import Path

import can
import pytest

from can_db.codec import Codec, Goal, WheelCmd
from firmware_py import Mode, Params
from firmware_py.core.geometry import Pose
from firmware_py.node import (FAULT_ENC_E2E, FAULT_ENC_STALE, FAULT_LOST, FAULT_MALFORMED, FAULT_RANGE_STALE,
                              ControllerNode, bus_params)
from firmware_py.params import ConfigError, RobotGeometry
from firmware_py.runtime import Scheduler
from firmware_py.core.step import Target
from plant_sim import load_scenario
from plant_sim.node import STATE_CMD_TIMEOUT, STATE_RUNNING, PlantNode

ROOT = Path(__file__).resolve().parents[1]
SC = load_scenario(ROOT / "hil" / "scenarios" / "paper.toml")
T = 0.01


def pair():
    params = Params()
    ctrl = ControllerNode(params, T, start=Pose(*SC.start), target=Target(*SC.target))
    plant = PlantNode(SC, T)
    return ctrl, plant


def exchange(ctrl, plant, drop=lambda f: False):
    for f in plant.frames():
        if not drop(f):
            ctrl.receive(f)
    out = ctrl.tick()
    for f in out:
        plant.receive(f)
    plant.advance()
    return ctrl.records[-1], out


def decode_status(out):
    return next(Codec().decode(m) for m in out if m.arbitration_id == 0x110)   # CTRL_STATUS


def test_encoder_staleness_safe_stop_within_configured_periods_and_recovery():
    ctrl, plant = pair()
    n_stale = ctrl.params.runtime.stale_encoder_periods
    for _ in range(50):
        rec, _ = exchange(ctrl, plant)
    assert rec.mode != Mode.SAFE_STOP
    modes = []
    for i in range(n_stale + 2):
        rec, out = exchange(ctrl, plant, drop=lambda f: f.arbitration_id == 0x200)
        modes.append(rec.mode)
    # data from the last delivered tick is 1, 2, ..., n_stale periods old: still used; then SAFE_STOP
    assert all(m != Mode.SAFE_STOP for m in modes[:n_stale])
    assert modes[n_stale] == Mode.SAFE_STOP and rec.fault_bits & FAULT_ENC_STALE
    st = decode_status(out)
    assert st.mode == int(Mode.SAFE_STOP) and st.fault_bits & FAULT_ENC_STALE
    cmd = next(Codec().decode(m) for m in out if m.arbitration_id == 0x100)
    assert cmd.left_rad_s == 0.0 and cmd.right_rad_s == 0.0
    # the encoder counter skipped while frames were lost: the first fresh one is a sequence error
    rec, _ = exchange(ctrl, plant)
    assert rec.mode == Mode.SAFE_STOP and rec.fault_bits & FAULT_ENC_E2E
    rec, _ = exchange(ctrl, plant)
    assert rec.mode != Mode.SAFE_STOP and rec.fault_bits == 0


def test_range_staleness_safe_stop():
    ctrl, plant = pair()
    n = ctrl.params.runtime.stale_range_periods
    for _ in range(10):
        exchange(ctrl, plant)
    ranges = {ctrl.codec.frame_id(f"RANGES_{i}") for i in range(4)}
    modes = [exchange(ctrl, plant, drop=lambda f: f.arbitration_id in ranges)[0] for _ in range(n + 3)]
    assert any(r.mode == Mode.SAFE_STOP and r.fault_bits & FAULT_RANGE_STALE for r in modes)
    assert all(r.mode != Mode.SAFE_STOP for r in modes[:n - 1])


def test_one_corrupted_encoder_frame_is_rejected_and_counted_but_does_not_stop():
    """SAFE_STOP follows staleness, not one bad frame: the last sample is one period old, still fresh."""
    ctrl, plant = pair()
    for _ in range(10):
        exchange(ctrl, plant)
    frames = plant.frames()
    bad = bytearray(frames[0].data)
    bad[3] ^= 0xFF
    ctrl.receive(can.Message(arbitration_id=0x200, data=bytes(bad), is_extended_id=False))
    for f in frames[1:]:
        ctrl.receive(f)
    for f in ctrl.tick():
        plant.receive(f)
    plant.advance()
    rec = ctrl.records[-1]
    assert rec.mode != Mode.SAFE_STOP and rec.fault_bits & FAULT_ENC_E2E and ctrl.e2e_errors == 1
    rec, _ = exchange(ctrl, plant)   # next valid frame: its counter is +2 from the last accepted one: some lost
    assert rec.mode != Mode.SAFE_STOP and rec.fault_bits & FAULT_LOST and not rec.fault_bits & FAULT_ENC_E2E
    rec, _ = exchange(ctrl, plant)
    assert rec.mode != Mode.SAFE_STOP and rec.fault_bits == 0


def test_corrupted_frames_long_enough_give_safe_stop_by_staleness():
    ctrl, plant = pair()
    for _ in range(10):
        exchange(ctrl, plant)
    n = ctrl.stale_enc_ticks
    modes = []
    for _ in range(n + 2):
        frames = plant.frames()
        bad = bytearray(frames[0].data)
        bad[5] ^= 0x10
        ctrl.receive(can.Message(arbitration_id=0x200, data=bytes(bad), is_extended_id=False))
        for f in frames[1:]:
            ctrl.receive(f)
        for f in ctrl.tick():
            plant.receive(f)
        plant.advance()
        modes.append(ctrl.records[-1].mode)
    assert all(m != Mode.SAFE_STOP for m in modes[:n]) and modes[n] == Mode.SAFE_STOP
    assert ctrl.records[-1].fault_bits & FAULT_ENC_STALE


def test_malformed_frames_are_counted_and_ignored():
    ctrl, plant = pair()
    for _ in range(5):
        exchange(ctrl, plant)
    for m in (can.Message(arbitration_id=0x200, data=b"\x01\x02", is_extended_id=False),
              can.Message(arbitration_id=0x555, data=b"", is_extended_id=False),
              can.Message(arbitration_id=0x210, data=b"\xff" * 8, is_extended_id=True)):
        ctrl.receive(m)
    rec, _ = exchange(ctrl, plant)
    assert ctrl.malformed == 3 and rec.fault_bits & FAULT_MALFORMED and rec.mode != Mode.SAFE_STOP


def test_a_frame_whose_handling_raises_is_dropped_counted_and_said_once(monkeypatch):
    """Issue 34 #3: the supervised receive path. A bug or a bad value in one frame's handling (here
    the base adapter raising on every feedback frame) never ends the loop: each is counted by kind,
    reported as malformed, said once; without feedback the node goes to SAFE_STOP by staleness."""
    ctrl, plant = pair()
    for _ in range(5):
        exchange(ctrl, plant)

    def broken(frame, msg, k):
        raise ValueError("a value the handler did not expect")
    monkeypatch.setattr(ctrl.base, "receive", broken)
    modes = [exchange(ctrl, plant)[0].mode for _ in range(10)]
    kinds = ctrl.summary()["receive_errors"]
    assert len(kinds) >= 1 and all(k.startswith("ValueError on 0x") for k in kinds)
    assert sum(kinds.values()) >= 10 and ctrl.malformed == sum(kinds.values())
    said = [n for n in ctrl.notices if "could not be handled" in n]
    assert len(said) == len(kinds)                # once per kind, however many frames
    assert modes[-1] == Mode.SAFE_STOP            # the feedback it could not use is stale feedback


def test_goal_over_can_is_validated_and_applied():
    params = Params()
    ctrl = ControllerNode(params, T, start=Pose(*SC.start))
    plant = PlantNode(SC, T)
    rec, _ = exchange(ctrl, plant)
    assert rec.mode == Mode.IDLE
    tx = Codec()
    ctrl.receive(tx.encode(Goal(2.0, 0.0, 0.1)))
    rec, _ = exchange(ctrl, plant)
    assert rec.mode in (Mode.ATTRACTION, Mode.AVOIDANCE_ATTRACTIVE) and ctrl.state.target == Target(2.0, 0.0, 0.1)
    # a GOAL with a bad CRC is rejected, the old target stays
    g = bytearray(tx.encode(Goal(9.0, 9.0, 0.1)).data)
    g[0] ^= 0x55
    ctrl.receive(can.Message(arbitration_id=0x300, data=bytes(g), is_extended_id=False))
    exchange(ctrl, plant)
    assert ctrl.state.target == Target(2.0, 0.0, 0.1)


def test_plant_stops_after_command_timeout():
    ctrl, plant = pair()
    for _ in range(30):
        exchange(ctrl, plant)
    assert plant.base.state == STATE_RUNNING and abs(plant.plant.state.w_left) > 1.0
    for i in range(plant.cmd_timeout_periods):   # commands stop arriving: wheels keep the last set-point
        plant.frames()
        plant.advance()
        assert plant.base.state == STATE_RUNNING
    plant.frames()
    plant.advance()
    assert plant.base.state == STATE_CMD_TIMEOUT and plant.plant._cmd == (0.0, 0.0) and plant.cmd_timeouts == 1
    for _ in range(20):
        plant.frames()
        plant.advance()
    assert abs(plant.plant.state.w_left) < 1e-3 and abs(plant.plant.state.w_right) < 1e-3


def test_plant_rejects_commands_failing_e2e():
    plant = PlantNode(SC, T)
    tx = Codec()
    good = tx.encode(WheelCmd(1.0, 1.0))
    plant.receive(good)
    assert plant.base.cmd == (1.0, 1.0)
    plant.receive(good)   # repeated
    bad = bytearray(tx.encode(WheelCmd(5.0, 5.0)).data)
    bad[2] ^= 1
    plant.receive(can.Message(arbitration_id=0x100, data=bytes(bad), is_extended_id=False))
    assert plant.base.cmd == (1.0, 1.0) and plant.cmd_e2e_errors == 2


def test_plant_stops_following_after_three_rejected_commands_in_a_row():
    """A sender whose frames keep failing must not leave the base driving on the last good command."""
    from can_db.bases.lcnav import STATE_CMD_REJECTED
    plant = PlantNode(SC, T)
    tx = Codec()
    plant.receive(tx.encode(WheelCmd(2.0, 2.0)))
    plant.frames()
    plant.advance()
    forged = can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False)   # bad CRC
    for i in range(plant.base.emu.reject_limit):
        assert plant.base.cmd == (2.0, 2.0)
        plant.receive(forged)
    assert plant.base.cmd is None and plant.base.state == STATE_CMD_REJECTED and plant.base.rejected_stops == 1
    plant.frames()
    plant.advance()
    assert plant.plant._cmd == (0.0, 0.0)
    plant.receive(tx.encode(WheelCmd(1.0, 1.0)))   # the next valid command is followed again
    plant.frames()
    plant.advance()
    assert plant.base.state == STATE_RUNNING and plant.plant._cmd == (1.0, 1.0)


def test_bus_params_refuse_what_the_frames_cannot_carry():
    with pytest.raises(ConfigError, match="beam_max_range_m"):
        bus_params(Params(robot=RobotGeometry(beam_max_range_m=5.0)))
    with pytest.raises(ConfigError, match="perception"):
        from firmware_py.params import ControllerParams
        bus_params(Params(controller=ControllerParams(perception="oracle")))
    assert bus_params(Params()).robot.encoder_counter_bits == 24


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t

    def sleep(self, dt):
        assert dt >= 0
        self.t += dt


def test_scheduler_absolute_deadlines_no_drift_and_skips_missed_ticks():
    clk = FakeClock()
    s = Scheduler(0.01, clk, clk.sleep)
    starts = []
    work = [0.002] * 5 + [0.035] + [0.002] * 5   # one tick runs 3.5 periods
    for w in work:
        starts.append(clk.t)
        clk.t += w
        s.wait()
    rel = [round((x - 100.0) / 0.01, 9) for x in starts]
    assert rel[:6] == [0, 1, 2, 3, 4, 5]
    # tick 5 ran from 5.0 to 8.5 periods: deadlines 6, 7, 8 are skipped, the next tick starts at 9
    assert rel[6:] == [9, 10, 11, 12, 13]
    assert s.overruns == 1 and s.skipped == 3


class LateClock(FakeClock):
    """Sleeps overshoot by ``late_s`` (the kernel's wake-up latency); each clock read takes ``read_s``."""

    def __init__(self, late_s, read_s=1e-6):
        super().__init__()
        self.late_s, self.read_s, self.sleeps = late_s, read_s, []

    def __call__(self):
        self.t += self.read_s
        return self.t

    def sleep(self, dt):
        self.sleeps.append(dt)
        self.t += dt + self.late_s


def test_scheduler_spin_absorbs_wake_up_latency_smaller_than_the_spin():
    clk = LateClock(late_s=40e-6)
    s = Scheduler(0.001, clk, clk.sleep, spin_s=100e-6)
    starts = []
    for _ in range(20):
        clk.t += 200e-6            # the tick's work
        s.wait()
        starts.append(clk.t)
    # every sleep ends 100 µs early (plus the 40 µs latency): the tick starts within a clock read
    deadlines = [s.next - s.period_s * (20 - i) for i in range(20)]
    assert all(0.0 <= t - d <= 2e-6 for t, d in zip(starts, deadlines))
    assert s.overruns == 0 and s.lateness.quantile(0.99) <= 2.0   # µs (1 µs buckets)
    assert all(abs(x - (1000e-6 - 200e-6 - 100e-6)) < 5e-6 for x in clk.sleeps[1:])


def test_scheduler_without_spin_is_late_by_the_wake_up_latency():
    clk = LateClock(late_s=40e-6)
    s = Scheduler(0.001, clk, clk.sleep)
    for _ in range(20):
        clk.t += 200e-6
        s.wait()
    assert 39.0 <= s.lateness.quantile(0.5) <= 42.0


def test_scheduler_spin_is_bounded_by_the_period():
    with pytest.raises(ValueError, match="spin"):
        Scheduler(0.001, spin_s=0.001)


def _status_run(status_every: int, drop_ticks: set[int], n: int = 12):
    import dataclasses

    from firmware_py.params import RuntimeParams
    params = dataclasses.replace(Params(), runtime=RuntimeParams(status_every=status_every, stale_encoder_periods=1))
    ctrl = ControllerNode(params, T, start=Pose(*SC.start), target=Target(*SC.target))
    plant = PlantNode(SC, T)
    codec = Codec()
    statuses = []
    for k in range(n):
        for f in plant.frames():
            if k not in drop_ticks:
                ctrl.receive(f)
        out = ctrl.tick()
        assert out[0].arbitration_id == codec.frame_id("WHEEL_CMD")   # the command goes out every tick
        statuses += [codec.decode(m) for m in out if m.arbitration_id == codec.frame_id("CTRL_STATUS")]
        plant.advance()
    return statuses


def test_status_decimation_sends_every_nth_status_and_keeps_events_and_faults():
    every = _status_run(1, {4, 5})
    stale = [s.tick for s in every if s.fault_bits & FAULT_ENC_STALE]
    # two ticks without ENCODERS: stale on the second; the next one's counter jumped by 3, within
    # e2e_max_delta: "some data lost", accepted, fresh again
    assert stale == [5]
    assert every[6].fault_bits & FAULT_LOST
    fourth = _status_run(4, {4, 5})
    assert [s.tick for s in fourth] == [0, 4, 8]
    # the faults of ticks 5-6 reach the next status sent: OR-ed, not dropped
    assert fourth[2].fault_bits & FAULT_ENC_STALE and not fourth[1].fault_bits & FAULT_ENC_STALE
    # and so do the events of the ticks in between (same controller, same inputs: same events)
    assert [s.events for s in fourth] == [every[0].events, _or(s.events for s in every[1:5]),
                                         _or(s.events for s in every[5:9])]
    assert every[6].events, "leaving SAFE_STOP at tick 6 (no status sent there) is a controller switch"


def _or(values):
    out = 0
    for v in values:
        out |= v
    return out


def test_lockstep_refuses_decimated_status(tmp_path):
    import subprocess
    import sys
    cfg = tmp_path / "p.toml"
    cfg.write_text("[runtime]\nstatus_every = 10\n")
    r = subprocess.run([sys.executable, "-m", "firmware_py", "-i", "virtual", "-c", "x", "--mode", "lockstep",
                        "--config", str(cfg), "--max-ticks", "1"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "status_every" in r.stderr


def test_non_finite_command_is_replaced_by_zero_and_reported(monkeypatch):
    import dataclasses
    import math

    import firmware_py.node as node_mod
    from firmware_py.node import FAULT_NONFINITE
    from firmware_py.core.step import WheelCommand
    ctrl, plant = pair()
    real = node_mod.step

    def broken(*a):
        res = real(*a)
        return dataclasses.replace(res, command=WheelCommand(math.nan, 1.0))
    exchange(ctrl, plant)
    monkeypatch.setattr(node_mod, "step", broken)
    rec, out = exchange(ctrl, plant)
    codec = Codec()
    cmd = codec.decode(out[0])
    status = next(codec.decode(m) for m in out if m.arbitration_id == codec.frame_id("CTRL_STATUS"))
    assert (cmd.left_rad_s, cmd.right_rad_s) == (0.0, 0.0)
    assert status.fault_bits & FAULT_NONFINITE
    assert rec.w_left_rad_s == 0.0 and rec.fault_bits & FAULT_NONFINITE
    monkeypatch.setattr(node_mod, "step", real)
    _, out = exchange(ctrl, plant)
    status = next(codec.decode(m) for m in out if m.arbitration_id == codec.frame_id("CTRL_STATUS"))
    assert not status.fault_bits & FAULT_NONFINITE


@pytest.mark.parametrize("bad,src", [("busoff", 16), ("passive", 17)])
def test_bus_off_and_error_passive_stop_at_once_and_resume_only_with_fresh_feedback(bad, src):
    """Issue 34 #2: an error frame saying bus-off (or error-passive) is SAFE_STOP with its own CTRL_FAULT
    cause in the very next tick; error-active again (restarted) is not enough: the commands resume
    only after fresh base feedback from a later period. Every error frame is counted by kind."""
    from can_db import errframe as ef
    ctrl, plant = pair()
    for _ in range(20):
        rec, _ = exchange(ctrl, plant)
    assert rec.mode != Mode.SAFE_STOP
    frame = ef.error_frame(ef.CAN_ERR_BUSOFF) if bad == "busoff" else \
        ef.error_frame(0, ef.CAN_ERR_CRTL_TX_PASSIVE, tx_errors=130, rx_errors=4)
    ctrl.receive(frame)
    rec, out = exchange(ctrl, plant)
    assert rec.mode == Mode.SAFE_STOP and rec.fault_source == src
    cmd = next(Codec().decode(m) for m in out if m.arbitration_id == 0x100)     # WHEEL_CMD: zero
    assert cmd.left_rad_s == 0.0 and cmd.right_rad_s == 0.0
    for _ in range(5):                                   # it stays stopped while the state holds
        assert exchange(ctrl, plant)[0].mode == Mode.SAFE_STOP
    back = ef.error_frame(ef.CAN_ERR_RESTARTED) if bad == "busoff" else ef.error_frame(0, ef.CAN_ERR_CRTL_ACTIVE)
    ctrl.receive(back)
    rec = ctrl.tick() and ctrl.records[-1]               # no feedback in this period: still stopped
    assert rec.mode == Mode.SAFE_STOP and rec.fault_source == src
    plant.advance()
    modes = [exchange(ctrl, plant)[0].mode for _ in range(5)]
    assert modes[-1] != Mode.SAFE_STOP
    b = ctrl.summary()["bus"]
    assert b["state"] == ef.ACTIVE and sum(b["error_frames"].values()) == 2
    assert (b["bus_off_events"], b["passive_events"]) == ((1, 0) if bad == "busoff" else (0, 1))
    assert any("bus-off" in n or "error-passive" in n for n in ctrl.notices)


def test_error_frames_that_report_no_state_are_counted_not_acted_on():
    from can_db import errframe as ef
    ctrl, plant = pair()
    for _ in range(20):
        exchange(ctrl, plant)
    for f in (ef.error_frame(ef.CAN_ERR_LOSTARB), ef.error_frame(ef.CAN_ERR_PROT | ef.CAN_ERR_BUSERROR),
              ef.error_frame(0, ef.CAN_ERR_CRTL_RX_WARNING), ef.error_frame(ef.CAN_ERR_ACK),
              can.Message(arbitration_id=0x40, data=b"", is_error_frame=True)):   # bus-off with no data bytes
        ctrl.receive(f)
    rec, _ = exchange(ctrl, plant)
    kinds = ctrl.summary()["bus"]["error_frames"]
    assert kinds["lost-arbitration"] == 1 and kinds["protocol,bus-error"] == 1 and kinds["bus-off"] == 1
    assert rec.mode == Mode.SAFE_STOP and ctrl.receive_errors == {}      # the short bus-off frame still counts
