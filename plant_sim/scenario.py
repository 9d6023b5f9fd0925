"""Scenario files: one world per TOML file, validated with errors that name the file and the key.

    name = "paper-like"
    [start]            # metres, radians
    x = 0.0
    y = 0.0
    theta = 0.0
    [target]
    x = 5.5
    y = 5.0
    radius = 0.1
    [[obstacle]]
    x = 1.5
    y = 1.2
    radius = 0.3
    [[wall]]           # optional segments
    x1 = -1.0
    y1 = -1.0
    x2 = 7.0
    y2 = -1.0
    [[mover]]          # optional moving discs: a constant velocity ...
    x = 3.0
    y = 1.0
    radius = 0.25
    vx = -0.3
    vy = 0.0
    #                    ... or a walk: waypoints = [[3.0, 1.0], [3.0, 4.0]], speed = 0.8, loop = false
    [robot]            # optional PlantParams overrides (also the controller's robot geometry)
    [controller]       # optional controller overrides (validated by the controller)
    [base]             # optional: the base profile (can_db.bases.BaseConfig), shared with the controller
    [emulation]        # optional: how the emulated base behaves (plant_sim.bases.EmulationConfig)
    [sim]              # optional: time_limit_s
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping

from can_db import files
from can_db.bases import BaseConfig, ProfileError, base_from_table
from can_db.config import ros2_control_names
from can_db.files import CutMessage
from plant_sim.bases import EmulationConfig, EmulationError, emulation_from_table
from plant_sim.physics import PlantParams
from plant_sim.world import Mover, Obstacle, Wall, World


class ScenarioError(CutMessage, ValueError):
    """A scenario file is invalid; the message names the file, the key and the problem."""


@dataclass(frozen=True)
class Scenario:
    name: str
    start: tuple[float, float, float]
    target: tuple[float, float, float]          #: x_T, y_T, R_T
    world: World
    robot: PlantParams = field(default_factory=PlantParams)
    robot_table: Mapping[str, Any] = field(default_factory=dict)       #: raw [robot] overrides
    controller_table: Mapping[str, Any] = field(default_factory=dict)  #: raw [controller] overrides
    time_limit_s: float = 0.0                   #: 0: derived from the start-target distance
    base: BaseConfig = field(default_factory=BaseConfig)
    base_table: Mapping[str, Any] | None = None        #: raw [base] (the controller validates it too)
    emulation: EmulationConfig = field(default_factory=EmulationConfig)
    tags: tuple[str, ...] = ()                  #: a generated world's features (campaign breakdowns)


def _num(where: str, table: Mapping[str, Any], key: str, default: float | None = None, *, positive: bool = False,
         nonneg: bool = False) -> float:
    if key not in table:
        if default is None:
            raise ScenarioError(f"{where}.{key}: missing")
        return default
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ScenarioError(f"{where}.{key}: expected a finite number, got {v!r}")
    if positive and v <= 0:
        raise ScenarioError(f"{where}.{key}: must be > 0, got {v!r}")
    if nonneg and v < 0:
        raise ScenarioError(f"{where}.{key}: must be >= 0, got {v!r}")
    return float(v)


def _table(where: str, v: Any, known: set[str]) -> Mapping[str, Any]:
    if not isinstance(v, Mapping):
        raise ScenarioError(f"{where}: expected a table, got {v!r}")
    for k in v:
        if k not in known:
            raise ScenarioError(f"{where}.{k}: unknown key (known: {', '.join(sorted(known))})")
    return v


_POSITIVE = {"wheel_radius_m", "track_width_m", "robot_radius_m", "max_wheel_speed_rad_s", "max_wheel_accel_rad_s2",
             "beam_max_range_m", "substep_s", "range_resolution_m", "ticks_per_rev"}


def _robot(where: str, table: Mapping[str, Any]) -> PlantParams:
    fields = {f.name: f for f in dataclasses.fields(PlantParams)}
    _table(where, table, set(fields))
    values: dict[str, Any] = {}
    for k, v in table.items():
        ftype = fields[k].type
        if k == "sensor_poses":
            if not isinstance(v, list) or not v or not all(
                    isinstance(p, list) and len(p) == 3 and all(
                        isinstance(q, (int, float)) and not isinstance(q, bool) and math.isfinite(q) for q in p)
                    for p in v):
                raise ScenarioError(f"{where}.{k}: expected a non-empty list of [x_m, y_m, yaw_rad]")
            values[k] = tuple((float(p[0]), float(p[1]), float(p[2])) for p in v)
        elif ftype == "int":
            if isinstance(v, bool) or not isinstance(v, int) or v < 0 or (k in _POSITIVE and v == 0):
                raise ScenarioError(f"{where}.{k}: expected a {'positive' if k in _POSITIVE else 'non-negative'} "
                                    f"integer, got {v!r}")
            if k == "encoder_offset_ticks" and v >= 1 << 32:
                raise ScenarioError(f"{where}.{k}: must be < 2**32, got {v!r}")
            values[k] = v
        else:
            values[k] = _num(where, table, k, positive=k in _POSITIVE, nonneg=True)
            if k == "range_dropout_p" and values[k] > 1.0:
                raise ScenarioError(f"{where}.{k}: a probability: must be <= 1, got {v!r}")
    return PlantParams(**values)


def parse_scenario(data: Mapping[str, Any], source: str = "<scenario>") -> Scenario:
    """Validate an already-parsed TOML document."""
    w = source
    _table(w, data, {"name", "start", "target", "obstacle", "wall", "mover", "robot", "controller", "base", "emulation",
                     "sim"})
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"{w}: name: missing or not a non-empty string")
    st = _table(f"{w}: start", data.get("start", {}), {"x", "y", "theta"})
    start = (_num(f"{w}: start", st, "x", 0.0), _num(f"{w}: start", st, "y", 0.0), _num(f"{w}: start", st, "theta", 0.0))
    if "target" not in data:
        raise ScenarioError(f"{w}: target: missing")
    tg = _table(f"{w}: target", data["target"], {"x", "y", "radius"})
    target = (_num(f"{w}: target", tg, "x"), _num(f"{w}: target", tg, "y"),
              _num(f"{w}: target", tg, "radius", 0.1, positive=True))
    obstacles = []
    obs = data.get("obstacle", [])
    if not isinstance(obs, list):
        raise ScenarioError(f"{w}: obstacle: expected an array of tables ([[obstacle]])")
    for i, o in enumerate(obs):
        ow = f"{w}: obstacle[{i}]"
        o = _table(ow, o, {"x", "y", "radius"})
        obstacles.append(Obstacle(_num(ow, o, "x"), _num(ow, o, "y"), _num(ow, o, "radius", positive=True)))
    walls = []
    wl = data.get("wall", [])
    if not isinstance(wl, list):
        raise ScenarioError(f"{w}: wall: expected an array of tables ([[wall]])")
    for i, o in enumerate(wl):
        ww = f"{w}: wall[{i}]"
        o = _table(ww, o, {"x1", "y1", "x2", "y2"})
        wall = Wall(_num(ww, o, "x1"), _num(ww, o, "y1"), _num(ww, o, "x2"), _num(ww, o, "y2"))
        if math.hypot(wall.x2 - wall.x1, wall.y2 - wall.y1) < 1e-3:
            raise ScenarioError(f"{ww}: a wall of zero length (x1, y1 and x2, y2 less than 1 mm apart)")
        walls.append(wall)
    mv = data.get("mover", [])
    if not isinstance(mv, list):
        raise ScenarioError(f"{w}: mover: expected an array of tables ([[mover]])")
    movers = [_mover(f"{w}: mover[{i}]", o) for i, o in enumerate(mv)]
    try:
        robot_table = ros2_control_names(data.get("robot", {}), f"{w}: robot")
    except ValueError as e:
        raise ScenarioError(str(e)) from None
    robot = _robot(f"{w}: robot", robot_table)
    ctl = data.get("controller", {})
    if not isinstance(ctl, Mapping):
        raise ScenarioError(f"{w}: controller: expected a table")
    base_table = data.get("base")
    try:
        base = base_from_table(base_table, "base")
    except ProfileError as e:
        raise ScenarioError(f"{w}: {e}") from None
    try:
        emulation = emulation_from_table(data.get("emulation"), "emulation")
    except EmulationError as e:
        raise ScenarioError(f"{w}: {e}") from None
    sim = _table(f"{w}: sim", data.get("sim", {}), {"time_limit_s"})
    time_limit = _num(f"{w}: sim", sim, "time_limit_s", 0.0, nonneg=True)
    world = World(tuple(obstacles), tuple(walls), tuple(movers))
    if world.clearance(start[0], start[1], robot.robot_radius_m) < 0.0:
        raise ScenarioError(f"{w}: start: the robot's footprint overlaps an obstacle or wall at the start")
    if world.clearance(target[0], target[1], robot.robot_radius_m) < 0.0:
        raise ScenarioError(f"{w}: target: not free (the robot's footprint at the target overlaps an obstacle or wall)")
    for i, m in enumerate(movers):
        mx, my, _, _ = m.at(0.0)
        for what, (px, py) in (("the robot's footprint at the start", start[:2]),
                               ("the robot's footprint at the target", target[:2])):
            if math.hypot(mx - px, my - py) < m.radius + robot.robot_radius_m:
                raise ScenarioError(f"{w}: mover[{i}]: at t = 0 it overlaps {what} (centre ({mx:g}, {my:g}), "
                                    f"radius {m.radius:g} m)")
    return Scenario(name, start, target, world, robot, dict(robot_table), dict(ctl), time_limit, base,
                    dict(base_table) if isinstance(base_table, Mapping) else None, emulation)


_MOVER_KEYS = {"x", "y", "radius", "vx", "vy", "waypoints", "speed", "loop"}


def _mover(where: str, o: Any) -> Mover:
    """One [[mover]] table: a constant velocity (x, y, vx, vy) or a walk (waypoints, speed, loop)."""
    o = _table(where, o, _MOVER_KEYS)
    radius = _num(where, o, "radius", positive=True)
    if "waypoints" not in o:
        for k in ("speed", "loop"):
            if k in o:
                raise ScenarioError(f"{where}.{k}: only with waypoints (a walk); a constant velocity is vx, vy")
        return Mover(radius, _num(where, o, "x"), _num(where, o, "y"), _num(where, o, "vx", 0.0),
                     _num(where, o, "vy", 0.0))
    wp = o["waypoints"]
    if not isinstance(wp, list) or len(wp) < 2:
        raise ScenarioError(f"{where}.waypoints: expected at least two [x, y] points, got {wp!r}")
    pts = []
    for j, p in enumerate(wp):
        if not (isinstance(p, list) and len(p) == 2 and all(
                isinstance(q, (int, float)) and not isinstance(q, bool) and math.isfinite(q) for q in p)):
            raise ScenarioError(f"{where}.waypoints[{j}]: expected [x, y] as two finite numbers, got {p!r}")
        pts.append((float(p[0]), float(p[1])))
    if all(math.hypot(p[0] - pts[0][0], p[1] - pts[0][1]) < 1e-9 for p in pts):
        raise ScenarioError(f"{where}.waypoints: all at one point (a walk needs somewhere to go)")
    for k in ("vx", "vy"):
        if k in o:
            raise ScenarioError(f"{where}.{k}: not with waypoints (a walk's velocity comes from its speed)")
    if "speed" not in o:
        raise ScenarioError(f"{where}.speed: missing (a walk through waypoints needs a speed > 0, m/s)")
    speed = _num(where, o, "speed", positive=True)
    loop = o.get("loop", False)
    if not isinstance(loop, bool):
        raise ScenarioError(f"{where}.loop: expected true or false, got {loop!r}")
    for k, i in (("x", 0), ("y", 1)):
        if k in o and abs(_num(where, o, k) - pts[0][i]) > 1e-6:
            raise ScenarioError(f"{where}.{k}: a walk starts at waypoints[0] ({pts[0][0]:g}, {pts[0][1]:g}); "
                                f"give x and y equal to it, or leave them out")
    return Mover(radius, pts[0][0], pts[0][1], waypoints=tuple(pts), speed=speed, loop=loop)


def load_scenario(path: str | Path) -> Scenario:
    path = Path(path)
    data = files.read_toml(path, ScenarioError, "scenario")
    return parse_scenario(data, str(path))


def default_time_limit_s(scenario: Scenario, v_max_m_s: float) -> float:
    """The scenario's [sim] time_limit_s, or 30 s plus six times the straight-line travel time."""
    if scenario.time_limit_s > 0.0:
        return scenario.time_limit_s
    d = math.hypot(scenario.target[0] - scenario.start[0], scenario.target[1] - scenario.start[1])
    return 30.0 + 6.0 * d / v_max_m_s


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"no TOML form for {v!r}")


