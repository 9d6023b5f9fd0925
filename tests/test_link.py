"""The shared bus edge (can_db.link.BusLink): counting, failures as a state, backoff and re-open on a simulated clock."""

import errno

import can
import pytest

from can_db.link import BusLink


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


class FlakyBus(can.BusABC):
    """A bus whose send/recv raise ``fail`` (an OSError errno) while ``down`` is set."""

    def __init__(self, name="flaky"):
        super().__init__(channel=name)
        self.down = False
        self.fail = errno.ENETDOWN
        self.sent = []
        self.inbox = []
        self.closed = False

    def send(self, msg, timeout=None):
        if self.down:
            raise can.CanOperationError("Failed to transmit: Network is down", self.fail)
        self.sent.append(msg)

    def _recv_internal(self, timeout):
        if self.down:
            raise can.CanOperationError("Error receiving: Network is down", self.fail)
        return (self.inbox.pop(0), False) if self.inbox else (None, False)

    def shutdown(self):
        self.closed = True
        super().shutdown()


def msg(fid):
    return can.Message(arbitration_id=fid, data=b"\x00", is_extended_id=False)


def test_counts_frames_per_id_both_ways():
    bus = FlakyBus()
    link = BusLink(bus)
    for fid in (0x100, 0x100, 0x110):
        assert link.send(msg(fid))
    bus.inbox = [msg(0x200), msg(0x200), msg(0x210)]
    got = []
    assert link.drain(got.append) == 3
    assert link.stats.tx_by_id == {0x100: 2, 0x110: 1} and link.stats.rx_by_id == {0x200: 2, 0x210: 1}
    d = link.stats.as_dict()
    assert d["tx_by_id"] == {"0x100": 2, "0x110": 1} and d["errors"] == {}


def test_drain_is_bounded_so_a_flood_cannot_starve_the_loop():
    bus = FlakyBus()
    bus.inbox = [msg(0x000) for _ in range(1000)]
    link = BusLink(bus)
    assert link.drain(lambda m: None, limit=256) == 256 and len(bus.inbox) == 744


def test_an_outage_is_a_state_with_backoff_not_an_exception():
    clock = Clock()
    bus = FlakyBus()
    link = BusLink(bus, clock=clock, backoff_s=(0.1, 0.4))
    bus.down = True
    assert link.recv(0.0) is None and not link.up
    assert link.stats.errors == {"recv:ENETDOWN": 1} and link.stats.outages == 1
    # within the backoff nothing touches the bus: sends are dropped and counted
    assert not link.send(msg(0x100)) and link.stats.send_dropped == 1 and link.stats.errors == {"recv:ENETDOWN": 1}
    clock.t = 0.1   # backoff over: one retry, which fails again and doubles the backoff (0.2, then capped at 0.4)
    assert not link.send(msg(0x100))
    assert link.stats.errors["send:ENETDOWN"] == 1 and link._next_try == pytest.approx(0.3)
    clock.t = 0.35
    link.recv(0.0)
    assert link._next_try == pytest.approx(0.75)
    clock.t = 0.8
    link.recv(0.0)
    assert link._next_try == pytest.approx(1.2)   # capped at 0.4
    bus.down = False
    clock.t = 1.0
    assert not link.send(msg(0x100))              # still backing off: the bus is not touched
    clock.t = 1.25
    assert link.send(msg(0x100)) and link.up
    assert link.stats.down_s == pytest.approx(1.25) and link.stats.outages == 1
    assert link.stats.tx_by_id == {0x100: 1}


def test_a_bus_that_keeps_failing_is_reopened_with_its_filters():
    clock = Clock()
    first = FlakyBus("first")
    opened = []

    def opener():
        b = FlakyBus("second")
        b._is_filtered = True
        opened.append(b)
        return b
    link = BusLink(first, opener, clock=clock, backoff_s=(0.1, 0.1), reopen_after=2)
    first._is_filtered = True
    assert link.use_kernel_filters({0x200})
    first.down = True
    first.fail = errno.ENODEV
    for i in range(4):
        clock.t = 0.1 * i
        link.recv(0.0)
    assert opened and first.closed and link.stats.reopens == 1
    assert opened[0].filters == [{"can_id": 0x200, "can_mask": 0x7FF, "extended": False}]
    assert link.recv(0.0) is None and link.send(msg(0x100)) and link.up
    assert "recv:ENODEV" in link.stats.errors


