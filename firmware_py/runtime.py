"""The controller's I/O shell: the bus, the scheduler and the loops around ``ControllerNode``.

realtime: absolute deadlines (next += T, so no drift); at each tick every frame already received
is drained without blocking (the latest per ID wins inside the node), one core step runs, and its
frames are sent in the same tick. A tick that starts after its deadline is an overrun; deadlines
already missed are skipped, not bunched.
lockstep: one step per SYNC(k) from the base, on the inputs the base sent before it.
"""

from __future__ import annotations

import gc
import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Callable, TextIO

import can

from can_db.codec import FrameError
from can_db.link import BusLink
from can_db.process import request_realtime  # noqa: F401  (the controller's --rt; shared with the plant)
from firmware_py.node import ControllerNode

log = logging.getLogger("lcnav.controller")   #: the node's notices (a second sender, ...)

#: lockstep's sends may wait this long for a full transmit queue (s)
LOCKSTEP_SEND_TIMEOUT_S = 0.01
#: SYNC.Tick that ends a lockstep run (the simulated base sends it when its run is over)
SYNC_END = 0xFFFFFFFF


class Histogram:
    """Fixed 1 µs buckets up to ``limit_us`` plus running mean/std/max: constant memory for any run length."""

    def __init__(self, limit_us: int = 20000):
        from array import array
        self.buckets = array("I", [0]) * (limit_us + 1)
        self.n = 0
        self.mean = 0.0
        self._m2 = 0.0
        self.max = 0.0

    def add(self, seconds: float) -> None:
        us = seconds * 1e6
        self.n += 1
        d = us - self.mean
        self.mean += d / self.n
        self._m2 += d * (us - self.mean)
        if us > self.max:
            self.max = us
        i = int(us)
        self.buckets[i if 0 <= i < len(self.buckets) else len(self.buckets) - 1] += 1

    def quantile(self, q: float) -> float | None:
        if self.n == 0:
            return None
        target, acc = q * self.n, 0
        for i, c in enumerate(self.buckets):
            acc += c
            if acc >= target:
                return float(i)
        return float(len(self.buckets) - 1)

    def summary(self) -> dict:
        std = (self._m2 / (self.n - 1)) ** 0.5 if self.n > 1 else 0.0
        return {"n": self.n, "mean_us": round(self.mean, 2), "std_us": round(std, 2), "max_us": round(self.max, 2),
                "p50_us": self.quantile(0.5), "p99_us": self.quantile(0.99), "p999_us": self.quantile(0.999)}


