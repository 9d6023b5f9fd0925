"""A SecOC-style authenticator for chosen frames: who may command the robot.

Without a key any node on the bus can send a WHEEL_CMD or a GOAL with a valid E2E check (the CRC
and data IDs protect against corruption, not against a sender: they are public). With a 128-bit
key shared by the controller and the base (``[security] key_file``), each authenticated frame is
followed by its ``<NAME>_AUTH`` frame: the low 32 bits of a 64-bit freshness value and an
AES-128-CMAC (``cryptography``; never a hand-written cipher) over the frame's 11-bit ID, its
payload and the full freshness value, truncated to 32 bits (SecOC's usual truncation for classic
CAN is 24 to 32 bits).

Freshness: a per-node counter that only grows, so a frame recorded earlier and replayed later is
stale. Each node keeps a freshness state file per key and role (``<key_file>.<role>.fv``, as SecOC's
freshness manager keeps it in non-volatile memory; the file names its role and its key): the
sender's next reserved block (values are reserved in blocks before use, so a restart never reuses
one) and, per authenticated frame ID it receives, a ceiling: every value it ever accepted on that ID
is at most the ceiling, and after any restart it accepts only values above it. The ceiling is
written ahead (write-ahead, as the sending blocks): the shell raises it to the last accepted value
plus ``RX_MARGIN`` after a tick once the last accepted is within ``RX_MARGIN // 2`` of it, and the
verifier never accepts a value above the ceiling on disk: when it would, the ceiling is written
first, in the receive path, and a write that fails refuses the frame. So a checkpoint that cannot be
written (disk full, read-only, gone) costs commands, never a replay window, and the node names the
fault (``FAULT_FRESHNESS``: the controller stops; the process exits 4). At a clean stop the exact last
values are written. A lost, empty, corrupt, foreign, other-role or impossible state file refuses to
start (exit 2): starting from nothing would accept a recorded frame and reuse values the peers
reject. ``python -m can_db`` makes a key with fresh state (``keygen``) or resynchronises a node
explicitly (``resync``).

Sessions (lcnav's WHEEL_CMD, ENCODERS): the ceiling is one node's memory; it cannot know what a
sender sent while the node was down, nor survive a restored backup of either side. So each
receiver asks its sender at its start and at a refused frame (``*_FV_REQ`` with a fresh nonce); the
sender's answer (``*_FV``) gives its next value, and from then on every frame's MAC covers that
nonce, the session: a frame MAC'd in another session never verifies.

Challenges (GOAL): a goal source may be a one-shot program with no state of its own, and the
controller's memory (its ceiling) can be restored from a backup. So a GOAL is accepted only under a
challenge the running controller drew for it: the source sends ``GOAL_CHALLENGE_REQ`` with a fresh
nonce; the controller draws a random challenge (``os.urandom``), opens it (for ``CHALLENGE_PERIODS``
at most, one GOAL) and answers ``GOAL_CHALLENGE``: the challenge, MAC'd with the source's nonce, so
the source knows the answer is for its request. The GOAL's authenticator carries the challenge in
place of a freshness value and its MAC covers it. A GOAL recorded earlier covers a challenge that
is not open (replaying its request too only makes the controller draw another).

Pairing: the receiver keeps the last few unauthenticated frames of each ID and accepts the one the
authenticator verifies, so a forged frame slipped between a frame and its authenticator costs
that command, never lets the forged one through.
"""

from __future__ import annotations

import logging
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

from cryptography.hazmat.primitives.ciphers import algorithms
from cryptography.hazmat.primitives.cmac import CMAC

from can_db import files
from can_db.files import CutMessage

log = logging.getLogger("lcnav.secoc")

MAC_BITS = 32
PENDING = 8            #: unauthenticated frames kept per ID, waiting for their authenticator
MAC_BUDGET = 64        #: MACs a verifier computes per period at most (a flood of authenticators cannot starve the loop)
FV_BLOCK = 1 << 20     #: freshness values reserved per write of the freshness file
RX_MARGIN = 64         #: a receiver's stored reference lags its last accepted value by less than this
CHALLENGES = 4         #: challenges a receiver keeps open per ID (a flood of requests closes the oldest)
CHALLENGE_PERIODS = 200   #: periods a challenge stays open unused (2 s at 100 Hz): the source's round trip
TX_LIMIT = (1 << 32) - 2 * FV_BLOCK   #: a key's usable freshness: a receiver without a reference assumes high bits 0
STATE_MAGIC = "lcnav-freshness 3"
STATE_MAGIC_V2 = "lcnav-freshness 2"   #: references that lag (read and converted: ceiling = reference + RX_MARGIN)
#: a ceiling no sender can have reached: its values stop below TX_LIMIT (a state file claiming more is damaged)
RX_IMPOSSIBLE = TX_LIMIT + 2 * RX_MARGIN


