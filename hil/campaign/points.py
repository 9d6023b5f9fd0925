"""A campaign's parameter points: the base settings, the sweep grid over them, and one run's task.

A *point* is a flat mapping of config keys to values: ``rate`` (Hz), ``controller.KEY`` (any key of
the ``[controller]`` table), ``runtime.KEY`` (the ``[runtime]`` table: staleness, E2E, status
decimation...) and ``robot.KEY`` (any key of the ``[robot]`` table, both sides: the plant's physics
and the controller's belief, as in a scenario file). ``[base]`` and ``[security]`` are not swept here:
the in-process campaign drives the lcnav base (``hil.sil --base`` runs the others). Values on the command line are
TOML literals (``0.3``, ``true``, ``[1, 2]``) or bare strings (``paper``); every point is validated by
the same loaders as a scenario file before any run starts, so a bad key or a value of the wrong type
is an error naming it, not a failed campaign.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import time
from dataclasses import dataclass
from typing import Any, Mapping

from can_db.files import CutMessage
from firmware_py.params import ConfigError, ControllerParams, Params, RobotGeometry, RuntimeParams, params_from_tables
from plant_sim import Scenario, ScenarioError
from plant_sim.physics import PlantParams
from plant_sim.scenario import _robot

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

SECTIONS = ("rate", "controller.", "runtime.", "robot.")


class PointError(CutMessage, ValueError):
    """A sweep or override key or value that no run could use; the message names it."""


def parse_value(text: str) -> Any:
    """A TOML literal (number, boolean, array, quoted string), else the bare text as a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def check_key(key: str) -> None:
    if key == "rate":
        return
    section, _, name = key.partition(".")
    known = {"controller": {f.name for f in dataclasses.fields(ControllerParams)},
             "runtime": {f.name for f in dataclasses.fields(RuntimeParams)},
             "robot": {f.name for f in dataclasses.fields(PlantParams)} | {f.name for f in dataclasses.fields(RobotGeometry)}}
    if section not in known or not name:
        raise PointError(f"{key!r}: unknown key (sweepable: rate, controller.KEY, runtime.KEY, robot.KEY)")
    if name not in known[section]:
        raise PointError(f"{key!r}: unknown key (known in {section}: {', '.join(sorted(known[section]))})")


def parse_sweep(specs: list[str]) -> list[tuple[str, tuple[Any, ...]]]:
    """``KEY=V1,V2,...`` options into axes; a key twice, an unknown key or no value is an error."""
    axes: list[tuple[str, tuple[Any, ...]]] = []
    for spec in specs:
        key, sep, values = spec.partition("=")
        key = key.strip()
        if not sep or not values.strip():
            raise PointError(f"--sweep {spec!r}: expected KEY=V1,V2,...")
        check_key(key)
        if any(k == key for k, _ in axes):
            raise PointError(f"--sweep {key}: given twice")
        vals = tuple(parse_value(v.strip()) for v in _split(values))
        if len(set(map(repr, vals))) != len(vals):
            raise PointError(f"--sweep {key}: a value repeated in {values!r}")
        axes.append((key, vals))
    return axes


def _split(values: str) -> list[str]:
    """Split on commas outside brackets, so array values ([1, 2]) survive."""
    out, depth, cur = [], 0, ""
    for ch in values:
        if ch == "," and depth == 0:
            out.append(cur)
            cur = ""
            continue
        depth += (ch == "[") - (ch == "]")
        cur += ch
    out.append(cur)
    return out


def grid(base: Mapping[str, Any], axes: list[tuple[str, tuple[Any, ...]]]) -> list[dict[str, Any]]:
    """Every combination of the axes over the base point (the first axis varies slowest)."""
    points = []
    for combo in itertools.product(*(vals for _, vals in axes)):
        p = dict(base)
        p.update(zip((k for k, _ in axes), combo))
        if isinstance(p.get("rate"), int) and not isinstance(p.get("rate"), bool):
            p["rate"] = float(p["rate"])   # one name for one rate: 100 and 100.0 are the same point
        points.append(dict(sorted(p.items())))
    return points


