"""AUTOSAR E2E profile 2 (the scheme of cantools' ``cantools.autosar.end_to_end`` helpers).

Profile 2: byte 0 is a CRC-8 (AUTOSAR polynomial 0x2F) over bytes 1..DLC-1 followed by a data ID
chosen by the 4-bit alive counter (low nibble of byte 1) from a list of 16 (the DBC attribute
``E2EDataIDs``). The sender increments the counter per frame; the receiver checks the CRC and the
counter's step: 1 is OK; 2..max_delta is "OK, some data lost" (profile 2's state for a tolerated
jump: the frame is valid and used, the frames in between are counted as lost); 0 is a repeated
(stale) frame and more than max_delta a wrong sequence: both rejected, and the receiver resyncs
on the new counter.

The CRC is ``can_db.layout.profile2_crc`` (table driven); cantools' ``compute_profile2_crc`` gives
the same byte (tests check it on random payloads) at ~5x the cost, which mattered at 1 kHz.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from can_db.layout import profile2_crc


class E2EStatus(enum.Enum):
    OK = "ok"
    OK_SOME_LOST = "some_lost"   #: accepted: counter jumped by 2..max_delta (frames in between lost)
    INITIAL = "initial"          #: first frame seen (accepted; no counter history yet)
    CRC_ERROR = "crc"
    REPEATED = "repeated"        #: same counter as the last accepted frame
    WRONG_SEQUENCE = "sequence"  #: counter jumped by more than max_delta


def protect(payload: bytes | bytearray, data_ids: tuple[int, ...], counter: int) -> bytearray:
    """Set the counter (low nibble of byte 1) and the CRC (byte 0) of an encoded frame."""
    b = bytearray(payload)
    b[1] = (b[1] & 0xF0) | (counter & 0x0F)
    b[0] = profile2_crc(b, data_ids[counter & 0x0F])
    return b


def crc_ok(payload: bytes | bytearray, data_ids: tuple[int, ...]) -> bool:
    if len(payload) < 2:
        return False
    return profile2_crc(payload, data_ids[payload[1] & 0x0F]) == payload[0]


@dataclass
class E2EReceiver:
    """Per-frame-ID receive state: checks CRC and counter continuity."""

    data_ids: tuple[int, ...]
    max_delta: int = 1
    last: int | None = None
    errors: int = 0
    lost: int = 0   #: frames known lost from accepted counter jumps

    def check(self, payload: bytes | bytearray) -> E2EStatus:
        if not crc_ok(payload, self.data_ids):
            self.errors += 1
            return E2EStatus.CRC_ERROR
        return self.check_counter(payload)

    def check_counter(self, payload: bytes | bytearray) -> E2EStatus:
        """The counter part of the check alone (where no CRC is computed: the in-process loop)."""
        if len(payload) < 2:
            self.errors += 1
            return E2EStatus.CRC_ERROR
        c = payload[1] & 0x0F
        if self.last is None:
            self.last = c
            return E2EStatus.INITIAL
        delta = (c - self.last) % 16
        if delta == 0:
            self.errors += 1
            return E2EStatus.REPEATED
        self.last = c   # resynchronise on the new counter either way
        if delta > self.max_delta:
            self.errors += 1
            return E2EStatus.WRONG_SEQUENCE
        if delta > 1:
            self.lost += delta - 1
            return E2EStatus.OK_SOME_LOST
        return E2EStatus.OK


#: statuses whose frame is valid and may be used
ACCEPTED = frozenset({E2EStatus.OK, E2EStatus.OK_SOME_LOST, E2EStatus.INITIAL})


@dataclass
class E2ESender:
    data_ids: tuple[int, ...]
    counter: int = field(default=0)

    def protect(self, payload: bytes | bytearray) -> bytearray:
        out = protect(payload, self.data_ids, self.counter)
        self.counter = (self.counter + 1) & 0x0F
        return out
