"""10^6 seeded random frames through both nodes' receive paths, every base profile: 0 exceptions.

IDs are drawn half from the bus's own frames (protected ones included, so decoding, E2E, the
authenticator and the adapters' state machines all run on garbage) and half anywhere in the 11- and
29-bit spaces; DLC 0-8; remote and error frames too. Both nodes tick every 50 frames, so staleness,
plausibility, bring-up and the emulated devices run on what the garbage did to them.
"""

import random
import time
from pathlib import Path

import can
import pytest

from can_db.bases import BASES, BaseConfig, build_database
from can_db.codec import Codec
from can_db.secoc import SecurityConfig
from firmware_py import Params
from firmware_py.core.geometry import Pose
from firmware_py.node import ControllerNode
from firmware_py.params import params_from_tables
from plant_sim import load_scenario
from plant_sim.node import PlantNode

ROOT = Path(__file__).resolve().parents[1]
N = 1_000_000


@pytest.mark.fuzz
def test_a_million_random_frames_raise_nothing(tmp_path):
    key = tmp_path / "k.key"
    key.write_text("2b7e151628aed2a6abf7158809cf4f3c\n")
    key.chmod(0o600)
    sc = load_scenario(ROOT / "hil" / "scenarios" / "paper.toml")
    rng = random.Random(20261214)
    t0 = time.perf_counter()
    done = 0
    per = N // (len(BASES) + 1)
    for profile, auth in [(p, None) for p in BASES] + [("lcnav", ("WHEEL_CMD", "GOAL", "ENCODERS"))]:
        params = params_from_tables(base=Params(), base_table={"profile": profile})
        if auth:
            import dataclasses
            params = dataclasses.replace(params, security=SecurityConfig(key_file=str(key), authenticate=auth))
        from can_db.secoc import make_authenticator
        db = build_database(BaseConfig(profile=profile))
        ctrl = ControllerNode(params, 0.01, start=Pose(*sc.start), target=sc.target, keep_record=False,
                              auth=make_authenticator(params.security, "controller", persist=False))
        plant = PlantNode(sc, 0.01, Codec(db), base=params.base,
                          auth=make_authenticator(params.security, "base", persist=False))
        own = [m.frame_id for m in db.messages]
        for i in range(per):
            r = rng.random()
            if r < 0.5:
                fid, ext = rng.choice(own), False
            elif r < 0.9:
                fid, ext = rng.randrange(0x800), False
            else:
                fid, ext = rng.randrange(1 << 29), True
            dlc = rng.randrange(9)
            kind = rng.random()
            msg = can.Message(arbitration_id=fid, is_extended_id=ext, data=rng.randbytes(dlc),
                              is_remote_frame=kind < 0.01, is_error_frame=0.01 <= kind < 0.02, dlc=dlc)
            ctrl.receive(msg)
            plant.receive(msg)
            if i % 50 == 49:
                for m in ctrl.tick():
                    plant.receive(m)
                for m in plant.frames():
                    ctrl.receive(m)
                plant.advance()
        done += per
        assert ctrl.malformed > 0 and ctrl.k == per // 50
    print(f"{done} frames through both nodes in {time.perf_counter() - t0:.1f} s")
    assert done >= N - len(BASES) - 1
