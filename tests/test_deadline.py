"""Deadline truth: a controller tick that comes late is not a fault of the base.

Simulated clock, no bus. The base (the plant) runs every period, as a real base does whatever the
controller's CPU is doing; the controller misses deadlines in bursts (a starved process) and, at the
tick it gets, receives everything that arrived meanwhile, each frame stamped with the period it
arrived in (what ``firmware_py.runtime`` does from the kernel's receive timestamps).
"""

import random
from pathlib import Path

import pytest

from firmware_py import Mode, Params
from firmware_py.core.geometry import Pose
from firmware_py.node import ControllerNode
from firmware_py.runtime import ArrivalClock
from firmware_py.core.step import Target
from plant_sim import load_scenario
from can_db.bases.lcnav import Encoders
from can_db.codec import Codec
from plant_sim.node import PlantNode

ROOT = Path(__file__).resolve().parents[1]
SC = load_scenario(ROOT / "hil" / "scenarios" / "paper.toml")
T = 0.01


def starved_run(skips: set[int], *, period_clock: bool = True, base: str = "lcnav", n: int = 2600):
    """The closed loop at period T where the controller gets no tick at the deadlines in ``skips``.
    ``period_clock=False``: the controller is not told which deadline each tick is (every tick is
    the next period, and frames are stamped with the tick that reads them): the behaviour before."""
    params = Params()
    if base != "lcnav":
        from firmware_py.params import params_from_tables
        params = params_from_tables(base=params, base_table={"profile": base})
    ctrl = ControllerNode(params, T, start=Pose(*SC.start), target=Target(*SC.target))
    plant = PlantNode(SC, T, base=params.base)
    queue = []          # (arrival period, frame) not read yet
    modes = []
    for k in range(n):
        queue += [(k, f) for f in plant.frames()]
        if k not in skips:
            if period_clock:
                ctrl.begin(k)
            for kr, f in queue:
                ctrl.receive(f, kr if period_clock else None)
            queue = []
            for f in ctrl.tick():
                plant.receive(f)
            modes.append(ctrl.records[-1].mode)
            if modes[-1] == Mode.GOAL_REACHED:
                break
        if plant.advance():
            break
    return ctrl, plant, modes


