"""A DBC message compiled to shifts and masks: cantools' encode/decode semantics at a fraction of the cost.

cantools' ``Message.encode`` builds dicts, checks every signal through several layers and packs
with bitstruct, ~7-18 µs a frame; at 1 kHz with four frames out and up to five in, that was the
largest part of the controller's cycle. ``MessageLayout`` is built *from* the cantools message
(the DBC stays the contract) and does the same arithmetic directly on one Python int: the same
scaled->raw conversion (cantools' own conversion objects), the same range check with cantools'
tolerance (``scale * 1e-6``, value-table entries exempt), the same raw->scaled arithmetic. Tests
check it against cantools bit for bit (``tests/test_layout.py``), so cantools remains the
reference and the fallback (``Codec(backend="cantools")``).

Little-endian (Intel) and big-endian (Motorola, as AgileX uses) integer and IEEE float signals are
supported; a big-endian signal is a contiguous bit range of the payload read as one big-endian
integer (its DBC start bit is the MSB in the "sawtooth" numbering), so it costs the same shifts and
masks. Multiplexing is not supported; it raises ``NotImplementedError`` when the layout is built,
not on the bus.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from types import CodeType
from typing import Callable, Sequence

import cantools

EncodeError = cantools.database.errors.EncodeError

_FLOAT_FORMATS = {32: struct.Struct("<f"), 64: struct.Struct("<d")}
_UINT_FORMATS = {32: struct.Struct("<I"), 64: struct.Struct("<Q")}


def _lsb_position(start: int, length: int, byte_order: str, n_bytes: int) -> int:
    """Bit position of the signal's LSB in the payload read as one integer: little-endian for Intel
    signals (DBC start bit = LSB), big-endian for Motorola ones (DBC start bit = MSB, sawtooth)."""
    if byte_order == "little_endian":
        return start
    msb = 8 * (n_bytes - 1 - start // 8) + start % 8
    return msb - length + 1


@dataclass(frozen=True)
class SignalLayout:
    """One signal: where its bits are and how physical and raw values map (as in the DBC)."""

    name: str
    start: int
    length: int
    is_signed: bool
    is_float: bool
    scale: float
    offset: float
    minimum: float | None
    maximum: float | None
    choices: frozenset[int]
    to_raw: Callable[[float], int | float]   #: cantools' own scaled->raw conversion
    identity: bool                           #: raw value is the physical value (scale 1, offset 0)

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    @property
    def raw_range(self) -> tuple[int, int]:
        """The raw integers the field can hold."""
        if self.is_signed:
            return -(1 << (self.length - 1)), (1 << (self.length - 1)) - 1
        return 0, self.mask

    def check_range(self, value: float, raw: int | float, message: str) -> None:
        """cantools' strict check: physical value within [minimum, maximum] +- scale*1e-6, unless in the value table."""
        if raw in self.choices:
            return
        tol = abs(self.scale) * 1e-6
        if self.minimum is not None and value < self.minimum - tol:
            raise EncodeError(f'Expected signal "{self.name}" value greater than or equal to {self.minimum} '
                              f'in message "{message}", but got {value}.')
        if self.maximum is not None and value > self.maximum + tol:
            raise EncodeError(f'Expected signal "{self.name}" value smaller than or equal to {self.maximum} '
                              f'in message "{message}", but got {value}.')


#: generated source -> its code object: compiling is most of a layout's set-up cost, and every
#: Codec (two per in-process run, one per process) builds the same layouts from the same DBC
_CODE: dict[str, CodeType] = {}


#: (cantools message, signals) -> its layout (see MessageLayout.of); keyed by the message object
_LAYOUTS: dict[tuple, "MessageLayout"] = {}


def _compiled(src: str) -> CodeType:
    code = _CODE.get(src)
    if code is None:
        code = _CODE[src] = compile(src, "<can_db.layout generated>", "exec")
    return code


