"""The bus edge both nodes share: a python-can bus whose every send and receive is guarded and counted.

A real bus goes away (``ip link set can0 down``, a driver reporting bus-off: ENETDOWN, ENODEV) or
is only busy (a full transmit queue: ENOBUFS, a socket that stays unwritable); the second is
back-pressure, counted apart (``tx_full``), never taken for an outage. python-can reports those as ``CanOperationError``/``OSError`` from
``send`` and ``recv``; left alone, one of them ends the process, and a controller that has exited
cannot command a stop when the bus returns. ``BusLink`` turns them into a state (``up``), counters
by kind and errno, and a retry with exponential backoff: first the same socket (a SocketCAN socket
outlives a link down/up), then, after ``reopen_after`` failed retries, a new bus from ``opener``
(the interface was deleted and re-created). The node above sees "no frame" and "not sent" and
applies its own staleness rules; nothing here decides what is safe.

It also counts what it sent and received per arbitration ID: the senders' own account, against
which a bus log is checked for completeness (``hil.buslog``).

No clock of its own: ``clock`` is injected (tests drive the backoff on a simulated clock).
"""

from __future__ import annotations

import errno as errno_mod
import time
from dataclasses import dataclass, field
from typing import Callable

import can


def _errno(e: BaseException) -> int | None:
    code = getattr(e, "error_code", None) or getattr(e, "errno", None)
    if code is None and e.__cause__ is not None:
        code = getattr(e.__cause__, "errno", None)
    return code if isinstance(code, int) else None


def _errno_name(e: BaseException) -> str:
    code = _errno(e)
    if code is not None:
        return errno_mod.errorcode.get(code, str(code))
    if is_backpressure(e) and not isinstance(e, can.CanTimeoutError):
        return "TXFULL"   # python-can's "Transmit buffer full": the socket stayed unwritable
    return type(e).__name__


#: errnos that mean the transmit queue is full, not that the interface is gone
BACKPRESSURE_ERRNOS = frozenset({errno_mod.ENOBUFS, errno_mod.EAGAIN, errno_mod.EWOULDBLOCK})


def is_backpressure(e: BaseException) -> bool:
    """A send that failed because the transmit queue is full (the kernel's ENOBUFS or EAGAIN, python-can's
    "Transmit buffer full" when the socket stayed unwritable for the send's timeout, a send timeout):
    the bus is busy, the interface is there. Anything else (ENETDOWN, ENODEV, ENXIO, a closed socket)
    is an outage."""
    if isinstance(e, can.CanTimeoutError):
        return True
    code = _errno(e)
    if code is not None:
        return code in BACKPRESSURE_ERRNOS
    return isinstance(e, can.CanOperationError) and "buffer full" in str(e).lower()


@dataclass
class LinkStats:
    """What the link saw: frames per ID each way, errors by 'send:ENETDOWN'-style key, outages."""

    tx_by_id: dict[int, int] = field(default_factory=dict)
    rx_by_id: dict[int, int] = field(default_factory=dict)
    errors: dict[str, int] = field(default_factory=dict)
    send_dropped: int = 0         #: frames not sent because the link was down or the send failed
    tx_full: int = 0              #: of those, refused by a full transmit queue (back-pressure, link still up)
    outages: int = 0              #: up -> down transitions
    reopens: int = 0              #: new buses opened after the old one kept failing
    down_s: float = 0.0           #: total time spent down

    def as_dict(self) -> dict:
        return {"tx_by_id": {f"0x{k:03X}": v for k, v in sorted(self.tx_by_id.items())},
                "rx_by_id": {f"0x{k:03X}": v for k, v in sorted(self.rx_by_id.items())},
                "errors": dict(sorted(self.errors.items())), "send_dropped": self.send_dropped,
                "tx_full": self.tx_full, "outages": self.outages, "reopens": self.reopens, "down_s": round(self.down_s, 6)}