class SecurityError(CutMessage, ValueError):
    """A bad [security] table; names the key."""


class KeyError_(SecurityError):
    """The key file is missing, unreadable or not a 128-bit key."""


def load_key(path: str | Path) -> bytes:
    """A 128-bit key from a file of this user's, mode 600 (no one else may read or change it; as ssh
    treats a private key): 32 hex digits (whitespace around them ignored) or 16 raw bytes of a binary file. A guessable key
    (``weak_key``: a repeated block, a monotone run) or 16 printable characters read as raw bytes (a
    password, a 64-bit key in hex) is refused, with how to make a key."""
    p = Path(path)
    raw = files.read_regular(p, KeyError_, "key file", limit=256, secret=True)
    text = raw.decode("ascii", "replace").strip()
    if len(text) == 32 and all(c in "0123456789abcdefABCDEF" for c in text):
        key = bytes.fromhex(text)
    elif len(raw) == 16:
        key = raw
        if all(0x20 <= c < 0x7F for c in raw):
            raise KeyError_(f"{p}: 16 printable characters read as raw bytes ({raw!r}): a password or a hex "
                            "string is no 128-bit key; the raw form is for binary files only. " + KEYGEN_HINT)
    else:
        raise KeyError_(f"{p}: expected a 128-bit key: 32 hex digits, or 16 raw bytes; got {len(raw)} bytes. "
                        + KEYGEN_HINT)
    why = weak_key(key)
    if why:
        raise KeyError_(f"{p}: {why}: no secret. " + KEYGEN_HINT)
    return key


KEYGEN_HINT = "Make one with: python -m can_db keygen KEYFILE (then copy it to the other node)"


