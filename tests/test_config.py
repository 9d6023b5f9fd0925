"""Parameter and scenario files: good ones load, bad ones get an error naming the file and the key."""

import subprocess
import sys
from pathlib import Path

import pytest

from firmware_py.params import ConfigError, Params, load_params, params_from_tables
from plant_sim import ScenarioError, load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[1]
GOOD = {"name": "t", "target": {"x": 3.0, "y": 0.0}, "obstacle": [{"x": 1.5, "y": 0.0, "radius": 0.3}]}


def test_defaults_are_valid():
    Params().check()


def test_params_file_roundtrip(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text('[controller]\ngain = "paper"\nepsilon_m = 0.2\n[robot]\nrobot_radius_m = 0.25\n')
    p = load_params(f)
    assert p.controller.gain == "paper" and p.controller.epsilon_m == 0.2 and p.robot.robot_radius_m == 0.25


@pytest.mark.parametrize("table,key,fragment", [
    ({"controller": {"gian": "paper"}}, "controller.gian", "unknown key"),
    ({"controller": {"gain": "fast"}}, "controller.gain", "must be one of"),
    ({"controller": {"epsilon_m": "big"}}, "controller.epsilon_m", "expected a number"),
    ({"controller": {"v_max_m_s": -1.0}}, "controller.v_max_m_s", "must be >"),
    ({"controller": {"dynamic_gain": 1}}, "controller.dynamic_gain", "true/false"),
    ({"controller": {"xi_m": 0.5}}, "controller.xi_m", "smaller than epsilon_m"),
    ({"robot": {"ticks_per_rev": 1.5}}, "robot.ticks_per_rev", "integer"),
    ({"robot": {"sensor_poses": [[0, 0]]}}, "robot.sensor_poses[0]", "three numbers"),
    ({"controller": {"v_max_m_s": 5.0}}, "controller.v_max_m_s", "exceeds the wheels"),
])
def test_bad_params_name_the_key(tmp_path, table, key, fragment):
    with pytest.raises(ConfigError) as e:
        params_from_tables(table.get("robot"), table.get("controller"), where="p.toml")
    assert key in str(e.value) and fragment in str(e.value) and "p.toml" in str(e.value)


def test_bad_params_file(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("[controller\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_params(f)
    f.write_text("[plant]\nx = 1\n")
    with pytest.raises(ConfigError, match="plant: unknown table"):
        load_params(f)


def test_good_scenario_and_shipped_ones():
    s = parse_scenario(GOOD)
    assert s.target == (3.0, 0.0, 0.1) and len(s.world.obstacles) == 1
    for f in (ROOT / "hil" / "scenarios").glob("*.toml"):
        load_scenario(f)


@pytest.mark.parametrize("mutate,fragment", [
    (lambda d: d.pop("target"), "target: missing"),
    (lambda d: d["target"].pop("x"), "target.x: missing"),
    (lambda d: d["obstacle"][0].update(radius=-1), "obstacle[0].radius: must be > 0"),
    (lambda d: d["obstacle"][0].update(colour="red"), "obstacle[0].colour: unknown key"),
    (lambda d: d.update(robot={"wheel_radius_m": "x"}), "robot.wheel_radius_m: expected a finite number"),
    (lambda d: d.update(start={"x": 1.5, "y": 0.0}), "start: the robot's footprint overlaps"),
    (lambda d: d["target"].update(x=1.5), "target: not free"),
    (lambda d: d["target"].update(x=1.5 + 0.3 + 0.1), "target: not free"),   # footprint overlaps the edge
    (lambda d: d.update(wall=[{"x1": 1, "y1": 1, "x2": 1, "y2": 1}]), "wall[0]: a wall of zero length"),
    (lambda d: d.update(wall=[{"x1": 3, "y1": -1, "x2": 3, "y2": 1}]), "target: not free"),
    (lambda d: d.update(robot={"range_noise_std_m": -0.01}), "robot.range_noise_std_m: must be >= 0"),
    (lambda d: d.update(robot={"range_dropout_p": 1.5}), "robot.range_dropout_p: a probability"),
    (lambda d: d.update(robot={"range_dropout_p": -0.1}), "robot.range_dropout_p: must be >= 0"),
    (lambda d: d.update(obstacles=[]), "obstacles: unknown key"),
    (lambda d: d.update(name=3), "name"),
])
def test_bad_scenarios_name_the_key(mutate, fragment):
    import copy
    d = copy.deepcopy(GOOD)
    mutate(d)
    with pytest.raises(ScenarioError) as e:
        parse_scenario(d, "w.toml")
    assert fragment in str(e.value) and "w.toml" in str(e.value)


def test_closed_loop_cli_exits_2_on_bad_input(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[target]\nx = "far"\ny = 0\n')
    r = subprocess.run([sys.executable, "-m", "hil.closed_loop", str(bad), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2
    assert "bad.toml" in r.stderr and "target.x" in r.stderr
    assert not (tmp_path / "o").exists()
    r = subprocess.run([sys.executable, "-m", "hil.closed_loop", str(ROOT / "hil/scenarios/paper.toml"),
                        "--gain", "nope"], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2
    cfg = tmp_path / "c.toml"
    cfg.write_text("[controller]\nk1_nominal = 0\n")
    r = subprocess.run([sys.executable, "-m", "hil.closed_loop", str(ROOT / "hil/scenarios/paper.toml"),
                        "--config", str(cfg)], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2 and "controller.k1_nominal" in r.stderr


def test_gain_paper_means_eq16_as_printed_unless_dynamic_gain_is_asked_for():
    """'auto' (the default): the dynamic gain is on for the discrete gain only, so '--gain paper' in
    any tool is eq. 16 as printed, the same as hil.paper_figures' 'paper' row."""
    on = lambda ctl: params_from_tables(None, ctl).controller.dynamic_gain_on  # noqa: E731
    assert on({"gain": "paper"}) is False and on({"gain": "constant"}) is False
    assert on({"gain": "discrete"}) is True
    assert on({"gain": "paper", "dynamic_gain": True}) is True
    assert on({"gain": "discrete", "dynamic_gain": False}) is False
    with pytest.raises(ConfigError, match="controller.dynamic_gain"):
        params_from_tables(None, {"dynamic_gain": "sometimes"}, where="p.toml")


def test_ros2_control_names_are_accepted_for_the_robot_geometry(tmp_path):
    """Issue 26 #7: diff_drive_controller's wheel_separation / wheel_radius (metres) are our
    track_width_m / wheel_radius_m, in a params file and in a scenario; both names at once is exit 2."""
    from firmware_py.params import ConfigError, load_params
    from plant_sim.scenario import ScenarioError, load_scenario
    f = tmp_path / "p.toml"
    f.write_text("[robot]\nwheel_separation = 0.42\nwheel_radius = 0.08\n")
    p = load_params(f)
    assert (p.robot.track_width_m, p.robot.wheel_radius_m) == (0.42, 0.08)
    f.write_text("[robot]\nwheel_separation = 0.42\ntrack_width_m = 0.40\n")
    with pytest.raises(ConfigError, match="wheel_separation.*track_width_m.*give one"):
        load_params(f)
    s = tmp_path / "s.toml"
    s.write_text('name = "x"\n[target]\nx = 3.0\ny = 0.0\n[robot]\nwheel_separation = 0.42\n')
    assert load_scenario(s).robot.track_width_m == 0.42
    assert load_scenario(s).robot_table == {"track_width_m": 0.42}
    s.write_text('name = "x"\n[target]\nx = 3.0\ny = 0.0\n[robot]\nwheel_radius = 0.1\nwheel_radius_m = 0.1\n')
    with pytest.raises(ScenarioError, match="give one"):
        load_scenario(s)
