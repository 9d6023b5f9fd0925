"""Typed frames and their codec: the plain data model beside the DBC (like cantools' Message/Signal).

``Codec.encode(frame)`` -> ``can.Message`` (range-checked, E2E-protected where the DBC says so,
with the codec's own per-frame alive counters); ``Codec.decode(msg)`` -> frame, raising
``FrameError`` for an unknown ID, a wrong DLC or an undecodable payload. E2E checking is stateful
per receiver: ``Codec.check(msg)`` returns an ``E2EStatus``.

This module has lcnav's own frames (``robot.dbc``); each base protocol's frames are beside its DBC
in ``can_db.bases``. A ``Codec`` knows every frame of the database it is given (default: the
lcnav profile; ``can_db.bases.build_database`` for the others). Both processes and the in-process
loop use it, so the same quantisation applies whether or not a bus is in between.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass, fields
from typing import Any, Callable, ClassVar

__all__ = ["Codec", "Frame", "FrameError", "Sync", "CtrlStatus", "CtrlTelem", "CtrlPose", "CtrlFault", "CtrlMovers",
           "CtrlProgress", "RangePart",
           "Goal", "Auth", "FvRequest", "FvSync", "ChallengeRequest", "Challenge", "WheelCmd", "Encoders", "BaseStatus", "ENCODER_BITS", "ENCODER_MASK", "FRAMES",
           "split_scan", "encode_range", "decode_range", "e2e_data_ids"]

import can
import cantools

from can_db import load_database
from can_db.bases import FRAME_CLASSES
from can_db.bases.lcnav import ENCODER_BITS, ENCODER_MASK, BaseStatus, Encoders, WheelCmd
from can_db.e2e import E2EReceiver, E2ESender, E2EStatus, crc_ok
from can_db.frame import Frame, FrameError
from can_db.layout import MessageLayout

NO_ECHO_RAW_M = 4.095     #: RANGES code for "no echo within max range"
BEAMS_PER_FRAME = 4
RANGE_FRAMES = 4
MAX_BEAMS = BEAMS_PER_FRAME * RANGE_FRAMES
@dataclass(frozen=True)
class Sync(Frame):
    tick: int
    counter: int = 0
    MESSAGE: ClassVar[str] = "SYNC"
    SIGNALS: ClassVar[dict[str, str]] = {"tick": "Tick", "counter": "Counter"}


@dataclass(frozen=True)
class CtrlStatus(Frame):
    mode: int
    phase: int = 0
    direction: int = 0
    saturated: int = 0
    events: int = 0
    guarantee_void: int = 0
    fault_bits: int = 0
    active_obstacle: int = 255
    scan_used: int = 0
    tick: int = 0
    counter: int = 0
    MESSAGE: ClassVar[str] = "CTRL_STATUS"
    SIGNALS: ClassVar[dict[str, str]] = {"mode": "Mode", "phase": "Phase", "direction": "Direction",
                                         "saturated": "Saturated", "events": "Events",
                                         "guarantee_void": "GuaranteeVoid", "fault_bits": "FaultBits",
                                         "active_obstacle": "ActiveObstacle", "scan_used": "ScanUsed",
                                         "tick": "Tick", "counter": "Counter"}


@dataclass(frozen=True)
class CtrlTelem(Frame):
    theta_tilde: float
    k1: float
    V_bs: float
    MESSAGE: ClassVar[str] = "CTRL_TELEM"
    SIGNALS: ClassVar[dict[str, str]] = {"theta_tilde": "ThetaTilde", "k1": "K1", "V_bs": "V_bs"}


@dataclass(frozen=True)
class CtrlMovers(Frame):
    """The supervisor for movers: its decision (firmware_py.core.supervisor), the movers followed,
    the predicted time to contact, the mover that decided it, its closing speed, and the counts."""

    supervisor: int
    movers: int
    ttc_s: float
    mover: int
    closing_m_s: float
    cornered: int
    held_s: float
    MESSAGE: ClassVar[str] = "CTRL_MOVERS"
    SIGNALS: ClassVar[dict[str, str]] = {"supervisor": "Supervisor", "movers": "Movers", "ttc_s": "Ttc",
                                         "mover": "Mover", "closing_m_s": "Closing", "cornered": "Cornered",
                                         "held_s": "Held"}


@dataclass(frozen=True)
class CtrlProgress(Frame):
    """Liveness (issue 31): how long the robot has stood still with a goal, why (``Hold`` in
    firmware_py.core.telemetry), what holds it, the dead ends and the route memory, and the stalls."""

    still_s: float
    hold: int
    held_by: int = 255
    dead_ends: int = 0
    tried: int = 0
    escape: int = 0
    stalls: int = 0
    longest_s: float = 0.0
    MESSAGE: ClassVar[str] = "CTRL_PROGRESS"
    SIGNALS: ClassVar[dict[str, str]] = {"still_s": "Still", "hold": "Hold", "held_by": "HeldBy",
                                         "dead_ends": "DeadEnds", "tried": "Tried", "escape": "Escape",
                                         "stalls": "Stalls", "longest_s": "Longest"}


@dataclass(frozen=True)
class CtrlPose(Frame):
    x_m: float
    y_m: float
    theta_rad: float
    obstacles: int = 0
    MESSAGE: ClassVar[str] = "CTRL_POSE"
    SIGNALS: ClassVar[dict[str, str]] = {"x_m": "X", "y_m": "Y", "theta_rad": "Theta", "obstacles": "Obstacles"}


@dataclass(frozen=True)
class RangePart(Frame):
    """One of the RANGES_<index> frames: beams 4*index .. 4*index+3 (inf = no echo)."""

    index: int
    scan_index: int
    beams: tuple[float, float, float, float]
    counter: int = 0
    MESSAGE: ClassVar[str] = "RANGES_{index}"
    KEYS: ClassVar[tuple[str, ...]] = ("index",)


@dataclass(frozen=True)
class Goal(Frame):
    x_m: float
    y_m: float
    radius_m: float
    counter: int = 0
    MESSAGE: ClassVar[str] = "GOAL"
    SIGNALS: ClassVar[dict[str, str]] = {"x_m": "X", "y_m": "Y", "radius_m": "Radius", "counter": "Counter"}


@dataclass(frozen=True)
class CtrlFault(Frame):
    """The fault the controller is reacting to (``Source`` values below), with the device's details."""

    source: int
    axis: int = 255
    code: int = 0
    state: int = 255
    count: int = 0
    MESSAGE: ClassVar[str] = "CTRL_FAULT"
    SIGNALS: ClassVar[dict[str, str]] = {"source": "Source", "axis": "Axis", "code": "Code", "state": "State",
                                         "count": "Count"}