class MessageLayout:
    """Encode a sequence of physical values (in ``signal_names`` order) to bytes, and back.

    ``signals`` picks and orders the signals (default: all, in the DBC's order). A signal left out
    encodes as raw 0, so a codec can list a typed frame's fields in their own order and leave the
    E2E CRC and counter, which are set after packing, to the E2E layer.
    """

    @classmethod
    def of(cls, message: cantools.database.can.Message, signals: Sequence[str] | None = None) -> "MessageLayout":
        """The layout of ``message`` (a layout holds no state: every Codec of one database shares them;
        a campaign builds two Codecs a run)."""
        key = (message, None if signals is None else tuple(signals))
        layout = _LAYOUTS.get(key)
        if layout is None:
            layout = _LAYOUTS[key] = cls(message, signals)
        return layout

    def __init__(self, message: cantools.database.can.Message, signals: Sequence[str] | None = None):
        if message.is_multiplexed() or message.is_container:
            raise NotImplementedError(f"{message.name}: multiplexed/container frames are not compiled")
        self.name = message.name
        self.frame_id = message.frame_id
        self.length = message.length
        chosen = list(message.signals) if signals is None else [message.get_signal_by_name(n) for n in signals]
        sigs = []
        for s in chosen:
            if _lsb_position(s.start, s.length, s.byte_order, message.length) < 0:
                raise NotImplementedError(f"{message.name}.{s.name}: does not fit the frame")
            if s.is_float and s.length not in _FLOAT_FORMATS:
                raise NotImplementedError(f"{message.name}.{s.name}: float signals must be 32 or 64 bits")
            conv = s.conversion
            sigs.append(SignalLayout(
                s.name, _lsb_position(s.start, s.length, s.byte_order, message.length), s.length, s.is_signed,
                s.is_float, conv.scale, conv.offset, s.minimum, s.maximum, frozenset(conv.choices or ()),
                conv.numeric_scaled_to_raw, conv.scale == 1 and conv.offset == 0))
        self.signals: tuple[SignalLayout, ...] = tuple(sigs)
        #: per signal: True when it is big-endian (its ``start`` counts in the big-endian reading)
        self._be = tuple(m.byte_order == "big_endian" for m in chosen)
        self._any_be = any(self._be)
        self.signal_names = tuple(s.name for s in sigs)
        # Flat plans (tuples unpacked in the loops) keep per-signal overhead to a few bytecodes. The
        # scaled->raw arithmetic is cantools' (see cantools.database.conversion), inlined per kind:
        # 0 identity round(v), 1 linear round((v - offset) / scale), 2 anything else via cantools.
        enc = []
        for s, m in zip(sigs, chosen):
            conv = m.conversion
            # a value table (NamedSignalConversion) wraps a numeric conversion that does the arithmetic
            inner = getattr(conv, "_conversion", conv) if conv.choices else conv
            kind = 2
            if not s.is_float and type(inner).__name__ == "IdentityConversion":
                kind = 0
            elif not s.is_float and type(inner).__name__ == "LinearConversion":
                kind = 1
            tol = abs(s.scale) * 1e-6
            lo_phys = -math.inf if s.minimum is None else s.minimum - tol
            hi_phys = math.inf if s.maximum is None else s.maximum + tol
            enc.append((s.start, s.mask, *s.raw_range, kind, s.offset, s.scale, lo_phys, hi_phys, s.is_float, s))
        self._enc = tuple(enc)
        self._dec = tuple((s.start, s.mask, 1 << (s.length - 1) if s.is_signed else 0, 1 << s.length,
                           s.is_float, s.identity, s.scale, s.offset, s.length, be) for s, be in zip(sigs, self._be))

        self._encode_fn = self._compile_encode()
        self._decode_fn = self._compile_decode()

    def encode(self, values: Sequence[float], strict: bool = True) -> bytearray:
        """Physical values -> payload. ``strict`` adds the DBC min/max check; a raw value that does
        not fit its bit field raises ``EncodeError`` either way (never wrapped silently)."""
        return self._encode_fn(values, strict)

    def decode(self, data: bytes | bytearray) -> list[float]:
        """Payload (exactly ``length`` bytes; the caller checks) -> physical values in signal order."""
        return self._decode_fn(data)

    # -- the plans as straight-line code ------------------------------------------------------------
    # The loops below walk a plan per signal; the compiled functions do the same arithmetic with the
    # plan's constants bound as names, one block per signal, no loop (the codec runs ~10 frames a
    # tick in-process, and every frame of the controller's cycle on a bus). The loops stay the
    # reference: tests/test_layout.py checks both against cantools, bit for bit.
    def _compile_encode(self) -> Callable[[Sequence[float], bool], bytearray]:
        n = len(self._enc)
        ns: dict[str, object] = {"EncodeError": EncodeError, "NAME": self.name, "generic": self._encode_loop,
                                 "round": round, "isinstance": isinstance, "float": float, "int": int}
        args = ", ".join(f"v{i}" for i in range(n))
        lines = ["def encode(values, strict=True):",
                 f"    if (values.__class__ is not tuple and values.__class__ is not list) or len(values) != {n}:",
                 "        return generic(values, strict)",
                 "    acc = 0", "    acc_be = 0", "    try:",
                 f"        {args}, = values" if n else "        pass"]
        for i, (start, mask, lo, hi, kind, offset, scale, lo_phys, hi_phys, is_float, sig) in enumerate(self._enc):
            acc = "acc_be" if self._be[i] else "acc"
            ns.update({f"S{i}": sig, f"LO{i}": lo, f"HI{i}": hi, f"OFF{i}": offset, f"SC{i}": scale,
                       f"PLO{i}": lo_phys, f"PHI{i}": hi_phys})
            v = f"v{i}"
            if is_float:
                ns[f"PK{i}"], ns[f"UN{i}"] = _FLOAT_FORMATS[sig.length].pack, _UINT_FORMATS[sig.length].unpack
                lines += [f"        r = float({v})",
                          f"        if strict and (r < PLO{i} or r > PHI{i}):",
                          f"            S{i}.check_range(r, r, NAME)",
                          f"        {acc} |= UN{i}(PK{i}(r))[0] << {start}"]
                continue
            raw = f"round({v})" if kind == 0 else f"round(({v} - OFF{i}) / SC{i})" if kind == 1 else f"S{i}.to_raw({v})"
            lines += [f"        if {v}.__class__ is not float and {v}.__class__ is not int and not isinstance({v}, (int, float)):",
                      f"            raise EncodeError('Unable to encode signal \"' + S{i}.name + '\" with type \"' "
                      f"+ type({v}).__name__ + '\".')",
                      f"        raw = {raw}",
                      f"        if strict and ({v} < PLO{i} or {v} > PHI{i}):",
                      f"            S{i}.check_range({v}, raw, NAME)",
                      f"        if raw < LO{i} or raw > HI{i}:",
                      f"            raise EncodeError(f'\"{{S{i}.name}}\" raw value {{raw}} does not fit {{S{i}.length}} bits "
                      f"in message \"{{NAME}}\".')",
                      f"        {acc} |= (raw & {mask}) << {start}"]
        lines += ["    except (ValueError, OverflowError) as e:   # round(nan), round(inf)",
                  "        raise EncodeError(f'message \"{NAME}\": {e}') from None",
                  "    if acc_be:",
                  f"        acc |= int.from_bytes(acc_be.to_bytes({self.length}, 'big'), 'little')",
                  f"    return bytearray(acc.to_bytes({self.length}, 'little'))"]
        self._encode_src = "\n".join(lines)
        exec(_compiled(self._encode_src), ns)  # noqa: S102 - code built from the DBC's layout, as dataclasses builds __init__
        return ns["encode"]  # type: ignore[return-value]

    def _compile_decode(self) -> Callable[[bytes | bytearray], list[float]]:
        ns: dict[str, object] = {"int": int}
        lines = ["def decode(data):", "    n = int.from_bytes(data, 'little')"]
        if self._any_be:
            lines.append("    n_be = int.from_bytes(data, 'big')")
        outs = []
        for i, (start, mask, sign_bit, span, is_float, identity, scale, offset, length, be) in enumerate(self._dec):
            src = "n_be" if be else "n"
            lines.append(f"    r{i} = ({src} >> {start}) & {mask}")
            if is_float:
                ns[f"PK{i}"], ns[f"UN{i}"] = _UINT_FORMATS[length].pack, _FLOAT_FORMATS[length].unpack
                outs.append(f"UN{i}(PK{i}(r{i}))[0]")
                continue
            if sign_bit:
                lines += [f"    if r{i} & {sign_bit}:", f"        r{i} -= {span}"]
            ns[f"SC{i}"], ns[f"OFF{i}"] = scale, offset
            outs.append(f"r{i}" if identity else f"r{i} * SC{i} + OFF{i}")
        lines.append(f"    return [{', '.join(outs)}]")
        exec(_compiled("\n".join(lines)), ns)  # noqa: S102
        return ns["decode"]  # type: ignore[return-value]

    # -- the reference loops ------------------------------------------------------------------------
    def _encode_loop(self, values: Sequence[float], strict: bool = True) -> bytearray:
        acc = 0
        acc_be = 0
        be_flags = self._be
        try:
            for i, ((start, mask, lo, hi, kind, offset, scale, lo_phys, hi_phys, is_float, sig), value) \
                    in enumerate(zip(self._enc, values)):
                if is_float:
                    raw_f = float(value)
                    if strict and (raw_f < lo_phys or raw_f > hi_phys):
                        sig.check_range(raw_f, raw_f, self.name)
                    bits = _UINT_FORMATS[sig.length].unpack(_FLOAT_FORMATS[sig.length].pack(raw_f))[0] << start
                    if be_flags[i]:
                        acc_be |= bits
                    else:
                        acc |= bits
                    continue
                if value.__class__ is not float and value.__class__ is not int and not isinstance(value, (int, float)):
                    raise EncodeError(f'Unable to encode signal "{sig.name}" with type "{type(value).__name__}".')
                raw = round(value) if kind == 0 else round((value - offset) / scale) if kind == 1 else sig.to_raw(value)
                if strict and (value < lo_phys or value > hi_phys):
                    sig.check_range(value, raw, self.name)
                if raw < lo or raw > hi:
                    raise EncodeError(f'"{sig.name}" raw value {raw} does not fit {sig.length} bits '
                                      f'in message "{self.name}".')
                if be_flags[i]:
                    acc_be |= (raw & mask) << start
                else:
                    acc |= (raw & mask) << start
        except (ValueError, OverflowError) as e:   # round(nan), round(inf)
            raise EncodeError(f'message "{self.name}": {e}') from None
        if acc_be:
            acc |= int.from_bytes(acc_be.to_bytes(self.length, "big"), "little")
        return bytearray(acc.to_bytes(self.length, "little"))

    def _decode_loop(self, data: bytes | bytearray) -> list[float]:
        n = int.from_bytes(data, "little")
        n_be = int.from_bytes(data, "big") if self._any_be else 0
        out: list[float] = []
        for start, mask, sign_bit, span, is_float, identity, scale, offset, length, be in self._dec:
            raw = ((n_be if be else n) >> start) & mask
            if is_float:
                out.append(_FLOAT_FORMATS[length].unpack(_UINT_FORMATS[length].pack(raw))[0])
                continue
            if raw & sign_bit:
                raw -= span
            out.append(raw if identity else raw * scale + offset)
        return out


# -- AUTOSAR E2E profile 2 CRC (CRC-8H2F), table driven -----------------------------------------

def _crc8h2f_table(poly: int = 0x2F) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8H2F = _crc8h2f_table()


def profile2_crc(payload: bytes | bytearray, data_id: int) -> int:
    """Profile 2 CRC of an encoded frame: CRC-8H2F (poly 0x2F, init 0xFF, final xor 0xFF, not
    reflected) over bytes 1..len-1, then the data ID byte.

    The CRC crccheck's ``Crc8Autosar`` computes for cantools' ``compute_profile2_crc``, by table
    instead of a generic bitwise engine (~1 µs instead of ~5 µs a frame; checked against it in tests).
    """
    crc = 0xFF
    table = _CRC8H2F
    for i in range(1, len(payload)):
        crc = table[crc ^ payload[i]]
    return table[crc ^ (data_id & 0xFF)] ^ 0xFF
