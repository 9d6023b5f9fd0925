"""The DBC contract: loads cleanly, every frame round-trips, E2E rejects what it must, bus load fits."""

import math
import subprocess
import sys

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from can_db import load_database
from can_db.busload import frame_bits, report
from can_db.codec import (BaseStatus, Codec, CtrlPose, CtrlStatus, CtrlTelem, Encoders, FrameError, Goal, RangePart,
                          Sync, WheelCmd, split_scan)
from can_db.e2e import E2EStatus

DB = load_database()


def test_cantools_dump_is_clean():
    from can_db import __path__ as pkg
    r = subprocess.run([sys.executable, "-m", "cantools", "dump", f"{pkg[0]}/robot.dbc"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stderr == ""
    for name in ("WHEEL_CMD", "ENCODERS", "RANGES_0", "GOAL", "CTRL_STATUS", "CTRL_TELEM", "BASE_STATUS", "SYNC"):
        assert name in r.stdout


def test_every_signal_has_unit_or_comment_and_cycle_times_are_set():
    for m in DB.messages:
        assert m.comment, m.name
        if m.name != "GOAL":
            assert m.cycle_time, m.name
        for s in m.signals:
            assert s.comment or s.unit, f"{m.name}.{s.name}"
            assert s.minimum is not None and s.maximum is not None


def _values(sig):
    if sig.is_float:
        return st.floats(float(sig.minimum), float(sig.maximum), allow_nan=False, width=32)
    lo = math.ceil(round(sig.minimum / sig.scale, 6))
    hi = math.floor(round(sig.maximum / sig.scale, 6))
    return st.integers(lo, hi).map(lambda r: r * sig.scale + sig.offset)


@pytest.mark.parametrize("name", [m.name for m in DB.messages])
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_dbc_round_trip_within_min_max(name, data):
    m = DB.get_message_by_name(name)
    values = {s.name: data.draw(_values(s), label=s.name) for s in m.signals}
    decoded = m.decode(m.encode(values, strict=True), decode_choices=False)
    for s in m.signals:
        tol = 1e-6 * max(1.0, abs(values[s.name])) if s.is_float else s.scale * 1e-6
        assert decoded[s.name] == pytest.approx(values[s.name], abs=tol), s.name


@settings(max_examples=200, deadline=None)
@given(l=st.integers(0, 2**32 - 1), r=st.integers(0, 2**32 - 1), left=st.floats(-32.0, 32.0), right=st.floats(-32.0, 32.0),
       tick=st.integers(0, 65535), ranges=st.lists(st.one_of(st.floats(0.0, 4.09), st.just(math.inf)), min_size=16, max_size=16))
def test_typed_frames_round_trip(l, r, left, right, tick, ranges):
    tx, rx = Codec(), Codec()
    e = rx.decode(tx.encode(Encoders(l, r)))
    assert (e.ticks_left, e.ticks_right) == (l & 0xFFFFFF, r & 0xFFFFFF)
    c = rx.decode(tx.encode(WheelCmd(left, right, tick)))
    assert abs(c.left_rad_s - left) <= 0.0005 + 1e-9 and abs(c.right_rad_s - right) <= 0.0005 + 1e-9 and c.tick == tick
    beams = [b for p in split_scan(tuple(ranges), 5) for b in rx.decode(tx.encode(p)).beams]
    for got, want in zip(beams, ranges):
        assert (math.isinf(got) and math.isinf(want)) or abs(got - want) <= 0.0005 + 1e-9


def test_e2e_rejects_corrupted_repeated_and_skipped_frames():
    tx, rx = Codec(), Codec()
    msgs = [tx.encode(Encoders(i, i)) for i in range(5)]
    assert rx.check(msgs[0]) == E2EStatus.INITIAL
    assert rx.check(msgs[1]) == E2EStatus.OK
    assert rx.check(msgs[1]) == E2EStatus.REPEATED                      # same counter again
    assert rx.check(msgs[3]) == E2EStatus.WRONG_SEQUENCE                # msgs[2] skipped
    assert rx.check(msgs[4]) == E2EStatus.OK                            # resynchronised
    bad = bytearray(tx.encode(Encoders(9, 9)).data)
    bad[4] ^= 0x01
    assert rx.check(can.Message(arbitration_id=0x200, data=bytes(bad), is_extended_id=False)) == E2EStatus.CRC_ERROR
    # a frame protected with another frame's data IDs fails too (masquerade)
    goal = tx.encode(Goal(1.0, 2.0, 0.1))
    assert rx.check(can.Message(arbitration_id=0x200, data=goal.data, is_extended_id=False)) == E2EStatus.CRC_ERROR


def test_counter_wraps_after_15():
    tx, rx = Codec(), Codec()
    statuses = [rx.check(tx.encode(Encoders(i, i))) for i in range(40)]
    assert statuses[0] == E2EStatus.INITIAL and all(s == E2EStatus.OK for s in statuses[1:])


@pytest.mark.parametrize("msg,kind", [
    (can.Message(arbitration_id=0x7FF, data=b"\x00" * 8, is_extended_id=False), "unknown_id"),
    (can.Message(arbitration_id=0x200, data=b"\x00" * 5, is_extended_id=False), "dlc"),
    (can.Message(arbitration_id=0x200, data=b"\x00" * 8, is_extended_id=True), "unknown_id"),
])
def test_malformed_frames_raise_frame_error(msg, kind):
    with pytest.raises(FrameError) as e:
        Codec().decode(msg)
    assert e.value.kind == kind


def test_out_of_range_values_are_refused_by_the_encoder():
    with pytest.raises(Exception):
        Codec().encode(WheelCmd(40.0, 0.0))


def test_bus_load_within_budget_at_100_hz():
    text, total = report(DB, 500000)
    assert total <= 0.25, text
    assert frame_bits(8) == 135 and frame_bits(0) == 55
    r = subprocess.run([sys.executable, "-m", "can_db", "busload", "--bitrate", "500000", "--budget", "0.25"],
                       capture_output=True, text=True)
    assert r.returncode == 0 and "total" in r.stdout


def test_all_frame_types_decode_to_their_dataclass():
    tx, rx = Codec(), Codec()
    for f in (Sync(7), CtrlStatus(mode=3, direction=-1, tick=9), CtrlTelem(-0.5, 12.34, 1e-4), CtrlPose(1.5, -2.25, 0.1, 3),
              Goal(5.5, 5.0, 0.1), BaseStatus(1, 2, 3, 4), RangePart(2, 3, (0.5, math.inf, 1.0, 2.0))):
        got = rx.decode(tx.encode(f))
        assert type(got) is type(f)


def test_e2e_data_ids_are_unique_across_frames():
    from can_db.codec import e2e_data_ids
    seen = []
    for m in DB.messages:
        ids = e2e_data_ids(m)
        if ids:
            seen.extend(ids)
    assert len(seen) == len(set(seen)) and len(seen) == 16 * 7


def test_codec_without_crc_keeps_counters_and_values():
    a, b = Codec(), Codec(e2e_crc=False)
    for i in range(20):
        ma, mb = a.encode(Encoders(i, 2 * i)), b.encode(Encoders(i, 2 * i))
        assert ma.data[1:] == mb.data[1:]             # same counter and payload; only the CRC byte differs
        assert Codec().decode(ma) == Codec().decode(mb)