@dataclass(frozen=True)
class Auth(Frame):
    """The authenticator of the ``target`` frame just sent: low 32 bits of the freshness value, truncated MAC."""

    target: str
    freshness: int
    mac: int
    MESSAGE: ClassVar[str] = "{target}_AUTH"
    KEYS: ClassVar[tuple[str, ...]] = ("target",)
    SIGNALS: ClassVar[dict[str, str]] = {"freshness": "Freshness", "mac": "MAC"}


@dataclass(frozen=True)
class FvRequest(Frame):
    """A receiver's freshness synchronisation request for ``target`` (lcnav's WHEEL_CMD, ENCODERS): a fresh nonce."""

    target: str
    nonce: int
    MESSAGE: ClassVar[str] = "{target}_FV_REQ"
    KEYS: ClassVar[tuple[str, ...]] = ("target",)
    SIGNALS: ClassVar[dict[str, str]] = {"nonce": "Nonce"}


@dataclass(frozen=True)
class FvSync(Frame):
    """The sender's answer: its next freshness value for ``target``, MAC'd with the request's nonce (the session)."""

    target: str
    freshness: int
    mac: int
    MESSAGE: ClassVar[str] = "{target}_FV"
    KEYS: ClassVar[tuple[str, ...]] = ("target",)
    SIGNALS: ClassVar[dict[str, str]] = {"freshness": "Freshness", "mac": "MAC"}



@dataclass(frozen=True)
class ChallengeRequest(Frame):
    """A goal source asks the controller for a challenge (a keyed GOAL is accepted only under one)."""

    target: str
    nonce: int
    MESSAGE: ClassVar[str] = "{target}_CHALLENGE_REQ"
    KEYS: ClassVar[tuple[str, ...]] = ("target",)
    SIGNALS: ClassVar[dict[str, str]] = {"nonce": "Nonce"}


@dataclass(frozen=True)
class Challenge(Frame):
    """The controller's answer: a challenge it drew and opened, MAC'd with the request's nonce."""

    target: str
    challenge: int
    mac: int
    MESSAGE: ClassVar[str] = "{target}_CHALLENGE"
    KEYS: ClassVar[tuple[str, ...]] = ("target",)
    SIGNALS: ClassVar[dict[str, str]] = {"challenge": "Challenge", "mac": "MAC"}


