"""SocketCAN error frames (``linux/can/error.h``): what the interface says about the bus.

A CAN controller reports its own state (error-active, warning, error-passive, bus-off, restarted)
and the errors it saw (lost arbitration, protocol violations, no ACK, transceiver faults) as error
frames: ``CAN_ERR_FLAG`` set in the CAN ID, the error class as bits of the ID, details in the data
bytes. python-can delivers them as ``Message(is_error_frame=True)`` (SocketCAN receives every class
unless ``ignore_rx_error_frames``) but does not decode them, and cantools has no notion of them, so
the classes and the controller-status byte are read here, from the kernel's published ABI (the
values below are the header's; the header's own text says what each means).

Pure functions of a message; no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import can

# error class, in can_id (linux/can/error.h)
CAN_ERR_TX_TIMEOUT = 0x001   #: TX timeout (by the netdevice driver)
CAN_ERR_LOSTARB = 0x002      #: lost arbitration / data[0]: the bit
CAN_ERR_CRTL = 0x004         #: controller problems / data[1]
CAN_ERR_PROT = 0x008         #: protocol violations / data[2..3]
CAN_ERR_TRX = 0x010          #: transceiver status / data[4]
CAN_ERR_ACK = 0x020          #: no ACK on transmission
CAN_ERR_BUSOFF = 0x040       #: bus off
CAN_ERR_BUSERROR = 0x080     #: bus error (may flood)
CAN_ERR_RESTARTED = 0x100    #: controller restarted
CAN_ERR_CNT = 0x200          #: TX/RX error counters in data[6], data[7] are valid

CLASS_NAMES = {CAN_ERR_TX_TIMEOUT: "tx-timeout", CAN_ERR_LOSTARB: "lost-arbitration", CAN_ERR_CRTL: "controller",
               CAN_ERR_PROT: "protocol", CAN_ERR_TRX: "transceiver", CAN_ERR_ACK: "no-ack",
               CAN_ERR_BUSOFF: "bus-off", CAN_ERR_BUSERROR: "bus-error", CAN_ERR_RESTARTED: "restarted"}

# controller status, data[1]
CAN_ERR_CRTL_RX_OVERFLOW = 0x01
CAN_ERR_CRTL_TX_OVERFLOW = 0x02
CAN_ERR_CRTL_RX_WARNING = 0x04
CAN_ERR_CRTL_TX_WARNING = 0x08
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40   #: recovered to error-active

CRTL_NAMES = {CAN_ERR_CRTL_RX_OVERFLOW: "rx-overflow", CAN_ERR_CRTL_TX_OVERFLOW: "tx-overflow",
              CAN_ERR_CRTL_RX_WARNING: "rx-warning", CAN_ERR_CRTL_TX_WARNING: "tx-warning",
              CAN_ERR_CRTL_RX_PASSIVE: "rx-passive", CAN_ERR_CRTL_TX_PASSIVE: "tx-passive",
              CAN_ERR_CRTL_ACTIVE: "active"}

#: the controller's state, as the error frames tell it (ISO 11898-1's fault confinement)
ACTIVE, WARNING, PASSIVE, BUS_OFF = "error-active", "error-warning", "error-passive", "bus-off"


@dataclass(frozen=True)
class BusError:
    """One error frame, decoded. ``state``: the controller state it reports, or None when it reports
    none (a lost arbitration, a protocol error: counted, not a state)."""

    classes: tuple[str, ...]           #: the error classes set in the ID, by name
    controller: tuple[str, ...] = ()   #: data[1]'s controller-status bits, by name
    state: str | None = None
    restarted: bool = False            #: the controller came back from bus-off
    tx_errors: int | None = None       #: the transmit error counter (data[6]) when the frame has it
    rx_errors: int | None = None       #: the receive error counter (data[7])

    @property
    def kind(self) -> str:
        """A short key for counters and logs: 'bus-off', 'controller:tx-passive', 'protocol', ..."""
        parts = [c if c != "controller" or not self.controller else "controller:" + "+".join(self.controller)
                 for c in self.classes]
        return ",".join(parts) or "unspecified"

    def describe(self) -> str:
        s = self.kind
        if self.tx_errors is not None:
            s += f" (TEC {self.tx_errors}, REC {self.rx_errors})"
        return s


def decode(msg: can.Message) -> BusError:
    """An error frame's classes, controller status and the state it implies. Raises ``ValueError``
    on a message that is not an error frame."""
    if not msg.is_error_frame:
        raise ValueError("not an error frame")
    cls = msg.arbitration_id & 0x1FFFFFFF
    data = bytes(msg.data) + bytes(8 - min(8, len(msg.data)))
    classes = tuple(n for bit, n in CLASS_NAMES.items() if cls & bit)
    crtl = data[1] if cls & CAN_ERR_CRTL else 0
    controller = tuple(n for bit, n in CRTL_NAMES.items() if crtl & bit)
    counters = (data[6], data[7]) if cls & CAN_ERR_CNT else (None, None)
    if cls & CAN_ERR_BUSOFF:
        state: str | None = BUS_OFF
    elif crtl & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
        state = PASSIVE
    elif crtl & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING):
        state = WARNING
    elif crtl & CAN_ERR_CRTL_ACTIVE or cls & CAN_ERR_RESTARTED:
        state = ACTIVE
    elif counters[0] is not None:
        # the counters alone (ISO 11898-1: passive at 128, warning at 96)
        worst = max(counters[0], counters[1])   # type: ignore[type-var]
        state = PASSIVE if worst >= 128 else WARNING if worst >= 96 else None
    else:
        state = None
    return BusError(classes, controller, state, bool(cls & CAN_ERR_RESTARTED), counters[0], counters[1])


def error_frame(classes: int, crtl: int = 0, tx_errors: int | None = None, rx_errors: int | None = None,
                timestamp: float = 0.0) -> can.Message:
    """An error frame as a driver would report it (for tests and fault injection)."""
    data = bytearray(8)
    data[1] = crtl
    if tx_errors is not None:
        classes |= CAN_ERR_CNT
        data[6], data[7] = tx_errors, rx_errors or 0
    if crtl:
        classes |= CAN_ERR_CRTL
    return can.Message(arbitration_id=classes, data=bytes(data), is_error_frame=True, is_extended_id=False,
                       timestamp=timestamp)
