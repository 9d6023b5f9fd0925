"""The campaign's world families: each world from its seed alone, the hard one solvable and tagged;
the plant's range noise and dropouts seeded."""

import dataclasses
from pathlib import Path

import pytest

from hil.worlds import FAMILIES, hard_world, random_world, solvable, world
from plant_sim.physics import Plant, PlantParams
from plant_sim.world import Obstacle, Wall, World

FEATURES = {"facing_away", "near_target", "gap", "on_line", "arena", "wall", "redrawn"}


def test_a_hard_world_is_its_seed_alone_and_solvable_with_2_cm():
    for seed in range(12):
        a, b = hard_world(seed), hard_world(seed)
        assert a == b
        assert a.tags[0] == "hard" and set(a.tags[1:]) <= FEATURES
        r = a.robot.robot_radius_m
        assert solvable(a.world, a.start[:2], a.target, r, 0.02)
        assert a.world.clearance(a.target[0], a.target[1], r) >= 0.02
        assert 6 <= len(a.world.obstacles) <= 14
    assert hard_world(1) != hard_world(2)


def test_every_feature_appears_in_fifty_hard_worlds():
    seen = set()
    for seed in range(50):
        seen |= set(hard_world(seed).tags)
    assert FEATURES - {"redrawn"} <= seen


def test_solvable_sees_a_closed_wall_and_a_too_narrow_gap():
    r = 0.2
    wall_across = World((), (Wall(2.0, -5.0, 2.0, 5.0),))
    assert solvable(World(()), (0.0, 0.0), (4.0, 0.0, 0.1), r)
    assert not solvable(wall_across, (0.0, 0.0), (4.0, 0.0, 0.1), r, margin_m=0.2)   # the grid ends 0.2 m past it
    assert solvable(wall_across, (0.0, 0.0), (4.0, 0.0, 0.1), r, margin_m=1.0)        # round its end
    # two walls with an opening 0.46 m wide: 2 R_r + 6 cm is needed for 2 cm of clearance (plus the grid's slack)
    opening = lambda w: World((), (Wall(2.0, -3.0, 2.0, -w / 2), Wall(2.0, w / 2, 2.0, 3.0),   # noqa: E731
                                   Wall(-1.0, -3.0, 5.0, -3.0), Wall(-1.0, 3.0, 5.0, 3.0)))
    assert not solvable(opening(0.46), (0.0, 0.0), (4.0, 0.0, 0.1), r, margin_m=0.2)
    assert solvable(opening(0.7), (0.0, 0.0), (4.0, 0.0, 0.1), r, margin_m=0.2)


def test_world_names_its_families_and_refuses_others():
    assert FAMILIES == ("easy", "hard", "box", "crowd", "crossing")
    assert world("easy", 5) == random_world(5) and world("hard", 5) == hard_world(5)
    assert world("box", 5) == hard_world(5, box=True) and world("box", 5) != hard_world(5)
    with pytest.raises(ValueError, match="unknown world family 'rooms'"):
        world("rooms", 1)


def _scan(params: PlantParams) -> tuple[float, ...]:
    plant = Plant(params, World((Obstacle(1.0, 0.0, 0.5),), (Wall(-2.0, -1.0, 2.0, -1.0),)), 0.0, 0.0, 0.0)
    return plant.ranges()


def test_range_dropouts_and_noise_are_seeded():
    base = PlantParams()
    clean = _scan(base)
    echoes = sum(r < base.beam_max_range_m for r in clean)
    assert echoes >= 4
    lost = _scan(dataclasses.replace(base, range_dropout_p=1.0))
    assert all(r == base.beam_max_range_m for r in lost)
    noisy = dataclasses.replace(base, range_noise_std_m=0.01, range_dropout_p=0.3, noise_seed=7)
    assert _scan(noisy) == _scan(noisy)                         # same seed, same readings
    assert _scan(noisy) != _scan(dataclasses.replace(noisy, noise_seed=8))
    many = [r for s in range(40) for r in _scan(dataclasses.replace(noisy, noise_seed=s))]
    kept = sum(r < base.beam_max_range_m for r in many)
    assert 0.55 < kept / (40 * echoes) < 0.85                   # about 70 % of the echoes survive


def test_a_generated_world_written_as_a_scenario_file_reads_back_the_same(tmp_path):
    from hil.worlds import load_source
    from plant_sim import ScenarioError, load_scenario
    from plant_sim.scenario import scenario_toml
    for source in ("hard:10001", "easy:3"):
        sc = load_source(source)
        f = tmp_path / "w.toml"
        f.write_text(scenario_toml(sc))
        back = load_scenario(f)
        assert (back.name, back.start, back.target, back.world) == (sc.name, sc.start, sc.target, sc.world)
    paper = load_source(str(Path(__file__).resolve().parents[1] / "hil" / "scenarios" / "paper.toml"))
    f.write_text(scenario_toml(paper))
    back = load_scenario(f)
    assert (back.robot, back.controller_table, back.base, back.emulation) == \
        (paper.robot, paper.controller_table, paper.base, paper.emulation)
    for bad in ("hard:x", "nofamily:3", "missing.toml", "nothing"):
        with pytest.raises(ScenarioError):
            load_source(bad)