def scenario_toml(sc: Scenario) -> str:
    """The scenario as a scenario file (``load_scenario`` reads back the same world): how a generated
    world (``hil.worlds``) reaches a process that takes a file, such as ``python -m plant_sim``."""
    lines = [f"name = {_toml_value(sc.name)}", "",
             "[start]", f"x = {sc.start[0]!r}", f"y = {sc.start[1]!r}", f"theta = {sc.start[2]!r}", "",
             "[target]", f"x = {sc.target[0]!r}", f"y = {sc.target[1]!r}", f"radius = {sc.target[2]!r}"]
    for o in sc.world.obstacles:
        lines += ["", "[[obstacle]]", f"x = {o.x!r}", f"y = {o.y!r}", f"radius = {o.radius!r}"]
    for w in sc.world.walls:
        lines += ["", "[[wall]]", f"x1 = {w.x1!r}", f"y1 = {w.y1!r}", f"x2 = {w.x2!r}", f"y2 = {w.y2!r}"]
    for m in sc.world.movers:
        lines += ["", "[[mover]]", f"radius = {m.radius!r}"]
        if m.waypoints:
            lines += [f"waypoints = {_toml_value([list(p) for p in m.waypoints])}", f"speed = {m.speed!r}",
                      f"loop = {_toml_value(m.loop)}"]
        else:
            lines += [f"x = {m.x!r}", f"y = {m.y!r}", f"vx = {m.vx!r}", f"vy = {m.vy!r}"]
    for name, table in (("robot", sc.robot_table), ("controller", sc.controller_table), ("base", sc.base_table)):
        if table:
            lines += ["", f"[{name}]"] + [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    emu = {f.name: getattr(sc.emulation, f.name) for f in fields(sc.emulation)
           if getattr(sc.emulation, f.name) != f.default}
    if emu:
        lines += ["", "[emulation]"] + [f"{k} = {_toml_value(v)}" for k, v in emu.items()]
    if sc.time_limit_s > 0.0:
        lines += ["", "[sim]", f"time_limit_s = {sc.time_limit_s!r}"]
    return "\n".join(lines) + "\n"