OWN_FRAMES = (Sync, CtrlStatus, CtrlTelem, CtrlPose, CtrlFault, CtrlMovers, CtrlProgress, RangePart, Goal, Auth, FvRequest, FvSync,
              ChallengeRequest, Challenge)
#: every typed frame class a Codec knows, lcnav's and each base protocol's
FRAMES = OWN_FRAMES + FRAME_CLASSES
SIMPLE = tuple(c for c in FRAMES if c is not RangePart)   # one signal per field


def e2e_data_ids(msg: cantools.database.can.Message) -> tuple[int, ...] | None:
    attrs = msg.dbc.attributes if msg.dbc is not None else {}
    if "E2EProfile" not in attrs or attrs["E2EProfile"].value != "P02":
        return None
    ids = tuple(int(x) for x in attrs["E2EDataIDs"].value.split(","))
    if len(ids) != 16:
        raise ValueError(f"{msg.name}: E2EDataIDs must list 16 data IDs for profile 2")
    return ids


def _resolve(name: str, classes) -> tuple[type | None, tuple]:
    """The frame class serving message ``name`` and its key values (from the name), converted to
    the key fields' types."""
    for cls in classes:
        keys = cls.match(name)
        if keys is None:
            continue
        types = {f.name: f.type for f in fields(cls)}
        return cls, tuple(int(keys[k]) if types[k] in ("int", int) else keys[k] for k in cls.KEYS)
    return None, ()