def weak_key(key: bytes) -> str | None:
    """Why a 128-bit key is guessable, or None: a block shorter than the key repeated (period 1-8
    bytes, which includes all-zero), or a monotone run (bytes in constant steps over 8 or more, such
    as 00 01 02 ...). A key from a random source has such a pattern with probability under 1e-12."""
    n = len(key)
    for period in range(1, n // 2 + 1):
        if all(key[i] == key[i + period] for i in range(n - period)):
            return f"the key repeats {key[:period].hex()} (a pattern of {period} byte{'s' if period > 1 else ''})"
    steps = [(key[i + 1] - key[i]) % 256 for i in range(n - 1)]
    run = best = 1                       # equal consecutive steps, counted in bytes
    for i in range(n - 1):
        run = run + 1 if i > 0 and steps[i] == steps[i - 1] else 2
        best = max(best, run)
    if best >= 8:
        return f"the key has a monotone run of {best} bytes ({key.hex()})"
    return None


def mac(key: bytes, frame_id: int, payload: bytes | bytearray, freshness: int, challenge: int | None = None) -> int:
    """Truncated AES-128-CMAC over ID (2 bytes, big-endian), payload and freshness (8 bytes), and for
    a challenged frame (GOAL) 'CH' + the receiver's challenge (4 bytes: a length no other MAC has)."""
    c = CMAC(algorithms.AES(key))
    tail = b"" if challenge is None else b"CH" + struct.pack(">I", challenge & 0xFFFFFFFF)
    c.update(struct.pack(">H", frame_id & 0x7FF) + bytes(payload) + struct.pack(">Q", freshness) + tail)
    return int.from_bytes(c.finalize()[:MAC_BITS // 8], "big")


def sync_mac(key: bytes, resp_id: int, nonce: int, freshness: int) -> int:
    """The MAC of a freshness synchronisation answer: over its own frame ID, 'FV' + the request's
    nonce and the value (a frame ID and a payload length no data frame's MAC is computed over)."""
    return mac(key, resp_id, b"FV" + struct.pack(">I", nonce & 0xFFFFFFFF), freshness)


class FreshnessError(SecurityError):
    """A freshness state file that is lost, corrupt, of another key or role, used up or cannot be written."""


RECOVER = ("make a new key for all nodes (python -m can_db keygen KEY), or resynchronise this node "
           "explicitly (python -m can_db resync KEY --role ROLE; README: Who may command the robot). Never "
           "delete or edit it to get going, and do not restore an older copy: every frame accepted since "
           "would be accepted again")


def key_id(key: bytes) -> str:
    """A fingerprint of the key (8 hex digits of a CMAC): names the key a state file belongs to
    without revealing it."""
    c = CMAC(algorithms.AES(key))
    c.update(b"lcnav freshness state")
    return c.finalize()[:4].hex()


@dataclass
class FreshnessState:
    """One node's freshness under one key: what it may send next and what it last accepted."""

    key_id: str
    tx_next: int = 1                                       #: the first value of the next block to reserve
    rx: dict[int, int] = field(default_factory=dict)       #: frame ID -> ceiling (every accepted value <= it)
    clean: bool = True                                     #: rx exact (written at a clean stop), else written ahead
    role: str = ""                                         #: the node this state belongs to (controller, base)

    def text(self) -> str:
        lines = [STATE_MAGIC, f"key {self.key_id}", f"role {self.role}", f"tx {self.tx_next}",
                 f"clean {int(self.clean)}"]
        lines += [f"rx 0x{i:03X} {v}" for i, v in sorted(self.rx.items())]
        return "\n".join(lines) + "\n"


def parse_state(text: str, where: str) -> FreshnessState:
    lines = [ln.split() for ln in text.splitlines() if ln.strip()]
    if not lines:
        raise FreshnessError(f"{where}: the freshness state is empty (cut off or truncated); {RECOVER}")
    if len(lines) == 1 and len(lines[0]) == 1 and lines[0][0].lstrip("-").isdigit():
        raise FreshnessError(f"{where}: a freshness file of an earlier version (the sending counter only, "
                             f"no receiver references); resynchronise this node once: "
                             f"python -m can_db resync KEY --role ROLE")
    v2 = " ".join(lines[0]) == STATE_MAGIC_V2
    if " ".join(lines[0]) != STATE_MAGIC and not v2:
        raise FreshnessError(f"{where}: not a freshness state file (first line {' '.join(lines[0])[:40]!r}, "
                             f"expected {STATE_MAGIC!r}); {RECOVER}")
    st = FreshnessState(key_id="")
    seen = set()
    for n, ln in enumerate(lines[1:], 2):
        try:
            if ln[0] == "key" and len(ln) == 2:
                st.key_id = ln[1]
            elif ln[0] == "role" and len(ln) == 2 and ln[1].isidentifier() and not v2:
                st.role = ln[1]
            elif ln[0] == "tx" and len(ln) == 2:
                st.tx_next = int(ln[1])
            elif ln[0] == "clean" and len(ln) == 2 and ln[1] in ("0", "1"):
                st.clean = ln[1] == "1"
            elif ln[0] == "rx" and len(ln) == 3:
                fid, v = int(ln[1], 16), int(ln[2])
                if not 0 <= fid <= 0x7FF or v < 0 or v >= 1 << 64:
                    raise ValueError
                st.rx[fid] = v
            else:
                raise ValueError
        except ValueError:
            raise FreshnessError(f"{where}: line {n}: {' '.join(ln)[:60]!r} is not a freshness entry; {RECOVER}") from None
        seen.add(ln[0])
    need = {"key", "tx", "clean"} | (set() if v2 else {"role"})
    if not need <= seen:
        raise FreshnessError(f"{where}: incomplete (missing {', '.join(sorted(need - seen))}); {RECOVER}")
    if not 1 <= st.tx_next < 1 << 64:
        raise FreshnessError(f"{where}: tx {st.tx_next} is outside [1, 2^64); {RECOVER}")
    if v2:
        # version 2 kept references that lag the last accepted by less than RX_MARGIN unless clean
        st.rx = {i: v + (0 if st.clean else RX_MARGIN) for i, v in st.rx.items()}
        st.clean = True
    for fid, v in sorted(st.rx.items()):
        if v >= RX_IMPOSSIBLE:
            raise FreshnessError(f"{where}: rx 0x{fid:03X} {v} is impossible (no sender's freshness goes beyond "
                                 f"{TX_LIMIT}: every later frame would be refused as stale); {RECOVER}")
    return st


def read_state(path: str | Path, key: bytes, role: str = "") -> FreshnessState:
    """The node's state for ``key`` (and ``role`` when given); refuses (FreshnessError, naming the file
    and the remedy) a missing, unreadable, corrupt, foreign, other-role, impossible or used-up one."""
    p = Path(path)
    if not p.exists() and not p.is_symlink():
        raise FreshnessError(f"{p}: the freshness state of this key is missing (deleted, or never made: "
                             f"keygen makes it with the key); {RECOVER}")
    try:
        raw = files.read_regular(p, FreshnessError, "freshness state file", limit=64 * 1024)
    except FreshnessError as e:
        raise FreshnessError(f"{e}; {RECOVER}") from None
    st = parse_state(raw.decode("utf-8", "replace"), str(p))
    if st.key_id != key_id(key):
        raise FreshnessError(f"{p}: the state of another key (key id {st.key_id[:16]}, this key's is {key_id(key)}); "
                             f"use the file that was made with this key, or resync this node")
    if role and st.role and st.role != role:
        raise FreshnessError(f"{p}: the state of the {st.role} node, not of the {role}: a copy of another node's "
                             f"state would reuse its values and accept what it accepted; use this node's own "
                             f"file, or resync this node (python -m can_db resync KEY --role {role})")
    if role and not st.role:
        st.role = role     # version 2 named no role: the file's name did
    if st.tx_next + FV_BLOCK > TX_LIMIT:
        raise FreshnessError(f"{p}: the freshness of this key is used up (tx {st.tx_next}: a receiver that "
                             f"resynchronises assumes values below 2^32); make a new key for all nodes: "
                             f"python -m can_db keygen KEY")
    return st


def write_state(path: str | Path, st: FreshnessState) -> None:
    """Atomically and durably: a temporary file beside it, fsync, a rename, fsync of the folder (a power
    cut leaves the old state or the new, never an empty file); the temporary is removed if it fails."""
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            data = st.text().encode()
            if os.write(fd, data) != len(data):
                raise OSError(28, "short write")
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, p)
        try:
            dfd = os.open(p.parent, os.O_RDONLY)
        except OSError:
            dfd = -1      # a folder that cannot be opened (no read permission): the rename stands
        if dfd >= 0:
            try:
                os.fsync(dfd)
            except OSError:
                pass      # some filesystems refuse fsync on a folder; the file itself is synced
            finally:
                os.close(dfd)
    except OSError as e:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise FreshnessError(f"{p}: cannot write the freshness state: {e.strerror or e} "
                             f"(a writable directory with free space is needed; the node must not run "
                             f"without it)") from None


class FreshnessStore:
    """The shell's side of a node's freshness state: reserves blocks for the signer and ceilings for the
    verifier (written before they are used), and writes the exact references at a clean stop."""

    def __init__(self, path: str | Path, state: FreshnessState):
        self.path, self.state = Path(path), state
        #: the verifier's references at start: every value accepted before this start is at most these
        self.references = dict(state.rx)
        #: the ceilings on disk (the verifier reads this dict: it accepts nothing above them)
        self.ceiling: dict[int, int] = dict(state.rx)
        self.writes = 0
        self.failures = 0      #: writes that failed (each one reported by the node)
        self.error = ""        #: the last write failure (the node reports it as FAULT_FRESHNESS), empty when fine

    def reserve(self) -> int:
        """The first value of a newly reserved block (written before it is used)."""
        start = self.state.tx_next
        if start + FV_BLOCK > TX_LIMIT:
            raise FreshnessError(f"{self.path}: the freshness of this key is used up; make a new key "
                                 f"(python -m can_db keygen KEY)")
        self.state.tx_next = start + FV_BLOCK
        try:
            self._write(clean=False)
        except FreshnessError as e:
            self.state.tx_next = start       # not reserved: never used
            self._failed(e)
            raise
        return start

    def checkpoint(self, last_fv: Mapping[int, int]) -> bool:
        """After a tick: raise the ceilings that the last accepted values came within RX_MARGIN // 2
        of (and retry after a failure); True when written."""
        raise_ids = [i for i, v in last_fv.items() if i not in self.ceiling or self.ceiling[i] - v < RX_MARGIN // 2]
        if not raise_ids and not self.error:
            return False
        for i in raise_ids:
            self.state.rx[i] = last_fv[i] + RX_MARGIN
        try:
            self._write(clean=False)
        except FreshnessError as e:
            self._failed(e)
            return False
        return True

    def raise_ceiling(self, frame_id: int, fv: int) -> bool:
        """The verifier is about to accept ``fv`` above the ceiling on disk: write the new ceiling
        first (write-ahead); False (the frame is refused) when it cannot be written."""
        before = self.state.rx.get(frame_id)
        self.state.rx[frame_id] = max(fv + RX_MARGIN, before or 0)
        try:
            self._write(clean=False)
        except FreshnessError as e:
            if before is None:
                self.state.rx.pop(frame_id, None)
            else:
                self.state.rx[frame_id] = before
            self._failed(e)
            return False
        return True

    def close(self, last_fv: Mapping[int, int]) -> None:
        """At a clean stop: the exact references."""
        self.state.rx.update(last_fv)
        self._write(clean=True)

    def _failed(self, e: FreshnessError) -> None:
        if not self.error:
            log.error("%s; no frame is accepted above the ceiling on disk, the node reports FAULT_FRESHNESS "
                      "and retries after every tick", e)
        self.failures += 1
        self.error = str(e)

    def _write(self, clean: bool) -> None:
        self.state.clean = clean
        write_state(self.path, self.state)
        self.ceiling.clear()
        self.ceiling.update(self.state.rx)
        self.writes += 1
        self.error = ""


def new_state(path: str | Path, key: bytes, tx_next: int = 1, replace: bool = False, role: str = "") -> FreshnessState:
    """A fresh state for ``key`` and ``role`` (no references: the first authentic frame of each ID is
    accepted)."""
    p = Path(path)
    if p.exists() and not replace:
        raise FreshnessError(f"{p}: exists; a node's state is never overwritten by accident (resync replaces it)")
    if not role:
        role = p.name.rsplit(".", 2)[-2] if p.name.endswith(".fv") and p.name.count(".") >= 2 else "node"
        role = role if role.isidentifier() else "node"
    st = FreshnessState(key_id(key), tx_next, role=role)
    write_state(p, st)
    return st


@dataclass
class Signer:
    """The sending side: the authenticator frame's values for each authenticated frame."""

    key: bytes
    freshness: int = 1
    store: FreshnessStore | None = None   #: the persisted state: another block is reserved when one runs out
    failed: str = ""                      #: why the last block could not be reserved (empty: fine)
    #: per synchronised frame ID, the session: the nonce of the receiver's last request this signer
    #: answered; every frame of that ID is MAC'd under it (a frame of another session never verifies)
    sessions: dict[int, int] = field(default_factory=dict)
    _limit: int = 0

    def __post_init__(self) -> None:
        self._limit = self.freshness + FV_BLOCK

    def sign(self, frame_id: int, payload: bytes | bytearray) -> tuple[int, int]:
        """(freshness low 32 bits, MAC) for this frame; the freshness value then grows. A new block is
        reserved (written) before its first value is used; when that fails, no value is used: the
        frame goes out with no valid MAC (its receiver rejects it and stops) until a block is had."""
        if self.store is not None and self.freshness >= self._limit:
            try:
                self.freshness = self.store.reserve()
                self._limit = self.freshness + FV_BLOCK
                self.failed = ""
            except FreshnessError as e:
                if not self.failed:
                    log.error("%s: authenticated frames go out unsigned (their receiver stops) until a block "
                              "can be reserved", e)
                self.failed = str(e)
                return self.freshness & 0xFFFFFFFF, 0
        fv = self.freshness
        self.freshness += 1
        return fv & 0xFFFFFFFF, mac(self.key, frame_id, payload, fv, self.sessions.get(frame_id))

    def sync_reply(self, resp_id: int, nonce: int, frame_id: int) -> tuple[int, int]:
        """(next freshness value, MAC) for a receiver's synchronisation request on ``frame_id``: every
        frame of that ID this signer sends from now on has a value at least this one and is MAC'd
        under the request's nonce (the new session)."""
        fv = self.freshness
        self.sessions[frame_id] = nonce & 0xFFFFFFFF
        return fv & 0xFFFFFFFF, sync_mac(self.key, resp_id, nonce, fv)


@dataclass
class ChallengeSigner:
    """A source of challenged frames (GOAL): it asks the receiver for a challenge, checks the answer
    with its own nonce, and signs one frame under the challenge. It keeps no state between runs."""

    key: bytes
    resp_id: int                  #: the answer's frame ID (GOAL_CHALLENGE)
    nonce: int | None = None      #: the open request (None: none)
    challenge: int | None = None  #: the answer's challenge (None: not answered yet)
    answers_rejected: int = 0

    def request(self, nonce: int) -> int:
        """A new request with ``nonce`` (the caller draws it: os.urandom); the previous one is abandoned."""
        self.nonce, self.challenge = nonce & 0xFFFFFFFF, None
        return self.nonce

    def answer(self, challenge: int, tag: int) -> bool:
        """The receiver's answer: True when its MAC verifies with the open request's nonce."""
        if self.nonce is None or sync_mac(self.key, self.resp_id, self.nonce, challenge) != tag:
            self.answers_rejected += self.nonce is not None
            return False
        self.challenge = challenge
        return True

    def sign(self, frame_id: int, payload: bytes | bytearray) -> tuple[int, int]:
        """(the challenge, MAC) for one frame under the answered challenge, which is then used up."""
        if self.nonce is None or self.challenge is None:
            raise SecurityError("no answered challenge: request one and wait for the answer first")
        c = self.challenge
        self.nonce = self.challenge = None
        return c, mac(self.key, frame_id, payload, 0, c)


@dataclass
class Verifier:
    """The receiving side: pending frames per ID, freshness per ID, counters of what failed."""

    key: bytes
    last_fv: dict[int, int] = field(default_factory=dict)
    pending: dict[int, list[bytes]] = field(default_factory=dict)
    rejected_mac: int = 0
    rejected_stale: int = 0
    unpaired: int = 0          #: frames dropped from the pending list without an authenticator
    over_budget: int = 0       #: authenticators not checked: the period's MAC_BUDGET was spent (a flood)
    budget: int = MAC_BUDGET   #: MACs left in this period (``new_period`` refills it)
    #: the ceilings on disk (None: not persisted, no limit): a value above one is accepted only once
    #: ``extend`` has written a higher one
    ceiling: dict[int, int] | None = None
    extend: Callable[[int, int], bool] | None = None
    rejected_ceiling: int = 0  #: authentic fresh frames refused: their ceiling could not be written first
    #: IDs whose sender answers freshness synchronisation (lcnav's WHEEL_CMD, ENCODERS): nothing is
    #: accepted on them until an answer to this start's nonce has set the reference
    sync: set[int] = field(default_factory=set)
    synced: set[int] = field(default_factory=set)
    nonces: dict[int, int] = field(default_factory=dict)   #: ID -> the nonce of the open request
    sessions: dict[int, int] = field(default_factory=dict)  #: ID -> the nonce of the answered request: MACs cover it
    #: per synchronised ID, authenticators refused since the last accepted one: a sender that lost the
    #: session (it restarted) says so by these, and the shell asks again (``stalled``)
    refused_since_ok: dict[int, int] = field(default_factory=dict)
    resyncs: int = 0           #: answers that replaced a session (a sender that restarted, or asked again)
    unsynced: int = 0          #: authenticators refused because their ID was not synchronised yet
    sync_rejected: int = 0     #: answers whose MAC did not verify with the open nonce (forged, replayed)
    #: IDs whose frames must cover a challenge this node opened (GOAL): ID -> open (nonce, period opened)
    challenged: set[int] = field(default_factory=set)
    challenges: dict[int, list[tuple[int, int]]] = field(default_factory=dict)
    challenges_opened: int = 0
    challenges_dropped: int = 0   #: closed unused: a newer request took the place, or it expired
    unchallenged: int = 0      #: authenticators naming no open challenge (a replay, a source that did not ask)

    def new_period(self) -> None:
        """The node's period began: a fresh MAC budget (a flood costs at most MAC_BUDGET MACs a period)."""
        self.budget = MAC_BUDGET

    def _mac(self, frame_id: int, payload: bytes, fv: int) -> int | None:
        if self.budget <= 0:
            return None
        self.budget -= 1
        return mac(self.key, frame_id, payload, fv, self.sessions.get(frame_id))

    def hold(self, frame_id: int, payload: bytes | bytearray) -> None:
        q = self.pending.setdefault(frame_id, [])
        q.append(bytes(payload))
        if len(q) > PENDING:
            q.pop(0)
            self.unpaired += 1

    def verify(self, frame_id: int, fv_low: int, tag: int) -> bytes | None:
        """The held payload this authenticator verifies (removed from the pending list), or None
        when none does (counted: bad MAC) or its freshness is not above the last accepted (stale)."""
        got = self._verify(frame_id, fv_low, tag)
        if frame_id in self.synced:
            self.refused_since_ok[frame_id] = 0 if got is not None else self.refused_since_ok.get(frame_id, 0) + 1
        return got

    def stalled(self, frame_id: int, n: int = 1) -> bool:
        """A synchronised ID whose last ``n`` authenticators were all refused: the sender lost the
        session (it restarted, or its state went back) or a forger is busy. Asking again costs the
        sender one answer, and the session in use stays valid until the answer comes, so the shell asks
        at the first refusal (rate-limited): a restarted sender is heard again within two periods."""
        return frame_id in self.synced and self.refused_since_ok.get(frame_id, 0) >= n

    def _verify(self, frame_id: int, fv_low: int, tag: int) -> bytes | None:
        if frame_id in self.sync and frame_id not in self.synced:
            self.unsynced += 1     # this start has no reference from the sender yet: nothing is fresh
            return None
        last = self.last_fv.get(frame_id)
        if last is None:
            fv = fv_low
        else:
            fv = (last & ~0xFFFFFFFF) | fv_low
            if fv <= last:
                fv += 1 << 32
        q = self.pending.get(frame_id, [])
        if self.budget <= 0:
            self.over_budget += 1
            return None
        if frame_id in self.challenged:
            return self._verify_challenged(frame_id, fv_low, tag, q)
        for i in range(len(q) - 1, -1, -1):
            if self._mac(frame_id, q[i], fv) == tag:
                if last is not None and fv <= last:
                    self.rejected_stale += 1
                    return None
                if last is not None and fv - last > (1 << 31):
                    # a jump of more than 2^31: the low bits came from a value older than the last
                    self.rejected_stale += 1
                    return None
                ceil = self.ceiling
                if ceil is not None and (fv > ceil.get(frame_id, -1)) and (self.extend is None
                                                                           or not self.extend(frame_id, fv)):
                    self.rejected_ceiling += 1   # write-ahead failed: accepting it could be replayed after a restart
                    return None
                payload = q.pop(i)
                self.unpaired += i
                del q[:i]
                self.last_fv[frame_id] = fv
                return payload
        if last is not None and any(self._mac(frame_id, p, fv - (1 << 32)) == tag for p in q if fv >= 1 << 32):
            self.rejected_stale += 1   # a replay of an authentic frame from before the last accepted one
            return None
        self.rejected_mac += 1
        return None

    def _verify_challenged(self, frame_id: int, challenge: int, tag: int, q: list[bytes]) -> bytes | None:
        """A challenged frame (GOAL): its authenticator names an open challenge and its MAC covers it;
        the challenge is then closed (one frame each). No freshness counter: the challenge is the freshness."""
        open_ = self.challenges.get(frame_id, [])
        j = next((i for i, c in enumerate(open_) if c[0] == challenge), None)
        if j is None:
            self.unchallenged += 1     # not a challenge this start opened (or used up, or expired)
            return None
        for i in range(len(q) - 1, -1, -1):
            if self.budget <= 0:
                self.over_budget += 1
                return None
            self.budget -= 1
            if mac(self.key, frame_id, q[i], 0, challenge) == tag:
                payload = q.pop(i)
                self.unpaired += i
                del q[:i]
                del open_[j]
                return payload
        self.rejected_mac += 1
        return None

    def challenge(self, frame_id: int, resp_id: int, nonce: int, challenge: int, k: int) -> tuple[int, int] | None:
        """A source asks to send on ``frame_id`` (its request's ``nonce``, in period ``k``): ``challenge``
        (the shell draws it: os.urandom) is opened, and the answer is (challenge, its MAC over the
        source's nonce); None when the period's MAC budget is spent (the source asks again)."""
        if self.budget <= 0:
            self.over_budget += 1
            return None
        self.budget -= 1
        challenge &= 0xFFFFFFFF
        open_ = self.challenges.setdefault(frame_id, [])
        open_[:] = [c for c in open_ if c[0] != challenge]
        open_.append((challenge, k))
        if len(open_) > CHALLENGES:
            del open_[0]
            self.challenges_dropped += 1
        self.challenges_opened += 1
        return challenge, sync_mac(self.key, resp_id, nonce, challenge)

    def expire_challenges(self, k: int) -> None:
        """Close the challenges opened before period ``k - CHALLENGE_PERIODS`` (a GOAL held back, then sent late)."""
        for open_ in self.challenges.values():
            n = len(open_)
            open_[:] = [c for c in open_ if c[1] >= k - CHALLENGE_PERIODS]
            self.challenges_dropped += n - len(open_)

    def needs_sync(self, frame_id: int) -> bool:
        return frame_id in self.sync and frame_id not in self.synced

    def sync_request(self, frame_id: int, nonce: int) -> None:
        """A request goes out with ``nonce`` (the shell draws it from os.urandom): the answer must carry it."""
        self.nonces[frame_id] = nonce & 0xFFFFFFFF

    def sync_answer(self, frame_id: int, resp_id: int, fv: int, tag: int) -> bool:
        """The sender's answer: with a MAC over the open nonce, only values from ``fv`` on are accepted
        (frames sent before it, recorded while this node was down or refused, are stale). True when it
        synchronised."""
        nonce = self.nonces.get(frame_id)
        if nonce is None or self.budget <= 0:
            self.sync_rejected += nonce is not None
            return False
        self.budget -= 1
        if sync_mac(self.key, resp_id, nonce, fv) != tag:
            self.sync_rejected += 1
            return False
        del self.nonces[frame_id]
        # a new session: no frame MAC'd before this answer verifies in it, so the sender's value is the
        # reference even when it is lower than the last accepted (a sender whose state went back)
        self.resyncs += frame_id in self.sessions
        self.sessions[frame_id] = nonce
        self.last_fv[frame_id] = fv - 1
        self.refused_since_ok[frame_id] = 0
        self.synced.add(frame_id)
        return True


@dataclass
class Authenticator:
    """One node's key material: which frames are authenticated, its signer and its verifier."""

    frames: frozenset[str]
    signer: Signer
    verifier: Verifier
    store: FreshnessStore | None = None

    @classmethod
    def from_key(cls, key: bytes, frames, freshness: int = 1, store: FreshnessStore | None = None
                 ) -> "Authenticator":
        if store is None:
            v = Verifier(key)
        else:
            v = Verifier(key, last_fv=dict(store.references), ceiling=store.ceiling, extend=store.raise_ceiling)
        return cls(frozenset(frames), Signer(key, freshness, store), v, store)

    @property
    def failure(self) -> str:
        """Why the freshness state cannot be kept now (empty: fine): the node's FAULT_FRESHNESS."""
        return (self.store.error if self.store is not None else "") or self.signer.failed

    def checkpoint(self) -> None:
        """The shell, after a tick: persist the verifier's references when they moved enough."""
        if self.store is not None:
            self.store.checkpoint(self.verifier.last_fv)

    def close(self) -> str:
        """The shell, at a clean stop: the exact references; the error text if they could not be written."""
        if self.store is None:
            return ""
        try:
            self.store.close(self.verifier.last_fv)
        except FreshnessError as e:
            return str(e)
        return ""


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
    starts the freshness at 1 with no references (the in-process loop, tests). Raises
    FreshnessError when the state file is lost, corrupt, foreign, used up or not writable."""
    if cfg is None or not cfg.key_file:
        return None
    key = load_key(cfg.key_file)
    if not persist:
        return Authenticator.from_key(key, cfg.authenticate)
    store = FreshnessStore(state_path(cfg, role), read_state(state_path(cfg, role), key, role))
    start = store.reserve()
    return Authenticator.from_key(key, cfg.authenticate, start, store)


def state_path(cfg: SecurityConfig, role: str) -> str:
    return cfg.freshness_file or f"{cfg.key_file}.{role}.fv"
