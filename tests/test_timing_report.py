"""The timing harness's pure parts: cyclictest parsing and the per-phase cycle statistics."""

import threading

import can

from firmware_py import Params
from firmware_py.node import ControllerNode
from can_db.link import BusLink
from firmware_py.runtime import RecordWriter, Scheduler, run_realtime
from hil.timing import parse_cyclictest

CYCLICTEST_OUT = """# /dev/cpu_dma_latency set to 0us
000000 000000
000010 000005
000020 000090
000999 000002
001000 000001
001500 000001
# Total: 000000099
# Min Latencies: 00010
# Avg Latencies: 00025
# Max Latencies: 23673
# Histogram Overflows: 00003
"""


def test_parse_cyclictest_quantiles_and_stalls_over_a_period():
    cy = parse_cyclictest(CYCLICTEST_OUT, period_us=1000.0)
    assert cy["samples"] == 99 and cy["max_us"] == 23673 and cy["avg_us"] == 25
    assert cy["p50_us"] == 20 and cy["p99_us"] == 1500
    assert cy["over_period"] == 1 + 1 + 3        # the 1000 and 1500 µs buckets and the overflows
    assert "over_period" not in parse_cyclictest(CYCLICTEST_OUT)


class _Clock:
    """A simulated clock: time advances only when the scheduler sleeps."""

    def __init__(self):
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += max(0.0, s)


def test_realtime_loop_reports_drain_tick_and_send_phases():
    clock = _Clock()
    bus = can.Bus(interface="virtual", channel="phases", receive_own_messages=False)
    try:
        node = ControllerNode(Params(), 0.01, keep_record=False)
        stats = run_realtime(BusLink(bus), node, threading.Event(), RecordWriter(None), max_ticks=25,
                             scheduler=Scheduler(0.01, clock=clock.now, sleep=clock.sleep))
    finally:
        bus.shutdown()
    d = stats.as_dict()
    assert set(d["phases"]) == {"drain", "tick", "send", "step"}
    assert all(d["phases"][k]["n"] == 25 for k in d["phases"])
    assert d["exec"]["n"] == 25
    assert len(d["gc"]["collections_by_generation"]) == 3
    import gc as _gc
    assert not any(getattr(cb, "__self__", None) is stats.gc for cb in _gc.callbacks)   # removed at the end


def test_gc_monitor_counts_collections_and_pauses():
    import gc

    from firmware_py.runtime import GcMonitor
    mon = GcMonitor()
    try:
        gc.collect(0)
        gc.collect(2)
    finally:
        mon.close()
    s = mon.summary()
    assert s["collections_by_generation"][0] >= 1 and s["collections_by_generation"][2] >= 1
    assert s["pause"]["n"] >= 2
    n = s["pause"]["n"]
    gc.collect(0)
    assert mon.summary()["pause"]["n"] == n      # closed: no longer counting


def test_cpu_plan_gives_the_controller_a_cpu_of_its_own_with_rt():
    from hil.timing import cpu_plan
    assert cpu_plan(True, None, {0, 1}) == (1, {0})
    assert cpu_plan(True, 0, {0, 1, 2}) == (0, {1, 2})
    assert cpu_plan(False, None, {0, 1}) == (None, None)       # SCHED_OTHER runs: no placement
    assert cpu_plan(True, None, {0}) == (None, None)            # one CPU: nothing to separate
    import pytest
    with pytest.raises(ValueError, match="not one of"):
        cpu_plan(True, 5, {0, 1})


def test_profile_tool_reports_step_and_loop_figures(tmp_path):
    """hil.profile runs on a short scenario and reports the split it promises (figures, not limits)."""
    from hil.profile import profile_loop, profile_step
    sc = tmp_path / "s.toml"
    sc.write_text('name = "short"\n[start]\nx = 0.0\ny = 0.0\ntheta = 0.0\n[target]\nx = 1.0\ny = 0.0\n'
                  'radius = 0.1\n[[obstacle]]\nx = 0.5\ny = 0.45\nradius = 0.1\n')
    st = profile_step(sc, repeat=1)
    assert st["ticks"] > 10 and st["all"]["n"] == st["scan_ticks"]["n"] + st["between_scans"]["n"]
    assert st["scan_ticks"]["n"] > 0 and st["between_scans"]["n"] > 0
    lp = profile_loop(sc)
    assert set(lp["per_tick_us"]) == {"plant_frames", "controller_receive", "controller_tick", "plant_receive",
                                      "physics", "step_inside_tick"}
    assert lp["real_time_factor"] > 0


def test_steal_time_from_proc_stat():
    import os

    from hil.timing import _steal_delta, steal_seconds
    hz = os.sysconf("SC_CLK_TCK")
    before = "cpu  449134 0 56445 1752942 1149 0 3474 909 0 0\ncpu0 1 0 1 1 0 0 0 450 0 0\ncpu1 1 0 1 1 0 0 0 458 0 0\n"
    after = "cpu  449135 0 56448 1754936 1149 0 3474 912 0 0\ncpu0 1 0 1 1 0 0 0 450 0 0\ncpu1 1 0 1 1 0 0 0 461 0 0\n"
    assert steal_seconds(before)["cpu1"] == 458 / hz
    d = _steal_delta(before, after)
    assert d == {"cpu": round(3 / hz, 3), "cpu0": 0.0, "cpu1": round(3 / hz, 3)}
    assert _steal_delta("", "") is None