class Codec:
    """Encoder/decoder for every frame of the database, with E2E send counters and receive checks.

    ``backend="compiled"`` (default) encodes with ``can_db.layout`` (the DBC's layout compiled to
    shifts and masks, checked bit for bit against cantools in the tests); ``backend="cantools"``
    calls ``cantools.Message.encode``/``decode`` for every frame: the reference, ~5x slower.
    """

    BACKENDS = ("compiled", "cantools")

    def __init__(self, db: cantools.database.can.Database | None = None, *, strict: bool = True,
                 e2e_max_delta: int = 1, e2e_crc: bool = True, backend: str = "compiled"):
        """``e2e_crc=False`` keeps the alive counters but neither computes nor checks CRCs: for the
        in-process loop, where no frame can be corrupted and the CRC changes no decoded value.
        ``e2e_max_delta``: the largest counter step still accepted (as "some data lost", see e2e)."""
        if backend not in self.BACKENDS:
            raise ValueError(f"codec backend must be one of {self.BACKENDS}, got {backend!r}")
        self.db = db or load_database()
        self.strict = strict
        self.e2e_crc = e2e_crc
        self.backend = backend
        self._by_name = {m.name: m for m in self.db.messages}
        self._by_id = {m.frame_id: m for m in self.db.messages}
        self._data_ids = {m.frame_id: e2e_data_ids(m) for m in self.db.messages}
        self._senders = {fid: E2ESender(ids) for fid, ids in self._data_ids.items() if ids is not None}
        self._receivers = {fid: E2EReceiver(ids, e2e_max_delta) for fid, ids in self._data_ids.items()
                           if ids is not None}
        #: message name -> (frame class, key values from the name)
        self._cls_by_name = {m.name: _resolve(m.name, FRAMES) for m in self.db.messages}
        # Per typed frame (compiled backend): a layout over its fields' signals in the fields' own
        # order, so encoding is one attrgetter and decoding feeds the constructor directly. The
        # E2E CRC and Counter are left out of the encoding layout (raw 0; set after packing).
        self._enc_plan: dict[str, tuple[MessageLayout, int, Callable[[Frame], tuple]]] = {}
        self._dec_plan: dict[int, tuple[MessageLayout, type, tuple[type | None, ...] | None, tuple]] = {}
        for m in self.db.messages:
            cls, keys = self._cls_by_name[m.name]
            protected = self._data_ids[m.frame_id] is not None
            if cls is RangePart:
                i = keys[0]
                beams = [f"Beam{BEAMS_PER_FRAME * i + j}" for j in range(BEAMS_PER_FRAME)]
                if not {"ScanIndex", "Counter", *beams} <= {s.name for s in m.signals}:
                    raise ValueError(f"{m.name}: needs signals ScanIndex, Counter, {', '.join(beams)}")
                if backend == "compiled":
                    self._enc_plan[m.name] = (MessageLayout.of(m, ["ScanIndex", *beams]), m.frame_id, _range_values)
                    self._dec_plan[m.frame_id] = (MessageLayout.of(m, ["ScanIndex", *beams, "Counter"]), RangePart, None,
                                                  keys)
                continue
            if cls is None or backend != "compiled":
                continue
            flds = [f for f in fields(cls) if f.name in cls.SIGNALS]
            enc = [f.name for f in flds if not (protected and cls.SIGNALS[f.name] in ("CRC", "Counter"))]
            getter = operator.attrgetter(*enc) if len(enc) > 1 else (lambda fr, a=operator.attrgetter(enc[0]): (a(fr),))
            self._enc_plan[m.name] = (MessageLayout.of(m, [cls.SIGNALS[f] for f in enc]), m.frame_id, getter)
            dec = MessageLayout.of(m, [cls.SIGNALS[f.name] for f in flds])
            # decoded values are already int (identity signals) or float (scaled/float signals);
            # convert only where the field's type says otherwise
            want = [int if f.type in ("int", int) else float for f in flds]
            have = [int if (sg.identity and not sg.is_float) else float for sg in dec.signals]
            conv = None if want == have else tuple(w if w is not h else None for w, h in zip(want, have))
            self._dec_plan[m.frame_id] = (dec, cls, conv, keys)

    def frame_id(self, name: str) -> int:
        return self._by_name[name].frame_id

    def has(self, name: str) -> bool:
        return name in self._by_name

    def message(self, name: str) -> cantools.database.can.Message:
        return self._by_name[name]

    def is_protected(self, frame_id: int) -> bool:
        return self._data_ids.get(frame_id) is not None

    def receiver(self, frame_id: int) -> E2EReceiver | None:
        return self._receivers.get(frame_id)

    # -- encoding -------------------------------------------------------------------------------
    def encode(self, frame: Frame, strict: bool | None = None) -> can.Message:
        """``strict=False`` skips the DBC range check (for values the caller already clamped); a
        value that does not fit its bit field raises ``EncodeError`` either way."""
        strict = self.strict if strict is None else strict
        name = frame.MESSAGE if not frame.KEYS else frame.message_name()
        if self.backend == "cantools":
            fid, data = self._encode_cantools(frame, name, strict)
        else:
            try:
                layout, fid, getter = self._enc_plan[name]
            except KeyError:
                raise KeyError(f"{name}: not a frame of this bus's database") from None
            values = getter(frame)
            if frame.__class__ is Encoders:
                values = (values[0] & ENCODER_MASK, values[1] & ENCODER_MASK)
            data = layout.encode(values, strict)
        sender = self._senders.get(fid)
        if sender is not None:
            if self.e2e_crc:
                data = sender.protect(data)
            else:
                if data.__class__ is not bytearray:   # the compiled layout's payload is a fresh one already
                    data = bytearray(data)
                data[1] = (data[1] & 0xF0) | sender.counter
                sender.counter = (sender.counter + 1) & 0x0F
        return can.Message(arbitration_id=fid, data=data, is_extended_id=False)

    def _encode_cantools(self, frame: Frame, name: str, strict: bool) -> tuple[int, bytes | bytearray]:
        if isinstance(frame, RangePart):
            sig: dict[str, Any] = {"ScanIndex": frame.scan_index & 0x0F}
            for j, r in enumerate(frame.beams):
                sig[f"Beam{BEAMS_PER_FRAME * frame.index + j}"] = encode_range(r)
        else:
            sig = {s: getattr(frame, f) for f, s in frame.SIGNALS.items()}
            if isinstance(frame, Encoders):
                sig["TicksLeft"] &= ENCODER_MASK
                sig["TicksRight"] &= ENCODER_MASK
        m = self._by_name[name]
        if self._data_ids[m.frame_id] is not None:
            sig["CRC"] = 0
            sig["Counter"] = 0
        return m.frame_id, m.encode(sig, strict=strict, scaling=True)

    # -- decoding -------------------------------------------------------------------------------
    def decode(self, msg: can.Message) -> Frame:
        m = self._by_id.get(msg.arbitration_id)
        if m is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            raise FrameError("unknown_id", f"frame 0x{msg.arbitration_id:X} is not in the DBC")
        if len(msg.data) != m.length or msg.dlc != m.length:
            raise FrameError("dlc", f"{m.name}: DLC {msg.dlc} != {m.length}")
        plan = self._dec_plan.get(m.frame_id)
        if plan is not None:
            layout, cls, conv, keys = plan
            values = layout.decode(msg.data)
            if cls is RangePart:
                return RangePart(keys[0], values[0], (decode_range(values[1]), decode_range(values[2]),
                                                      decode_range(values[3]), decode_range(values[4])), values[5])
            if conv is not None:
                values = [v if c is None else c(v) for v, c in zip(values, conv)]
            return cls(*keys, *values) if keys else cls(*values)
        cls, keys = self._cls_by_name[m.name]
        if cls is None:
            raise FrameError("unknown_id", f"{m.name}: no typed frame for this message")
        try:
            sig = m.decode(bytes(msg.data), decode_choices=False, scaling=True)
        except Exception as e:  # cantools raises several types for bad payloads
            raise FrameError("decode", f"{m.name}: {e}") from None
        if cls is RangePart:
            i = keys[0]
            beams = tuple(decode_range(sig[f"Beam{BEAMS_PER_FRAME * i + j}"]) for j in range(BEAMS_PER_FRAME))
            return RangePart(i, int(sig["ScanIndex"]), beams, int(sig["Counter"]))  # type: ignore[arg-type]
        vals = [int(sig[cls.SIGNALS[f.name]]) if f.type in ("int", int) else float(sig[cls.SIGNALS[f.name]])
                for f in fields(cls) if f.name in cls.SIGNALS]
        return cls(*keys, *vals)

    def as_device_reads(self, msg: can.Message, min_len: int = 0) -> can.Message | None:
        """``msg`` as a device that reads the bytes it needs sees it: a shorter payload padded with
        zeros to the DBC's length (a remote frame read as all zeros), a longer one cut to it; None
        when it has fewer than ``min_len`` bytes (what such a device ignores). For the emulations of
        devices that do not check a frame's length (ODrive's published CANSimple firmware reads its
        signals from the buffer whatever the DLC); lcnav's own frames stay strict (``decode``)."""
        m = self._by_id.get(msg.arbitration_id)
        if m is None or msg.is_extended_id or msg.is_error_frame:
            return msg
        data = b"" if msg.is_remote_frame else bytes(msg.data[:msg.dlc])
        if len(data) < min_len:
            return None
        if len(data) == m.length and not msg.is_remote_frame and msg.dlc == m.length:
            return msg
        return can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id, is_extended_id=False,
                           data=(data + bytes(m.length))[:m.length], channel=msg.channel)

    def check_crc(self, msg: can.Message) -> bool:
        """The CRC half of the E2E check alone, no state change (True for unprotected frames). With an
        authenticator, the counter is checked only once the frame is authentic (``check_counter``),
        so a forged frame cannot take the counter value the genuine sender's next frame needs."""
        r = self._receivers.get(msg.arbitration_id)
        return r is None or not self.e2e_crc or crc_ok(msg.data, r.data_ids)

    def check_counter(self, frame_id: int, payload: bytes | bytearray) -> E2EStatus:
        r = self._receivers.get(frame_id)
        return E2EStatus.OK if r is None else r.check_counter(payload)

    def check(self, msg: can.Message) -> E2EStatus:
        """E2E check against this codec's receive state (OK for unprotected frames)."""
        r = self._receivers.get(msg.arbitration_id)
        if r is None:
            return E2EStatus.OK
        if not self.e2e_crc:
            return r.check_counter(msg.data)
        return r.check(msg.data)