def test_a_bus_that_cannot_be_opened_yet_is_retried():
    clock = Clock()
    tries = []

    def opener():
        tries.append(clock.t)
        if len(tries) < 3:
            raise can.CanInitializationError("no such device")
        return FlakyBus()
    link = BusLink(None, opener, clock=clock, backoff_s=(0.1, 1.0))
    assert not link.up and not link.send(msg(0x100))
    clock.t = 10.0
    assert not link.send(msg(0x100))          # 2nd try fails
    clock.t = 20.0
    assert link.send(msg(0x100)) and link.up  # 3rd works
    assert len(tries) == 3 and link.stats.errors == {"open:CanInitializationError": 2}
    with pytest.raises(ValueError):
        BusLink(None)


class BusyBus(FlakyBus):
    """A bus whose transmit queue holds ``room`` frames; a full queue refuses with ``how``."""

    def __init__(self, room=2, how="enobufs"):
        super().__init__("busy")
        self.room, self.how = room, how

    def send(self, msg, timeout=None):
        if len(self.sent) >= self.room:
            if self.how == "enobufs":
                raise can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)
            if self.how == "timeout":
                raise can.CanTimeoutError("send timed out")
            raise can.CanOperationError("Transmit buffer full")   # python-can socketcan: never writable
        super().send(msg, timeout)


@pytest.mark.parametrize("how,key", [("enobufs", "send:ENOBUFS"), ("full", "send:TXFULL"),
                                     ("timeout", "send:CanTimeoutError")])
def test_a_full_transmit_queue_is_back_pressure_not_an_outage(how, key):
    """Issue 34 #1: ENOBUFS / an unwritable socket / a send timeout drop the frame and count it; the
    link stays up (no backoff: the next frame is tried at once)."""
    bus = BusyBus(room=2, how=how)
    link = BusLink(bus, clock=Clock())
    assert link.send(msg(0x100)) and link.send(msg(0x100))
    assert not link.send(msg(0x100)) and link.up
    assert link.stats.tx_full == 1 and link.stats.send_dropped == 1 and link.stats.outages == 0
    assert link.stats.errors == {key: 1}
    bus.sent.clear()                      # the queue drained: the very next send goes out
    assert link.send(msg(0x100)) and link.stats.as_dict()["tx_full"] == 1


def test_a_link_down_is_still_an_outage():
    bus = FlakyBus()
    link = BusLink(bus, clock=Clock())
    for code in (errno.ENETDOWN, errno.ENODEV, errno.ENXIO):
        bus.down, bus.fail = True, code
        link.up = True
        assert not link.send(msg(0x100)) and not link.up
    assert link.stats.tx_full == 0 and link.stats.outages == 3


def test_reports_give_way_to_commands_under_back_pressure():
    """Issue 34 #1: a refusal drops the rest of the period's reports and pauses them (1, 2, 4, ...
    periods while refusals go on, halving after a clean period); commands are never shed."""
    from firmware_py.runtime import LoopStats, ReportShedder
    bus = BusyBus(room=10 ** 9)
    link, stats, sh = BusLink(bus, clock=Clock()), LoopStats(), ReportShedder(max_skip=8)
    reports = [msg(0x110), msg(0x112), msg(0x114)]
    sh.send_reports(link, reports, stats, refused_before=False)
    assert len(bus.sent) == 3 and sh.shed == 0
    bus.room = 4                                   # the queue fills after one more frame
    sh.send_reports(link, reports, stats, refused_before=False)
    assert len(bus.sent) == 4 and sh.shed == 1 and sh.skip == 1 and link.up   # 0x112 refused, 0x114 not tried
    sh.send_reports(link, reports, stats, refused_before=False)               # paused one period
    assert len(bus.sent) == 4 and sh.shed == 4
    sh.send_reports(link, reports, stats, refused_before=True)                # this period's command was refused
    assert sh.shed == 7 and sh.skip == 2
    assert [sh.allow() for _ in range(3)] == [False, False, True]
    bus.room = 10 ** 9
    sh.send_reports(link, reports, stats, refused_before=False)
    assert sh.skip == 1 and len(bus.sent) == 7
    sh.send_reports(link, reports, stats, refused_before=False)
    assert sh.skip == 0
