"""The compiled codec (can_db.layout) against cantools, the reference: same bytes, same values, same refusals."""

import math

import pytest
from cantools.autosar.end_to_end import compute_profile2_crc
from hypothesis import given, settings
from hypothesis import strategies as st

from can_db import load_database
from can_db.codec import Codec, Encoders, RangePart, WheelCmd, split_scan
from can_db.layout import EncodeError, MessageLayout, profile2_crc

from can_db.bases import BASES, BaseConfig, build_database

DBS = {p: build_database(BaseConfig(profile=p)) for p in BASES}
DB = load_database()
#: every message of every profile (lcnav's own frames once), big-endian AgileX and float32 ODrive included
MESSAGES = [(p, m.name) for p, db in DBS.items() for m in db.messages
            if p == "lcnav" or m.name not in {x.name for x in DB.messages}]


def _physical(sig, data):
    """Any value a caller might pass: on the raw grid, off it, near and beyond min/max, big."""
    span = (sig.maximum - sig.minimum) or 1.0
    if sig.is_float:
        import struct
        f32 = lambda x: struct.unpack("<f", struct.pack("<f", x))[0]   # noqa: E731 - bounds a float32 can hold
        lo, hi = f32(max(sig.minimum - span, -3.0e38)), f32(min(sig.maximum + span, 3.0e38))
        return data.draw(st.one_of(st.floats(lo, hi, allow_nan=False, width=32),
                                   st.sampled_from([math.nan, math.inf, -math.inf])), label=sig.name)
    lo, hi = sig.minimum - 0.1 * span - 2 * sig.scale, sig.maximum + 0.1 * span + 2 * sig.scale
    return data.draw(st.one_of(
        st.integers(math.floor(lo / sig.scale), math.ceil(hi / sig.scale)).map(lambda r: r * sig.scale + sig.offset),
        st.floats(lo, hi, allow_nan=False),
        st.integers(int(lo) - 2, int(hi) + 2) if sig.scale == 1 else st.floats(lo, hi),
        st.sampled_from([math.nan, math.inf, -math.inf])), label=sig.name)


def _reference(m, values, strict):
    try:
        return bytes(m.encode(dict(zip([s.name for s in m.signals], values)), strict=strict, scaling=True))
    except Exception:  # noqa: BLE001 - cantools raises EncodeError or OverflowError
        return None


def _compiled(layout, values, strict, encode=None):
    try:
        return bytes((encode or layout.encode)(values, strict))
    except EncodeError:
        return None


@pytest.mark.parametrize("profile,name", MESSAGES)
@settings(max_examples=150, deadline=None)
@given(data=st.data(), strict=st.booleans())
def test_encode_matches_cantools_bit_for_bit(profile, name, data, strict):
    m = DBS[profile].get_message_by_name(name)
    layout = MessageLayout(m)
    values = [_physical(s, data) for s in m.signals]
    want, got = _reference(m, values, strict), _compiled(layout, values, strict)
    assert got == want, f"{values} strict={strict}: cantools {want!r}, compiled {got!r}"
    # the plan's loop (the fallback for other sequences) and a generator of the same values: the same
    assert _compiled(layout, values, strict, layout._encode_loop) == want
    assert _compiled(layout, (v for v in values), strict) == want


@pytest.mark.parametrize("profile,name", MESSAGES)
@settings(max_examples=150, deadline=None)
@given(payload=st.binary(min_size=8, max_size=8))
def test_decode_matches_cantools_exactly(profile, name, payload):
    m = DBS[profile].get_message_by_name(name)
    payload = payload[:m.length]
    want = m.decode(payload, decode_choices=False, scaling=True)
    layout = MessageLayout(m)
    for got in (layout.decode(payload), layout._decode_loop(payload)):
        for s, v in zip(m.signals, got):
            w = want[s.name]
            assert (math.isnan(v) and math.isnan(w)) or (v == w and type(v) is type(w)), s.name


@settings(max_examples=400, deadline=None)
@given(payload=st.binary(min_size=2, max_size=8), data_id=st.integers(0, 255))
def test_profile2_crc_matches_cantools(payload, data_id):
    assert profile2_crc(payload, data_id) == compute_profile2_crc(payload, data_id)


@settings(max_examples=100, deadline=None)
@given(l=st.integers(0, 2**32 - 1), r=st.integers(0, 2**32 - 1), left=st.floats(-32.0, 32.0),
       right=st.floats(-32.0, 32.0), tick=st.integers(0, 65535), enc=st.integers(0, 15),
       ranges=st.lists(st.one_of(st.floats(0.0, 5.0), st.just(math.inf)), min_size=16, max_size=16))
def test_codec_backends_give_the_same_frames(l, r, left, right, tick, enc, ranges):
    """Typed frames through both Codec backends, E2E on: same bytes on the bus, same frames back."""
    a, b = Codec(backend="compiled"), Codec(backend="cantools")
    frames = [Encoders(l, r), WheelCmd(left, right, tick, enc), *split_scan(tuple(ranges), tick)]
    for f in frames:
        ma, mb = a.encode(f), b.encode(f)
        assert (ma.arbitration_id, bytes(ma.data)) == (mb.arbitration_id, bytes(mb.data))
        assert a.decode(ma) == b.decode(mb)


def test_strict_refusal_and_field_overflow():
    c = Codec()
    with pytest.raises(EncodeError):
        c.encode(WheelCmd(40.0, 0.0))                  # beyond the DBC's maximum
    with pytest.raises(EncodeError):
        c.encode(WheelCmd(40.0, 0.0), strict=False)    # and beyond the 16-bit field: never wrapped
    assert c.decode(c.encode(WheelCmd(32.767, -32.767), strict=False)).left_rad_s == pytest.approx(32.767)


def test_unsupported_layouts_fail_when_compiled():
    import cantools
    db = cantools.database.load_string(
        'VERSION ""\nBS_:\nBU_: A\nBO_ 1 M: 2 A\n SG_ Mux M : 0|8@1+ (1,0) [0|255] "" A\n'
        ' SG_ S m0 : 8|8@1+ (1,0) [0|255] "" A\n', database_format="dbc")
    with pytest.raises(NotImplementedError, match="multiplexed"):
        MessageLayout(db.get_message_by_name("M"))


def test_range_frames_need_their_signals():
    assert RangePart.MESSAGE == "RANGES_{index}"
    text = load_database().as_dbc_string()
    swapped = text.replace(" SG_ ScanIndex : 12|4@1+", " SG_ ScanIdx : 12|4@1+", 1)
    import cantools
    with pytest.raises((ValueError, KeyError)):
        Codec(cantools.database.load_string(swapped, database_format="dbc"))
