"""A SecOC-style authenticator for chosen frames: who may command the robot.

Without a key any node on the bus can send a WHEEL_CMD or a GOAL with a valid E2E check (the CRC
and data IDs protect against corruption, not against a sender: they are public). With a 128-bit
key shared by the controller and the base (``[security] key_file``), each authenticated frame is
followed by its ``<NAME>_AUTH`` frame: the low 32 bits of a 64-bit freshness value and an
AES-128-CMAC (``cryptography``; never a hand-written cipher) over the frame's 11-bit ID, its
payload and the full freshness value, truncated to 32 bits (SecOC's usual truncation for classic
CAN is 24 to 32 bits).

Freshness: a per-frame-ID counter that only grows, so a frame recorded earlier and replayed later
is stale. The sender starts it from a value the shell gives it: a block reserved in
``freshness_file`` (persisted, as SecOC's freshness manager keeps it in non-volatile memory), so
it also grows across restarts. The receiver accepts a freshness value only above the last one it
accepted for that ID, reconstructing the high 32 bits from it; its own state starts empty, so
after the *receiver* restarts, the first authentic frame re-establishes the reference (until then
a frame recorded before the restart would pass: documented in the README).

Pairing: the receiver keeps the last few unauthenticated frames of each ID and accepts the one the
authenticator verifies, so a forged frame slipped between a frame and its authenticator costs
that command, never lets the forged one through.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from cryptography.hazmat.primitives.ciphers import algorithms
from cryptography.hazmat.primitives.cmac import CMAC

from can_db import files
from can_db.files import CutMessage

MAC_BITS = 32
PENDING = 4            #: unauthenticated frames kept per ID, waiting for their authenticator
FV_BLOCK = 1 << 20     #: freshness values reserved per write of the freshness file


class SecurityError(CutMessage, ValueError):
    """A bad [security] table; names the key."""


class KeyError_(SecurityError):
    """The key file is missing, unreadable or not a 128-bit key."""


def load_key(path: str | Path) -> bytes:
    """A 128-bit key from a file of this user's, mode 600 (no one else may read or change it; as ssh
    treats a private key): 32 hex digits (whitespace around them ignored) or 16 raw bytes. An
    all-zero key, or one that repeats a pattern of 1-4 bytes, is refused: it is no secret."""
    p = Path(path)
    raw = files.read_regular(p, KeyError_, "key file", limit=256, secret=True)
    text = raw.decode("ascii", "replace").strip()
    if len(text) == 32 and all(c in "0123456789abcdefABCDEF" for c in text):
        key = bytes.fromhex(text)
    elif len(raw) == 16:
        key = raw
    else:
        raise KeyError_(f"{p}: expected a 128-bit key: 32 hex digits, or 16 raw bytes; got {len(raw)} bytes")
    for n in (1, 2, 4):
        if key == key[:n] * (16 // n):
            raise KeyError_(f"{p}: the key repeats {key[:n].hex()} (a pattern of {n} byte{'s' if n > 1 else ''}): "
                            "no secret; generate one, e.g. python3 -c 'import secrets; print(secrets.token_hex(16))'")
    return key


def mac(key: bytes, frame_id: int, payload: bytes | bytearray, freshness: int) -> int:
    """Truncated AES-128-CMAC over ID (2 bytes, big-endian), payload and freshness (8 bytes)."""
    c = CMAC(algorithms.AES(key))
    c.update(struct.pack(">H", frame_id & 0x7FF) + bytes(payload) + struct.pack(">Q", freshness))
    return int.from_bytes(c.finalize()[:MAC_BITS // 8], "big")


def reserve_freshness(path: str | Path | None, block: int = FV_BLOCK) -> int:
    """The first freshness value this process may use: the block reserved in ``path`` (persisted
    before use, written atomically), or 1 without a file (tests, the in-process loop)."""
    if path is None:
        return 1
    p = Path(path)
    try:
        start = int(p.read_text().strip() or "0") if p.exists() else 0
    except (OSError, ValueError):
        raise KeyError_(f"{p}: the freshness file is unreadable; remove it only if no frame signed "
                        "before can be replayed") from None
    start = max(start, 1)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(str(start + block))
    os.replace(tmp, p)
    return start


@dataclass
class Signer:
    """The sending side: the authenticator frame's values for each authenticated frame."""

    key: bytes
    freshness: int = 1
    path: str | Path | None = None     #: the freshness file: another block is reserved when one runs out
    _limit: int = 0

    def __post_init__(self) -> None:
        self._limit = self.freshness + FV_BLOCK

    def sign(self, frame_id: int, payload: bytes | bytearray) -> tuple[int, int]:
        """(freshness low 32 bits, MAC) for this frame; the freshness value then grows."""
        fv = self.freshness
        self.freshness += 1
        if self.path is not None and self.freshness >= self._limit:
            self.freshness = reserve_freshness(self.path)
            self._limit = self.freshness + FV_BLOCK
        return fv & 0xFFFFFFFF, mac(self.key, frame_id, payload, fv)


