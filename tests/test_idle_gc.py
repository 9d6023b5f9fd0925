"""The garbage collector out of the controller's ticks: IdleCollector's schedule (injected counts)
and the realtime loop on a simulated clock, with ticks that make cyclic garbage."""

import gc
import threading

import can

from can_db.link import BusLink
from firmware_py import Params
from firmware_py.node import ControllerNode
from firmware_py.runtime import GcMonitor, IdleCollector, RecordWriter, Scheduler, run_realtime


class _Counts:
    def __init__(self, c=(0, 0, 0)):
        self.c = list(c)
        self.collected: list[int] = []

    def counts(self):
        return tuple(self.c)

    def collect(self, g):
        self.collected.append(g)
        # what gc.collect(g) does to the counts: younger ones reset, the next one up counts it
        for i in range(g + 1):
            self.c[i] = 0
        if g < 2:
            self.c[g + 1] += 1


def _collector(c: _Counts, pauses=(0.0, 0.0, 0.0)) -> IdleCollector:
    mon = GcMonitor()
    mon.close()                      # (no callback needed: the pauses are set by hand)
    mon.last_pause_s = list(pauses)
    return IdleCollector(mon, counts=c.counts, thresholds=lambda: (700, 10, 10), collect=c.collect)


def test_due_follows_cpythons_thresholds():
    c = _Counts((700, 0, 0))
    ic = _collector(c)
    assert ic.due() == -1                        # at the threshold, not over it
    c.c = [701, 3, 0]
    assert ic.due() == 0
    c.c = [701, 11, 0]
    assert ic.due() == 1                         # generation 1 has had more than 10 gen-0 runs
    c.c = [701, 11, 11]
    assert ic.due() == 2
    c.c = [10, 11, 11]
    assert ic.due() == -1                        # nothing runs before generation 0 is due


def test_idle_runs_what_fits_and_defers_what_does_not():
    c = _Counts((701, 11, 11))
    ic = _collector(c, pauses=(0.0001, 0.002, 0.020))
    assert ic.idle(0.010) == 1                   # gen 2 (20 ms) does not fit in 5 ms; gen 1 does
    assert c.collected == [1]
    c.c = [701, 0, 12]
    assert ic.idle(0.0001) == -1 and ic.deferred == 1   # not even gen 0 fits: waits
    c.c = [7001, 0, 12]
    assert ic.idle(0.0001) == 0 and ic.forced == 1      # 10x the threshold waiting: gen 0 regardless
    c.c = [701, 0, 12]
    assert ic.idle(0.050) == 2                   # a long idle part: the full collection
    assert ic.summary() == {"idle_collections_by_generation": [1, 1, 1], "deferred": 1, "forced": 1}


class _Clock:
    def __init__(self):
        self.t = 0.0

    def now(self):
        return self.t

    def sleep(self, s):
        self.t += max(0.0, s)


def test_no_collection_inside_a_tick_of_the_realtime_loop():
    junk = []

    def garbage():                 # inside the tick: 3,000 containers in cycles, dropped a tick later
        junk.clear()
        for _ in range(1000):
            a: list = []
            b = [a]
            a.append(b)
            junk.append({"a": a})
    clock = _Clock()
    bus = can.Bus(interface="virtual", channel="idle-gc", receive_own_messages=False)
    enabled = gc.isenabled()
    try:
        node = ControllerNode(Params(), 0.01, keep_record=False)
        stats = run_realtime(BusLink(bus), node, threading.Event(), RecordWriter(None), max_ticks=60,
                             scheduler=Scheduler(0.01, clock=clock.now, sleep=clock.sleep), on_tick=garbage)
    finally:
        bus.shutdown()
    d = stats.as_dict()["gc"]
    assert d["collections_in_tick"] == 0
    assert sum(d["idle_collections_by_generation"]) >= 30      # ~3,000 new containers a tick: one a tick
    assert gc.isenabled() == enabled and gc.get_freeze_count() == 0   # the process as it was


def test_without_the_collector_the_same_ticks_collect_inside():
    """The counter can fail: the same garbage with automatic collection on collects in the tick."""
    enabled = gc.isenabled()
    gc.enable()
    mon = GcMonitor()
    try:
        mon.in_tick = True
        for _ in range(3):
            x = [[] for _ in range(3000)]      # 3,000 containers > threshold 0 (700)
            del x
    finally:
        mon.close()
        if not enabled:
            gc.disable()
    assert mon.summary()["collections_in_tick"] >= 3


def test_the_set_up_before_the_first_tick_is_no_missed_deadline():
    """The collection before the loop can take longer than a period: deadline 0 is after it."""
    clock = _Clock()
    sched = Scheduler(0.01, clock=clock.now, sleep=clock.sleep)
    clock.t += 0.035                   # the set-up (gc.collect, gc.freeze) on a large heap
    sched.rebase()
    assert abs(sched.time_left() - 0.01) < 1e-12
    assert sched.wait() is False and sched.skipped == 0 and sched.overruns == 0