class BusLink:
    """A guarded, counting wrapper around one python-can bus (see the module docstring)."""

    def __init__(self, bus: can.BusABC | None, opener: Callable[[], can.BusABC] | None = None, *,
                 clock: Callable[[], float] = time.monotonic, backoff_s: tuple[float, float] = (0.02, 1.0),
                 reopen_after: int = 3, count: bool = True):
        """``bus`` may be None when it could not be opened yet (then ``opener`` is required)."""
        if bus is None and opener is None:
            raise ValueError("BusLink needs a bus or an opener")
        self.bus = bus
        self.opener = opener
        self.clock = clock
        self.backoff_min_s, self.backoff_max_s = backoff_s
        self.reopen_after = reopen_after
        self.count = count
        self.stats = LinkStats()
        self.up = bus is not None
        self.last_error: str | None = None
        self.filters: list[dict] | None = None   #: re-applied to a re-opened bus
        self._backoff = self.backoff_min_s
        self._next_try = clock() if bus is None else 0.0
        self._down_since = clock() if bus is None else 0.0
        self._failed_tries = 0
        if bus is None:
            self.stats.outages = 1

    # -- state ----------------------------------------------------------------------------------
    def _fail(self, where: str, e: BaseException) -> None:
        key = f"{where}:{_errno_name(e)}"
        self.stats.errors[key] = self.stats.errors.get(key, 0) + 1
        self.last_error = f"{where}: {e}"
        now = self.clock()
        if self.up:
            self.up = False
            self.stats.outages += 1
            self._down_since = now
            self._backoff = self.backoff_min_s
            self._failed_tries = 0
        else:
            self._failed_tries += 1
            self._backoff = min(self.backoff_max_s, 2.0 * self._backoff)
        self._next_try = now + self._backoff

    def _ok(self) -> None:
        if not self.up:
            self.up = True
            self.stats.down_s += self.clock() - self._down_since
            self._failed_tries = 0
            self._backoff = self.backoff_min_s

    def _may_try(self) -> bool:
        """While down: only when the backoff has expired (re-opening the bus if it kept failing)."""
        if self.up:
            return True
        if self.clock() < self._next_try:
            return False
        if self.opener is not None and (self.bus is None or self._failed_tries >= self.reopen_after):
            old, self.bus = self.bus, None
            if old is not None:
                try:
                    old.shutdown()
                except Exception:  # noqa: BLE001 - a dead bus may fail to close in any way
                    pass
            try:
                self.bus = self.opener()
                self.stats.reopens += 1
                if self.filters is not None:
                    self.bus.set_filters(self.filters)
            except (can.CanError, OSError, ValueError) as e:
                self._fail("open", e)
                return False
        return self.bus is not None

    # -- I/O ------------------------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = 0.0) -> bool:
        """True when the frame went out. A full transmit queue (``is_backpressure``) is counted
        (``tx_full``) and the frame dropped with the link still up: the caller's next period sends a
        newer frame, never one queued behind. Any other failure marks the link down.

        ``timeout``: how long a full queue may block the caller (default 0: never; a control loop
        must not wait inside its tick for the bus)."""
        if not self._may_try():
            self.stats.send_dropped += 1
            return False
        try:
            self.bus.send(msg, timeout=timeout)  # type: ignore[union-attr]
        except (can.CanError, OSError) as e:
            self.stats.send_dropped += 1
            if is_backpressure(e):
                self.stats.tx_full += 1
                key = f"send:{_errno_name(e)}"
                self.stats.errors[key] = self.stats.errors.get(key, 0) + 1
                self._ok()      # the interface answered: it is up, only busy
                return False
            self._fail("send", e)
            return False
        self._ok()
        if self.count:
            tx = self.stats.tx_by_id
            fid = msg.arbitration_id
            tx[fid] = tx.get(fid, 0) + 1
        return True

    def recv(self, timeout: float | None = 0.0) -> can.Message | None:
        """The next frame, or None (nothing within ``timeout``, or the link is down: then the call
        waits out at most ``timeout`` so a caller's loop does not spin)."""
        if not self._may_try():
            if timeout:
                wait = min(timeout, max(0.0, self._next_try - self.clock()))
                if wait > 0.0:
                    time.sleep(wait)
            return None
        try:
            m = self.bus.recv(timeout=timeout)  # type: ignore[union-attr]
        except (can.CanError, OSError) as e:
            self._fail("recv", e)
            return None
        if m is not None:
            self._ok()
            if self.count:
                rx = self.stats.rx_by_id
                fid = m.arbitration_id
                rx[fid] = rx.get(fid, 0) + 1
        return m

    def drain(self, handle: Callable[[can.Message], None], limit: int = 256) -> int:
        """Hand every frame already received (at most ``limit``) to ``handle``, without blocking.

        The bound keeps a flood from starving the loop: what is left waits for the next period
        (the kernel's queue, not this loop, absorbs the burst)."""
        n = 0
        while n < limit:
            m = self.recv(0.0)
            if m is None:
                break
            handle(m)
            n += 1
        return n

    def use_kernel_filters(self, ids) -> bool:
        """Let the kernel (SocketCAN) or the adapter drop the frames this node does not consume.

        Only where the backend filters below python-can: BusABC's software filtering makes
        ``recv(timeout=0)`` return None on a filtered-out frame, which would end a non-blocking
        drain early and let inputs queue up; the nodes discard unwanted frames themselves. True
        when the filters are in place (and re-applied to a re-opened bus).
        """
        if self.bus is None:
            return False
        filters = [{"can_id": fid, "can_mask": 0x7FF, "extended": False} for fid in sorted(ids)]
        self.bus.set_filters(filters)
        if getattr(self.bus, "_is_filtered", False):
            self.filters = filters
            return True
        self.bus.set_filters(None)
        self.filters = None
        return False

    def shutdown(self) -> None:
        if self.bus is not None:
            try:
                self.bus.shutdown()
            except Exception:  # noqa: BLE001
                pass
            self.bus = None
        if not self.up:   # an outage still open at the end counts up to now
            self.stats.down_s += self.clock() - self._down_since
            self._down_since = self.clock()