def point_hash(family: str, point: Mapping[str, Any]) -> str:
    """A stable name for a point: a run's result depends on its family, its point and its seed only."""
    doc = json.dumps({"family": family, "point": dict(sorted(point.items()))}, sort_keys=True)
    return hashlib.sha256(doc.encode()).hexdigest()[:12]


def point_label(point: Mapping[str, Any], axes_keys: list[str] | None = None) -> str:
    keys = axes_keys if axes_keys is not None else sorted(point)
    return " ".join(f"{k}={point[k]}" for k in keys) or "(defaults)"


def apply_point(sc: Scenario, point: Mapping[str, Any]) -> tuple[Scenario, dict[str, Any], float]:
    """(scenario with robot.* applied, controller overrides, rate_hz); ScenarioError/PointError if bad."""
    rate = point.get("rate", 100.0)
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not math.isfinite(rate) \
            or not 0.0 < rate <= 10000.0:
        raise PointError(f"rate: expected a number in (0, 10000] Hz, got {rate!r}")
    ctl = {k.partition(".")[2]: v for k, v in point.items() if k.startswith("controller.")}
    robot = {k.partition(".")[2]: v for k, v in point.items() if k.startswith("robot.")}
    if robot:
        plant_keys = {f.name for f in dataclasses.fields(PlantParams)}
        checked = _robot("robot", {k: v for k, v in robot.items() if k in plant_keys})
        sc = dataclasses.replace(sc, robot=dataclasses.replace(
            sc.robot, **{k: getattr(checked, k) for k in robot if k in plant_keys}),
            robot_table={**sc.robot_table, **robot})
    return sc, ctl, float(rate)


def params_for(sc: Scenario, point: Mapping[str, Any]) -> tuple[Scenario, Params, float]:
    """(scenario, controller parameters, rate_hz) of a world under a point; ConfigError/ScenarioError/PointError."""
    from hil.loop import controller_params
    sc, ctl, rate = apply_point(sc, point)
    params = controller_params(sc, ctl)
    rt = {k.partition(".")[2]: v for k, v in point.items() if k.startswith("runtime.")}
    if rt:
        params = params_from_tables(base=params, runtime=rt, where=sc.name)
    return sc, params, rate


def validate(family: str, points: list[dict[str, Any]]) -> None:
    """Build every point's parameters for its family's first world: a bad value fails here, named."""
    from hil.worlds import world
    sc0 = world(family, 0)
    for p in points:
        for k in p:
            check_key(k)
        try:
            params_for(sc0, p)
        except (ConfigError, ScenarioError) as e:
            raise PointError(f"{point_label(p)}: {e}") from None


@dataclass(frozen=True)
class Task:
    """One run: a world of ``family`` from ``seed`` under ``point``. Picklable, for any executor."""
    family: str
    seed: int
    point: tuple[tuple[str, Any], ...]

    @property
    def key(self) -> tuple[str, int]:
        return point_hash(self.family, dict(self.point)), self.seed


def run_task(task: Task) -> dict[str, Any]:
    """The run's row: its summary (outcome, time, clearance, path, switches) with its identity.

    A run that raises is a row too (outcome ``error``, the exception in ``error``): one bad world
    must not end a campaign of thousands, and it is counted and reported, never dropped.
    ``wall_s`` is the only field that is not a function of the task (the worker's own measure)."""
    from hil.loop import run_closed_loop
    from hil.worlds import world
    t0 = time.perf_counter()
    point = dict(task.point)
    tags: list[str] = []
    try:
        sc = world(task.family, task.seed)
        tags = list(sc.tags)
        sc, params, rate = params_for(sc, point)
        run = run_closed_loop(sc, params, rate)
        s = run.summary()
        s.update(n_obstacles=len(sc.world.obstacles), n_walls=len(sc.world.walls))
    except Exception as e:  # noqa: BLE001 - reported in the row, see the docstring
        s = {"outcome": "error", "error": f"{type(e).__name__}: {e}", "time_s": 0.0, "min_clearance_m": math.inf,
             "path_length_m": 0.0, "final_distance_m": None, "t_min_s": math.nan, "switches": []}
    s.update(seed=task.seed, family=task.family, tags=tags or [task.family], point=point, point_hash=task.key[0],
             wall_s=round(time.perf_counter() - t0, 4))
    return s