def bursts(seed: int, n: int, every: int, longest: int) -> set[int]:
    """Deadlines missed in bursts of 1..``longest`` periods, about one burst per ``every`` periods."""
    rng = random.Random(seed)
    out: set[int] = set()
    k = 200                      # after bring-up
    while k < n:
        k += rng.randint(every // 2, every + every // 2)
        out.update(range(k, k + rng.randint(1, longest)))
    return out


@pytest.mark.parametrize("base", ["lcnav", "odrive", "agilex"])
def test_late_ticks_never_make_good_feedback_implausible(base):
    skips = bursts(seed=7, n=2600, every=25, longest=8)
    ctrl, plant, modes = starved_run(skips, base=base)
    assert ctrl.implausible == 0, ctrl.last_fault_text
    assert modes[-1] == Mode.GOAL_REACHED
    # nothing stopped the robot once it was up: the feedback was fresh at every tick it got
    first_drive = next(i for i, m in enumerate(modes) if m not in (Mode.SAFE_STOP, Mode.IDLE))
    assert Mode.SAFE_STOP not in modes[first_drive:]


def test_without_the_period_clock_the_same_schedule_is_rejected():
    """The cause the issue asked for: counted in ticks, the commands of the periods a late tick
    skipped are missing, the wheels seem to outrun them, the feedback is rejected and goes stale."""
    skips = bursts(seed=7, n=2600, every=25, longest=8)
    ctrl, _, modes = starved_run(skips, period_clock=False)
    assert ctrl.implausible > 0
    assert Mode.SAFE_STOP in modes[300:]


def test_a_stall_longer_than_the_base_timeout_is_not_implausible():
    """The controller stops for 0.5 s while driving: the base times out and stops its wheels (lcnav:
    after 3 periods without a command). Zero is in the range of every period without a command."""
    skips = set(range(700, 750))
    ctrl, plant, modes = starved_run(skips)
    assert ctrl.implausible == 0, ctrl.last_fault_text
    assert plant.cmd_timeouts >= 1          # the base did stop for want of commands
    assert modes[-1] == Mode.GOAL_REACHED


def test_stale_feedback_is_judged_by_arrival_not_by_the_tick_that_reads_it():
    """Feedback that stopped coming is stale after stale_encoder_periods of the period clock, even
    when no tick ran in between (a stopped base is still seen as stopped after a late tick)."""
    params = Params()
    ctrl = ControllerNode(params, T, start=Pose(*SC.start), target=Target(*SC.target))
    plant = PlantNode(SC, T)
    for k in range(300):
        ctrl.begin(k)
        for f in plant.frames():
            ctrl.receive(f, k)
        for f in ctrl.tick():
            plant.receive(f)
        plant.advance()
    assert ctrl.records[-1].mode != Mode.SAFE_STOP
    ctrl.begin(300 + params.runtime.stale_encoder_periods + 1)   # the base went silent, the tick came late
    ctrl.tick()
    assert ctrl.records[-1].mode == Mode.SAFE_STOP


def test_the_period_clock_cannot_go_back():
    ctrl = ControllerNode(Params(), T)
    ctrl.begin(5)
    with pytest.raises(ValueError, match="cannot go back"):
        ctrl.begin(4)


class _Clocks:
    def __init__(self):
        self.mono, self.wall_off = 100.0, 1.7e9

    def clock(self):
        return self.mono

    def wall(self):
        return self.mono + self.wall_off


def test_arrival_clock_stamps_the_period_a_frame_arrived_in():
    c = _Clocks()
    ac = ArrivalClock(0.01, t0=100.0, clock=c.clock, wall=c.wall)
    c.mono = 100.0 + 0.25                       # the tick of period 25 reads a frame
    arrived = 100.0 + 0.2034 + c.wall_off       # ... that arrived during period 21 (0.20-0.21 s)
    assert ac.period_of(arrived, 25) == 21
    assert ac.period_of(c.wall() + 0.5, 25) == 25      # from the future: not usable
    assert ac.period_of(0.0, 25) == 25                 # no timestamp
    assert ac.period_of(c.wall() - 10.0, 25) == 25     # older than max_age_s: a clock step
    assert ac.unusable == 3
    assert ac.period_of(100.0 + 0.2499 + c.wall_off, 25) == 25   # never after the coming tick


def _up_and_running(base: str = "lcnav", n: int = 300):
    params = Params()
    if base != "lcnav":
        from firmware_py.params import params_from_tables
        params = params_from_tables(base=params, base_table={"profile": base})
    ctrl = ControllerNode(params, T, start=Pose(*SC.start), target=Target(*SC.target))
    plant = PlantNode(SC, T, base=params.base)
    for k in range(n):
        ctrl.begin(k)
        for f in plant.frames():
            ctrl.receive(f, k)
        for f in ctrl.tick():
            plant.receive(f)
        plant.advance()
    assert ctrl.records[-1].mode != Mode.SAFE_STOP
    return ctrl, plant


def _fault_frame(out):
    from can_db.codec import Codec
    return [Codec().decode(m) for m in out if m.arbitration_id == 0x113][-1]   # the latest CTRL_FAULT


@pytest.mark.parametrize("base, axis", [("lcnav", 254), ("odrive", 1)])
def test_feedback_lost_is_named_in_ctrl_fault(base, axis):
    from firmware_py.bases import SRC_FEEDBACK_LOST
    from firmware_py.node import FAULT_ENC_STALE
    ctrl, plant = _up_and_running(base)
    # the base's feedback stops (for ODrive: the right axis's estimates only)
    lost = {ctrl.codec.frame_id("Right_Get_Encoder_Estimates")} if base == "odrive" else set(ctrl.base.feedback_ids)
    k = ctrl.k
    out = []
    for i in range(6):
        ctrl.begin(k + i)
        for f in plant.frames():
            if f.arbitration_id not in lost:
                ctrl.receive(f, k + i)
        out += ctrl.tick()
        plant.advance()
    rec = ctrl.records[-1]
    assert rec.mode == Mode.SAFE_STOP and rec.fault_bits & FAULT_ENC_STALE
    assert rec.fault_source == SRC_FEEDBACK_LOST
    fr = _fault_frame(out)
    assert fr.source == SRC_FEEDBACK_LOST and fr.axis == axis
    assert "no valid base feedback" in ctrl.last_fault_text


def test_ranges_lost_is_named_in_ctrl_fault():
    from firmware_py.bases import SRC_RANGES_LOST
    ctrl, plant = _up_and_running()
    k = ctrl.k
    for i in range(10):
        ctrl.begin(k + i)
        for f in plant.frames():
            if not 0x212 <= f.arbitration_id <= 0x215:
                ctrl.receive(f, k + i)
        ctrl.tick()
        plant.advance()
    assert ctrl.records[-1].mode == Mode.SAFE_STOP and ctrl.records[-1].fault_source == SRC_RANGES_LOST


def test_overload_stops_says_so_and_ends_with_the_load():
    """Most deadlines of a second without a tick: SAFE_STOP named 'overload' (CTRL_FAULT source 14,
    with the count); once ticks come on time again the stop ends by itself."""
    from firmware_py.bases import SRC_OVERLOAD
    from firmware_py.node import FAULT_OVERLOAD
    # one tick in three for 2 s, then every tick
    skips = {k for k in range(600, 800) if k % 3}
    ctrl, plant, modes = starved_run(skips)
    recs = ctrl.records
    over = [r for r in recs if r.fault_bits & FAULT_OVERLOAD]
    assert over and all(r.mode == Mode.SAFE_STOP and r.fault_source == SRC_OVERLOAD for r in over)
    assert ctrl.overload_ticks == len(over)
    assert min(r.tick for r in over) >= 600 and max(r.tick for r in over) < 900
    assert modes[-1] == Mode.GOAL_REACHED and ctrl.implausible == 0
    assert "overload" in ctrl.last_fault_text or any(r.fault_source == SRC_OVERLOAD for r in recs)


def test_a_few_late_ticks_are_no_overload():
    from firmware_py.node import FAULT_OVERLOAD
    ctrl, _, modes = starved_run(bursts(seed=3, n=2600, every=25, longest=8))
    assert not any(r.fault_bits & FAULT_OVERLOAD for r in ctrl.records)


def _delayed_then_on_time(delay_from: int, delay_to: int, delay: int, *, jump: int = 0, n: int = 2600,
                          delay_max_s: float | None = None):
    """The base's feedback frames of ticks ``delay_from`` .. ``delay_to`` arrive ``delay`` periods late
    (a forwarder that fell behind), each stamped with the period it was read in; then it catches up
    (what it held, in order, in one tick) and they are on time again.
    ``jump``: ticks added to the encoder counters from ``delay_to`` on (a stream that jumped)."""
    params = Params()
    if delay_max_s is not None:
        from firmware_py.params import params_from_tables
        params = params_from_tables(base=params, runtime={"feedback_delay_max_s": delay_max_s})
    ctrl = ControllerNode(params, T, start=Pose(*SC.start), target=Target(*SC.target))
    plant = PlantNode(SC, T, base=params.base)
    late: dict[int, list] = {}
    modes = []
    enc = ctrl.codec.frame_id("ENCODERS")
    codec = Codec()
    for k in range(n):
        ctrl.begin(k)
        for f in plant.frames():
            if f.arbitration_id == enc and jump and k >= delay_to:
                e = codec.decode(f)
                f = codec.encode(Encoders((e.ticks_left + jump) % (1 << 24), (e.ticks_right + jump) % (1 << 24),
                                          e.counter), strict=False)
            if f.arbitration_id == enc and delay_from <= k < delay_to:
                late.setdefault(k + delay, []).append(f)
                continue
            if f.arbitration_id == enc and k == delay_to:     # it catches up: what it held, in order
                for kk in sorted(late):
                    for g in late.pop(kk):
                        ctrl.receive(g, k)
            ctrl.receive(f, k)
        for f in late.pop(k, []):
            ctrl.receive(f, k)
        for f in ctrl.tick():
            plant.receive(f)
        modes.append(ctrl.records[-1].mode)
        if modes[-1] == Mode.GOAL_REACHED or plant.advance():
            break
    return ctrl, modes


def test_feedback_that_was_late_and_comes_on_time_again_is_taken_back():
    """ENCODERS 200 ms late for 4 s (a forwarder that fell behind), then on time: the on-time samples
    are judged against references stamped 200 ms after they were measured, the wheels seem to outrun
    their commands, and they are rejected; without taking a stream back (feedback_delay_max_s = 0,
    what the controller did before) every later one was too and the robot never drove again. The
    stream follows the commands and its jump is what 200 ms of delay explains: taken back, the robot
    drives on to the goal. (At 150 ms the one period of jitter the check allows either way covers
    the jump without a take-back.)"""
    ctrl, modes = _delayed_then_on_time(300, 700, 20)
    assert 0 < ctrl.implausible < 100 and ctrl.recovered >= 1, ctrl.last_fault_text
    assert modes[-1] == Mode.GOAL_REACHED
    never, modes = _delayed_then_on_time(300, 700, 20, delay_max_s=0.0)
    assert never.recovered == 0 and never.implausible > 1000 and modes[-1] == Mode.SAFE_STOP


def test_a_stream_that_jumped_is_never_taken_back():
    """Counters that jump by far more than any delay explains (a base that rebooted, frames replayed
    from long ago): rejected for good, the robot stays stopped (restart the controller)."""
    ctrl, modes = _delayed_then_on_time(300, 700, 1, jump=4000)
    assert ctrl.recovered == 0 and ctrl.implausible > 100
    assert modes[-1] == Mode.SAFE_STOP


@pytest.mark.parametrize("base", ["lcnav", "odrive", "agilex"])
def test_odometry_starts_at_the_first_sample_not_at_placeholder_ticks(base):
    """A controller (re)started beside a base whose wheels have turned for a while (its counters far
    from zero) ticks a few times before the first feedback arrives. Before, the placeholder ticks
    (0, 0) of those ticks became the odometry's reference and the first sample read as a jump: the
    restarted controller believed itself metres from its --start pose."""
    params = Params()
    if base != "lcnav":
        from firmware_py.params import params_from_tables
        params = params_from_tables(base=params, base_table={"profile": base})
    ctrl = ControllerNode(params, T, start=Pose(*SC.start), target=Target(*SC.target))
    plant = PlantNode(SC, T, base=params.base)
    plant.plant.state.angle_left, plant.plant.state.angle_right = 937.0, 412.0   # rad: the base drove before
    for _ in range(5):                   # no frame yet (the base's first cycle has not come)
        ctrl.tick()
    assert ctrl.state.odometry.pose == Pose(*SC.start)
    for _ in range(30):
        for f in plant.frames():
            ctrl.receive(f)
        for f in ctrl.tick():
            plant.receive(f)
        plant.advance()
    p, true = ctrl.state.odometry.pose, plant.plant.state     # odometry follows the robot from where it stood
    assert abs(p.x - true.x) < 0.02 and abs(p.y - true.y) < 0.02 and abs(p.theta - true.theta) < 0.05, (p, true)


@pytest.mark.parametrize("base", ["lcnav", "odrive", "agilex"])
def test_two_samples_that_arrive_in_one_period_are_not_implausible(base):
    """The base's sample of period k is held up (jitter on the base's side or in the kernel) and
    arrives in period k + 1 beside the sample of k + 1: both are stamped k + 1, zero time apart, while
    the wheels turn at speed. One period of arrival jitter is allowed either way, so the commands of
    the period before count (before, with both stamps in the latest period the allowance was the
    tolerance alone: 21 good samples rejected in an idle realtime run of 20 hard worlds)."""
    params = Params()
    if base != "lcnav":
        from firmware_py.params import params_from_tables
        params = params_from_tables(base=params, base_table={"profile": base})
    ctrl = ControllerNode(params, T, start=Pose(*SC.start), target=Target(*SC.target))
    plant = PlantNode(SC, T, base=params.base)
    held: list = []
    for k in range(1500):
        frames = plant.frames()
        ctrl.begin(k)
        for f in held:
            ctrl.receive(f, k)
        held = []
        for f in frames:
            if k % 37 == 0 and k > 200 and f.arbitration_id in ctrl.base.feedback_ids:
                held.append(f)            # arrives with the next period's frames
            else:
                ctrl.receive(f, k)
        for f in ctrl.tick():
            plant.receive(f)
        if ctrl.records[-1].mode == Mode.GOAL_REACHED or plant.advance():
            break
    assert ctrl.implausible == 0, ctrl.rejection_texts
    assert not any(r.mode == Mode.SAFE_STOP for r in ctrl.records[200:])
