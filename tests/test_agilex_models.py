"""AgileX models: each model's error word bit by bit through the emulation and the controller, its
cycles on the bus, and the [base] model key's checks."""

from __future__ import annotations

import pytest

from can_db.bases import ProfileError, base_from_table
from can_db.bases import agilex as agx
from firmware_py.bases import SRC_BASE_ERROR
from firmware_py.core.telemetry import Mode
from tests.test_bases import T, faults_sent, setup, step

CASES = [(name, bit) for name, m in agx.MODELS.items() for bit in m.errors]


@pytest.mark.parametrize("model,bit", CASES, ids=[f"{n}-{b.name}" for n, b in CASES])
def test_each_bit_stops_or_warns_as_the_model_says(model, bit):
    ctrl, plant, codec = setup("agilex", model=model, error_code_at_s=1.5, error_code=bit.mask)
    log: list = []
    states = []
    for _ in range(250):
        frames = plant.frames()
        states += [codec.decode(m) for m in frames if m.arbitration_id == codec.frame_id("SYSTEM_STATE")
                   and plant.t >= 1.5]
        for f in frames:
            ctrl.receive(f)
        out = ctrl.tick()
        log.append((ctrl.k - 1, out))
        for f in out:
            plant.receive(f)
        plant.advance()
    after = [r for r in ctrl.records if r.tick >= 170]
    if bit.stops:
        assert all(r.mode == Mode.SAFE_STOP for r in after), bit.name
        f = [x for x in faults_sent(log, codec) if x.source == SRC_BASE_ERROR]
        assert f and f[0].code == bit.mask
        assert plant.base.setpoints(plant.t) == (0.0, 0.0)                   # the base stopped by itself
        assert bit.name in ctrl.base.health(ctrl.k).text
    else:
        assert not any(r.mode == Mode.SAFE_STOP for r in after), bit.name
        assert ctrl.base.health(ctrl.k) is None
    assert len(states) >= 5
    for st in states:
        assert st.error_code == bit.mask
        assert (st.vehicle_state == agx.VEHICLE_EXCEPTION) == bit.stops


def test_a_bit_no_model_names_is_a_fault_and_shown_as_hex():
    m = agx.MODELS["tracer"]
    assert m.fault_bits(0x0008) == 0x0008 and m.error_names(0x0008) == "0x8"
    assert agx.MODELS["scout2"].error_names(0x0008) == "MOTOR1_COMM_FAILURE"


def test_error_word_is_the_manuals_bytes_4_and_5_big_endian():
    """Byte 4 is the high byte: the Tracer Mini manual's byte 4 bit 7 (anti-collision strip) is 0x8000,
    its byte 5 bit 1 (battery warning) 0x0002; the frame carries them in that order."""
    ctrl, plant, codec = setup("agilex", model="tracer")
    msg = codec.encode(agx.AgxSystemState(0, 1, 25.0, 0x8002, 7))
    assert msg.data[4] == 0x80 and msg.data[5] == 0x02


@pytest.mark.parametrize("model", list(agx.MODELS))
def test_the_emulation_sends_each_frame_on_the_models_cycle(model):
    m = agx.MODELS[model]
    ctrl, plant, codec = setup("agilex", model=model)
    times: dict[str, list[float]] = {"SYSTEM_STATE": [], "MOTION_STATE": [], "ODOMETRY": []}
    ids = {codec.frame_id(n): n for n in times}
    for _ in range(200):
        for f in plant.frames():
            if f.arbitration_id in ids:
                times[ids[f.arbitration_id]].append(plant.t)
        for f in ctrl.tick():
            plant.receive(f)
        plant.advance()
    for name, want in (("SYSTEM_STATE", m.system_state_period_s), ("MOTION_STATE", m.motion_state_period_s),
                       ("ODOMETRY", m.odometry_period_s)):
        t = times[name]
        assert len(t) >= 5
        assert (t[-1] - t[0]) / (len(t) - 1) == pytest.approx(want, abs=T / 2), name


def test_unknown_model_lists_the_models():
    with pytest.raises(ProfileError) as e:
        base_from_table({"profile": "agilex", "model": "scout9"})
    msg = str(e.value)
    assert "base.model" in msg and all(n in msg for n in agx.MODELS)


def test_a_heartbeat_timeout_under_three_system_state_cycles_is_refused():
    with pytest.raises(ProfileError, match="heartbeat_timeout_s.*3 cycles"):
        base_from_table({"profile": "agilex", "model": "scout2", "heartbeat_timeout_s": 0.1})
    assert base_from_table({"profile": "agilex", "model": "tracer", "heartbeat_timeout_s": 0.1}).model == "tracer"


def test_the_model_names_the_fault_in_the_controllers_text():
    ctrl, plant, codec = setup("agilex", model="tracer", error_code_at_s=1.0, error_code=0x8000)
    step(ctrl, plant, 150)
    h = ctrl.base.health(ctrl.k)
    assert h is not None and "ANTI_COLLISION_STRIP" in h.text