def _range_values(frame: RangePart) -> tuple[float, ...]:
    b = frame.beams
    return (frame.scan_index & 0x0F, encode_range(b[0]), encode_range(b[1]), encode_range(b[2]), encode_range(b[3]))


def encode_range(r: float) -> float:
    """Metres to the RANGES signal: 4.095 (NoEcho) for no echo or anything out of the frame's span."""
    if not (r == r) or r >= NO_ECHO_RAW_M - 0.0005 or math.isinf(r):
        return NO_ECHO_RAW_M
    return 0.0 if r < 0.0 else r


def decode_range(v: float) -> float:
    return math.inf if v >= NO_ECHO_RAW_M - 0.0005 else v


def split_scan(ranges_m: tuple[float, ...], scan_index: int) -> list[RangePart]:
    """A scan of up to 16 beams as the four RANGES frames (missing beams: no echo)."""
    if len(ranges_m) > MAX_BEAMS:
        raise ValueError(f"the DBC carries at most {MAX_BEAMS} beams, got {len(ranges_m)}")
    padded = tuple(ranges_m) + (math.inf,) * (MAX_BEAMS - len(ranges_m))
    return [RangePart(i, scan_index & 0x0F, padded[4 * i:4 * i + 4]) for i in range(RANGE_FRAMES)]  # type: ignore[arg-type]