class GcMonitor:
    """Counts the garbage collector's runs per generation and their pauses (via ``gc.callbacks``),
    and those that ran inside a tick (the loop sets ``in_tick`` around a tick's work): a collection
    there is a pause the control step did not cause, and at 1 kHz a long one is an overrun.
    Diagnostic only; ``close()`` removes the callback."""

    def __init__(self, clock: Callable[[], float] = time.perf_counter):
        self.clock = clock
        self.count = [0, 0, 0]
        self.in_tick_count = 0
        self.in_tick = False
        self.pauses = Histogram()
        self.last_pause_s = [0.0, 0.0, 0.0]   #: each generation's latest pause (IdleCollector's estimate)
        self._t0 = 0.0
        gc.callbacks.append(self._cb)

    def _cb(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = self.clock()
        else:
            g = min(2, info.get("generation", 0))
            self.count[g] += 1
            dt = self.clock() - self._t0
            self.pauses.add(dt)
            self.last_pause_s[g] = dt
            if self.in_tick:
                self.in_tick_count += 1

    def close(self) -> None:
        if self._cb in gc.callbacks:
            gc.callbacks.remove(self._cb)

    def summary(self) -> dict:
        return {"collections_by_generation": list(self.count), "collections_in_tick": self.in_tick_count,
                "pause": self.pauses.summary()}


class IdleCollector:
    """The garbage collector moved out of the ticks, into the idle part of the period.

    While the loop runs, automatic collection is off (``gc.disable``; what was alive at the start is
    frozen out of every later collection, ``gc.freeze``). After each tick's work, ``idle(left_s)``
    collects what CPython's own schedule would have collected by then (its thresholds: generation 0
    after ``threshold0`` net new containers, the oldest generation whose count is over its
    threshold), if that generation's last pause fits in half the time left before the next tick;
    else a younger one that fits; else it waits for a later period. Never more than
    ``force_factor`` x ``threshold0`` containers wait: then generation 0 runs whatever the time
    (``forced``), so memory stays bounded on a loop with no idle time at all. Counting only; the
    step is untouched. ``clock`` is injectable (tests).
    """

    def __init__(self, monitor: GcMonitor | None = None, force_factor: int = 10,
                 counts: Callable[[], tuple[int, int, int]] = gc.get_count,
                 thresholds: Callable[[], tuple[int, ...]] = gc.get_threshold,
                 collect: Callable[[int], object] = gc.collect):
        self.monitor = monitor
        self.force_factor = force_factor
        self._counts, self._thresholds, self._collect = counts, thresholds, collect
        self.runs = [0, 0, 0]       #: collections run in idle time, by generation
        self.deferred = 0           #: periods in which a due collection did not fit and waited
        self.forced = 0             #: generation-0 runs that did not fit but could wait no longer
        self._was_enabled = False
        self._frozen = False

    def start(self, freeze: bool = True) -> None:
        self._was_enabled = gc.isenabled()
        gc.disable()
        if freeze and gc.get_freeze_count() == 0:   # (--rt froze at start-up already)
            gc.collect()
            gc.freeze()
            self._frozen = True

    def stop(self) -> None:
        """Automatic collection as it was (and what ``start`` froze collectable again: a loop run
        inside a longer process, as in the tests, leaves the process as it found it)."""
        if self._frozen:
            gc.unfreeze()
            self._frozen = False
        if self._was_enabled:
            gc.enable()

    def due(self) -> int:
        """The generation CPython would collect now (-1: none)."""
        c, th = self._counts(), self._thresholds()
        if c[0] <= th[0]:
            return -1
        return max(g for g in range(3) if g == 0 or (th[g] and c[g] > th[g]))

    def idle(self, left_s: float) -> int:
        """Collect in the ``left_s`` seconds before the next tick; the generation run, or -1."""
        gen = self.due()
        if gen < 0:
            return -1
        pauses = self.monitor.last_pause_s if self.monitor is not None else [0.0, 0.0, 0.0]
        for g in range(gen, -1, -1):
            if pauses[g] <= 0.5 * left_s:
                self._collect(g)
                self.runs[g] += 1
                return g
        if self._counts()[0] > self.force_factor * self._thresholds()[0]:
            self._collect(0)
            self.runs[0] += 1
            self.forced += 1
            return 0
        self.deferred += 1
        return -1

    def summary(self) -> dict:
        return {"idle_collections_by_generation": list(self.runs), "deferred": self.deferred, "forced": self.forced}


class Scheduler:
    """Absolute-deadline periodic timing with an injectable clock, so its logic is testable exactly."""

    def __init__(self, period_s: float, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep, spin_s: float = 0.0):
        """``spin_s`` > 0: sleep until ``spin_s`` before each deadline, then poll the clock up to it.
        The kernel's wake-up latency (tens of µs, more under load) then delays only the early
        wake-up, not the tick, at the cost of up to ``spin_s`` of CPU per period; for a controller
        with a CPU of its own (``--rt --cpu``)."""
        if not 0.0 <= spin_s < period_s:
            raise ValueError(f"spin must be in [0, period): {spin_s} s with a period of {period_s} s")
        self.period_s = period_s
        self.spin_s = spin_s
        self.clock, self.sleep = clock, sleep
        self.t0 = clock()             #: deadline 0: the first tick runs at once
        self.next = self.t0 + period_s
        self.index = 0                #: the deadline index of the tick about to run (skipped ones count)
        self.overruns = 0
        self.skipped = 0
        self.lateness = Histogram()   #: wake-up time minus deadline, like cyclictest's latency

    def rebase(self) -> None:
        """Deadline 0 is now: the set-up between making the scheduler and the first tick (the
        collection before the loop) is not a missed deadline. Only before the first tick."""
        self.t0 = self.clock()
        self.next = self.t0 + self.period_s

    def time_left(self) -> float:
        """Seconds to the next deadline (the idle part of the period; negative when late)."""
        return self.next - self.clock()

    def wait(self) -> bool:
        """Sleep to the next deadline. True when the tick just finished ran past it (an overrun).

        After an overrun, the deadlines that are already gone get no tick (counted in ``skipped``):
        the next tick starts at the first deadline still ahead, so late ticks are never bunched.
        """
        now = self.clock()
        if now <= self.next:
            if self.spin_s > 0.0:
                if self.next - now > self.spin_s:
                    self.sleep(self.next - self.spin_s - now)
                t = self.clock()
                while t < self.next:
                    t = self.clock()
            else:
                self.sleep(self.next - now)
                t = self.clock()
            self.lateness.add(max(0.0, t - self.next))
            self.next += self.period_s
            self.index += 1
            return False
        self.overruns += 1
        missed = math.floor((now - self.next) / self.period_s)
        self.skipped += missed + 1
        self.next += (missed + 1) * self.period_s
        self.sleep(max(0.0, self.next - self.clock()))
        self.next += self.period_s
        self.index += missed + 2
        return True


class ArrivalClock:
    """A frame's receive timestamp as a period of the loop's clock: the period it arrived in.

    The kernel stamps each frame as it arrives (SocketCAN and udp_multicast: SO_TIMESTAMPNS, on the
    wall clock); the loop keeps time on the monotonic clock. A frame that waited in the socket while
    this process was not scheduled is thereby judged by when it came, not by when it was read, so a
    starved tick never makes the base's feedback look stale or its wheels look too fast. A stamp that
    cannot be right (none, in the future, or older than ``max_age_s``: a bus without timestamps, a
    clock step) falls back to the coming tick's period, as in lockstep, and is counted.
    """

    def __init__(self, period_s: float, t0: float, clock: Callable[[], float] = time.monotonic,
                 wall: Callable[[], float] = time.time, max_age_s: float = 2.0):
        self.period_s, self.t0, self.clock, self.wall, self.max_age_s = period_s, t0, clock, wall, max_age_s
        self.offset = wall() - clock()
        self.unusable = 0            #: frames whose timestamp could not be used

    def resync(self) -> None:
        """Re-measure the wall clock against the monotonic one (it may be slewed or stepped)."""
        self.offset = self.wall() - self.clock()

    def period_of(self, timestamp: float, k_next: int) -> int:
        """The period ``timestamp`` (wall clock) fell in, at most ``k_next`` (the coming tick's)."""
        age = self.wall() - timestamp
        if not timestamp or not -0.001 <= age <= self.max_age_s:
            self.unusable += 1
            return k_next
        k = math.ceil((timestamp - self.offset - self.t0) / self.period_s - 1e-6)
        return k if k < k_next else k_next


class FeedbackTrigger:
    """Ticks on the arrival of the base's feedback instead of at fixed deadlines (``--trigger feedback``).

    ``wait()`` receives frames (each handed to the node as it arrives) until one of ``trigger_ids``
    completes a feedback sample, or until 1.5 periods after the last tick: then the tick runs anyway
    and the staleness rules decide (a ``watchdog`` tick). The controller then acts on feedback that
    is microseconds old instead of up to a period old, at the cost of following the base's clock.
    ``lateness`` is the time from the trigger frame's receive timestamp to the wake-up.
    """

    def __init__(self, period_s: float, link: BusLink, node: ControllerNode, trigger_ids,
                 clock: Callable[[], float] = time.monotonic, wall: Callable[[], float] = time.time):
        self.period_s = period_s
        self.link, self.node, self.trigger_ids = link, node, frozenset(trigger_ids)
        self.clock, self.wall = clock, wall
        self.arrivals: ArrivalClock | None = None   #: set by the loop: stamps the frames received here
        self.overruns = 0            # (a tick never misses a deadline here; kept for the stats' shape)
        self.skipped = 0
        self.watchdog_ticks = 0
        self.lateness = Histogram()
        self._last = self.t0 = clock()
        self.index = 0               #: the period of the tick about to run, on the clock from ``t0``

    def rebase(self) -> None:
        """As ``Scheduler.rebase``: the period clock starts now."""
        self._last = self.t0 = self.clock()

    def time_left(self) -> float:
        """Seconds to the next feedback expected (one period after the last); negative when late."""
        return self._last + self.period_s - self.clock()

    def wait(self) -> bool:
        deadline = self._last + 1.5 * self.period_s
        recv, receive, ids = self.link.recv, self.node.receive, self.trigger_ids
        arrivals = self.arrivals
        while True:
            timeout = deadline - self.clock()
            if timeout <= 0.0:
                self.watchdog_ticks += 1
                break
            m = recv(timeout)
            if m is None:
                continue
            if arrivals is not None:
                # the tick comes in the period after the last one at the earliest
                receive(m, arrivals.period_of(m.timestamp, max(self.index + 1, math.ceil(
                    (self.clock() - self.t0) / self.period_s - 1e-6))))
            else:
                receive(m)
            if m.arbitration_id in ids and self.node.base.has_samples():
                if m.timestamp:
                    self.lateness.add(max(0.0, self.wall() - m.timestamp))
                break
        self._last = self.clock()
        # ticks follow the base's clock, not fixed deadlines: the period they fall in, never repeated
        self.index = max(self.index + 1, math.ceil((self._last - self.t0) / self.period_s - 1e-6))
        return False


@dataclass
class LoopStats:
    ticks: int = 0
    overruns: int = 0
    skipped: int = 0
    send_errors: int = 0
    reports_shed: int = 0        #: report frames not sent for back-pressure (``ReportShedder``)
    watchdog_ticks: int = 0      #: feedback trigger: ticks run because no feedback came within 1.5 periods
    end_reason: str = ""
    exec_s_sum: float = 0.0
    exec_s_max: float = 0.0
    exec_hist: Histogram | None = None
    lateness: Histogram | None = None
    #: the cycle split (realtime): drain + decode inputs / node.tick (step, the command encoded and
    #: sent, the reports encoded) / the report frames sent; and the core step alone (within tick)
    phases: dict[str, Histogram] | None = None
    gc: GcMonitor | None = None
    collector: IdleCollector | None = None
    arrivals: ArrivalClock | None = None

    def add_exec(self, dt: float) -> None:
        self.ticks += 1
        self.exec_s_sum += dt
        if dt > self.exec_s_max:
            self.exec_s_max = dt
        if self.exec_hist is None:
            self.exec_hist = Histogram()
        self.exec_hist.add(dt)

    def as_dict(self) -> dict:
        return {"ticks": self.ticks, "overruns": self.overruns, "skipped": self.skipped,
                "send_errors": self.send_errors, "reports_shed": self.reports_shed, "watchdog_ticks": self.watchdog_ticks, "end_reason": self.end_reason,
                "exec": self.exec_hist.summary() if self.exec_hist else None,
                "lateness": self.lateness.summary() if self.lateness else None,
                "phases": {k: h.summary() for k, h in self.phases.items()} if self.phases else None,
                "timestamps_unusable": self.arrivals.unusable if self.arrivals else None,
                "gc": {**self.gc.summary(), **(self.collector.summary() if self.collector else {})} if self.gc else None}


class RecordWriter:
    """The controller's own per-tick record, flushed often so a crash loses at most a few lines."""

    def __init__(self, f: TextIO | None, flush_every: int = 50):
        self.f = f
        self.flush_every = flush_every
        self._n = 0
        self.error = ""        #: why the record stopped (a full disk): said once, the run goes on
        self.lost_rows = 0     #: ticks not recorded after that
        if f is not None:
            from firmware_py.node import RECORD_COLUMNS
            f.write(",".join(RECORD_COLUMNS) + "\n")
            f.flush()

    def write(self, node: ControllerNode) -> None:
        if not node.records:
            return
        if self.f is None or self.error:
            self.lost_rows += len(node.records) if self.error else 0
            node.records.clear()   # nobody asked for the record (or it cannot be written): never let it grow
            return
        try:
            for r in node.records:
                self.f.write(r.csv() + "\n")
            self._n += 1
            if self._n % self.flush_every == 0:
                self.f.flush()
        except OSError as e:
            # the record is for people, not for the robot: it stops, the control loop does not
            self.error = e.strerror or str(e)
            self.lost_rows += len(node.records)
            log.error(f"error: the record cannot be written ({self.error}): recording stops, the controller runs on")
        node.records.clear()

    def close(self, node: ControllerNode) -> None:
        self.write(node)
        if self.f is not None and not self.error:
            try:
                self.f.flush()
            except OSError as e:
                self.error = e.strerror or str(e)
                log.error(f"error: the record's last lines cannot be written ({self.error})")


def _send(link: BusLink, msgs: list[can.Message], stats: LoopStats, timeout: float = 0.0) -> None:
    """Realtime: never wait for the queue (timeout 0); lockstep waits a little, since there a lost
    reply costs a SYNC retry (0.25 s) and no deadline is at stake."""
    for m in msgs:
        if not link.send(m, timeout=timeout):
            stats.send_errors += 1


class ReportShedder:
    """Back-pressure on the bus: the reports give way to the commands.

    A send never blocks the tick (``BusLink.send``, timeout 0). When the transmit queue refuses a
    frame (``link.stats.tx_full`` grew), the rest of that period's reports are dropped unsent and
    the reports pause for ``skip`` periods, doubling while the refusals go on (up to ``max_skip``)
    and halving after each period without one. The command frames are always tried, first in each
    period: on a bus that cannot carry everything, what the base's watchdog waits for goes out, and
    the queue holds this period's frames rather than older reports. Plain counters; no clock."""

    def __init__(self, max_skip: int = 32):
        self.max_skip = max_skip
        self.skip = 0           #: current pause after a refusal (periods)
        self._wait = 0          #: periods left before reports are sent again
        self.shed = 0           #: report frames not sent because of back-pressure
        self.episodes = 0       #: periods in which the queue refused a frame

    def allow(self) -> bool:
        if self._wait > 0:
            self._wait -= 1
            return False
        return True

    def refused(self) -> None:
        self.episodes += 1
        self.skip = min(self.max_skip, max(1, 2 * self.skip))
        self._wait = self.skip

    def clear(self) -> None:
        self.skip //= 2

    def send_reports(self, link: BusLink, msgs: list[can.Message], stats: LoopStats, refused_before: bool) -> None:
        """The period's reports, after its command (``refused_before``: the command met a full queue)."""
        if refused_before or not self.allow():
            self.shed += len(msgs)
            if refused_before:
                self.refused()
            return
        full0 = link.stats.tx_full
        for i, m in enumerate(msgs):
            if not link.send(m, timeout=0.0):
                stats.send_errors += 1
                if link.stats.tx_full > full0:
                    self.shed += len(msgs) - i - 1
                    self.refused()
                    return
        self.clear()


def run_realtime(link: BusLink, node: ControllerNode, stop: threading.Event, rec: RecordWriter,
                 max_ticks: int | None = None, scheduler: Scheduler | None = None,
                 on_tick: Callable[[], None] | None = None, trigger_ids=None) -> LoopStats:
    """``trigger_ids``: tick on the base's feedback (``FeedbackTrigger``) instead of the scheduler."""
    sched = FeedbackTrigger(node.period_s, link, node, trigger_ids) if trigger_ids else \
        (scheduler or Scheduler(node.period_s))
    stats = LoopStats()
    stats.phases = {"drain": Histogram(), "tick": Histogram(), "send": Histogram(), "step": Histogram()}
    node.clock, node.step_hist = time.perf_counter, stats.phases["step"]   # the core step alone, inside "tick"
    stats.gc = GcMonitor()
    stats.collector = IdleCollector(stats.gc)
    stats.collector.start()
    sched.rebase()
    try:
        _realtime_loop(link, node, stop, rec, max_ticks, sched, stats, on_tick)
    finally:
        stats.collector.stop()
        stats.gc.close()
    stats.overruns, stats.skipped, stats.lateness = sched.overruns, sched.skipped, sched.lateness
    stats.watchdog_ticks = getattr(sched, "watchdog_ticks", 0)
    stats.end_reason = "stopped" if stop.is_set() else "max ticks"
    return stats


def _realtime_loop(link: BusLink, node: ControllerNode, stop: threading.Event, rec: RecordWriter,
                   max_ticks: int | None, sched, stats: LoopStats,
                   on_tick: Callable[[], None] | None) -> None:
    overrun = False
    perf = time.perf_counter
    drain_h, tick_h, send_h = stats.phases["drain"], stats.phases["tick"], stats.phases["send"]  # type: ignore[index]
    receive = node.receive
    arrivals = ArrivalClock(node.period_s, sched.t0, sched.clock)
    stats.arrivals = arrivals
    if isinstance(sched, FeedbackTrigger):
        sched.arrivals = arrivals
    k_next = 0

    def stamped(m: can.Message) -> None:
        receive(m, arrivals.period_of(m.timestamp, k_next))

    shedder = ReportShedder()
    full_before_cmd = [0]

    def emit(msgs: list[can.Message]) -> None:
        full_before_cmd[0] = link.stats.tx_full
        _send(link, msgs, stats)
    monitor, collector = stats.gc, stats.collector
    while not stop.is_set() and (max_ticks is None or stats.ticks < max_ticks):
        if monitor is not None:
            monitor.in_tick = True
        t0 = perf()
        k_next = sched.index
        node.begin(k_next)   # the period clock: deadlines that got no tick are time that passed
        arrivals.resync()
        link.drain(stamped)
        t1 = perf()
        out = node.tick(overrun, bus_error=not link.up, emit=emit)   # the command goes out inside the tick
        t2 = perf()
        shedder.send_reports(link, out, stats, link.stats.tx_full > full_before_cmd[0])
        stats.reports_shed = shedder.shed
        full_before_cmd[0] = link.stats.tx_full
        t3 = perf()
        drain_h.add(t1 - t0)
        tick_h.add(t2 - t1)
        send_h.add(t3 - t2)
        stats.add_exec(t3 - t0)
        rec.write(node)
        if node.auth is not None:
            node.auth.checkpoint()   # the freshness references, outside the step
        while node.notices:
            log.warning(node.notices.popleft())
        if on_tick:
            on_tick()
        if monitor is not None:
            monitor.in_tick = False
        if collector is not None:
            collector.idle(sched.time_left())   # the period's idle part, not inside the next tick
        overrun = sched.wait()


def run_lockstep(link: BusLink, node: ControllerNode, stop: threading.Event, rec: RecordWriter,
                 idle_exit_s: float = 10.0, max_ticks: int | None = None) -> LoopStats:
    """One step per SYNC(k). Ends on SYNC(end) (the base's run is over), on SIGTERM/``stop``, or when no
    SYNC came for ``idle_exit_s`` of wall time (the base is gone: ``end_reason`` says so)."""
    stats = LoopStats()
    sync_id = node.codec.frame_id("SYNC")
    last_out: list[can.Message] = []
    last_sync = -1
    idle_since = time.monotonic()
    perf = time.perf_counter
    stats.end_reason = "stopped"
    while not stop.is_set():
        if max_ticks is not None and stats.ticks >= max_ticks:
            stats.end_reason = "max ticks"
            break
        m = link.recv(timeout=0.2)
        if m is None or m.arbitration_id != sync_id:
            if m is not None:
                node.receive(m)
            if time.monotonic() - idle_since > idle_exit_s:
                stats.end_reason = f"base lost: no SYNC for {idle_exit_s:g} s"
                break
            continue
        try:
            k = node.codec.decode(m).tick  # type: ignore[union-attr]
        except FrameError:
            node.receive(m)
            continue
        if not node.codec.check_crc(m):
            continue   # a corrupted SYNC names no tick; the base sends it again
        idle_since = time.monotonic()
        if k == SYNC_END:       # the simulated base's run is over
            stats.end_reason = "run over (SYNC end)"
            break
        if k == last_sync:      # the base did not get our reply: send it again
            node.note_sent(last_out)   # (their echo is ours, not a second sender's)
            _send(link, last_out, stats, LOCKSTEP_SEND_TIMEOUT_S)
            continue
        t0 = perf()
        last_out = node.tick(bus_error=not link.up)
        _send(link, last_out, stats, LOCKSTEP_SEND_TIMEOUT_S)
        stats.add_exec(perf() - t0)
        last_sync = k
        rec.write(node)
        if node.auth is not None:
            node.auth.checkpoint()
        while node.notices:
            log.warning(node.notices.popleft())
    return stats