@dataclass
class Verifier:
    """The receiving side: pending frames per ID, freshness per ID, counters of what failed."""

    key: bytes
    last_fv: dict[int, int] = field(default_factory=dict)
    pending: dict[int, list[bytes]] = field(default_factory=dict)
    rejected_mac: int = 0
    rejected_stale: int = 0
    unpaired: int = 0          #: frames dropped from the pending list without an authenticator

    def hold(self, frame_id: int, payload: bytes | bytearray) -> None:
        q = self.pending.setdefault(frame_id, [])
        q.append(bytes(payload))
        if len(q) > PENDING:
            q.pop(0)
            self.unpaired += 1

    def verify(self, frame_id: int, fv_low: int, tag: int) -> bytes | None:
        """The held payload this authenticator verifies (removed from the pending list), or None
        when none does (counted: bad MAC) or its freshness is not above the last accepted (stale)."""
        last = self.last_fv.get(frame_id)
        if last is None:
            fv = fv_low
        else:
            fv = (last & ~0xFFFFFFFF) | fv_low
            if fv <= last:
                fv += 1 << 32
        q = self.pending.get(frame_id, [])
        for i in range(len(q) - 1, -1, -1):
            if mac(self.key, frame_id, q[i], fv) == tag:
                if last is not None and fv <= last:
                    self.rejected_stale += 1
                    return None
                if last is not None and fv - last > (1 << 31):
                    # a jump of more than 2^31: the low bits came from a value older than the last
                    self.rejected_stale += 1
                    return None
                payload = q.pop(i)
                self.unpaired += i
                del q[:i]
                self.last_fv[frame_id] = fv
                return payload
        if last is not None and any(mac(self.key, frame_id, p, fv - (1 << 32)) == tag for p in q if fv >= 1 << 32):
            self.rejected_stale += 1   # a replay of an authentic frame from before the last accepted one
            return None
        self.rejected_mac += 1
        return None


@dataclass
class Authenticator:
    """One node's key material: which frames are authenticated, its signer and its verifier."""

    frames: frozenset[str]
    signer: Signer
    verifier: Verifier

    @classmethod
    def from_key(cls, key: bytes, frames, freshness: int = 1, freshness_file: str | Path | None = None
                 ) -> "Authenticator":
        return cls(frozenset(frames), Signer(key, freshness, freshness_file), Verifier(key))


AUTHENTICABLE = ("WHEEL_CMD", "GOAL", "ENCODERS")


@dataclass(frozen=True)
class SecurityConfig:
    """The [security] table, shared by the controller and the base: without a key, any node on the
    bus can command the robot."""

    key_file: str = field(default="", metadata={"doc": "file with the 128-bit key (32 hex digits); empty: no authentication"})
    authenticate: tuple[str, ...] = field(default=("WHEEL_CMD", "GOAL"),
                                          metadata={"doc": "frames sent with an authenticator: WHEEL_CMD, GOAL, ENCODERS"})
    freshness_file: str = field(default="", metadata={"doc": "where this node persists its freshness counter "
                                                             "(empty: <key_file>.<role>.fv)"})


def security_from_table(table: Mapping[str, Any] | None, where: str = "security", base: SecurityConfig | None = None,
                        relative_to: Path | None = None) -> SecurityConfig:
    """Validate a [security] table over ``base``; file names relative to ``relative_to`` (the params file's folder)."""
    cfg = base or SecurityConfig()
    if table is None:
        return cfg
    if not isinstance(table, Mapping):
        raise SecurityError(f"{where}: expected a table")
    vals: dict[str, Any] = {}
    for k, v in table.items():
        w = f"{where}.{k}"
        if k in ("key_file", "freshness_file"):
            if not isinstance(v, str):
                raise SecurityError(f"{w}: expected a file name, got {v!r}")
            if v and relative_to is not None and not Path(v).is_absolute():
                v = str((relative_to / v).resolve())
            vals[k] = v
        elif k == "authenticate":
            if not isinstance(v, (list, tuple)) or not all(isinstance(x, str) for x in v):
                raise SecurityError(f"{w}: expected a list of frame names, got {v!r}")
            bad = [x for x in v if x not in AUTHENTICABLE]
            if bad:
                raise SecurityError(f"{w}: no authenticator frame for {bad[0]} (known: {', '.join(AUTHENTICABLE)})")
            vals[k] = tuple(v)
        else:
            raise SecurityError(f"{w}: unknown key (known: authenticate, freshness_file, key_file)")
    out = SecurityConfig(**{**{f: getattr(cfg, f) for f in ("key_file", "authenticate", "freshness_file")}, **vals})
    if out.key_file:
        load_key(out.key_file)   # a key that cannot be read is a config error now, not a surprise later
    return out


def make_authenticator(cfg: SecurityConfig | None, role: str, persist: bool = True) -> Authenticator | None:
    """The node's Authenticator for ``cfg`` (None without a key). ``role`` ("controller", "base")
    names its freshness file beside the key unless ``freshness_file`` says otherwise; ``persist=False``
    starts the freshness at 1 (the in-process loop, tests)."""
    if cfg is None or not cfg.key_file:
        return None
    key = load_key(cfg.key_file)
    path = cfg.freshness_file or f"{cfg.key_file}.{role}.fv"
    start = reserve_freshness(path) if persist else 1
    return Authenticator.from_key(key, cfg.authenticate, start, path if persist else None)
