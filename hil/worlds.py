"""Seeded random worlds for campaigns: two families, each world from its seed alone.

- ``easy`` (``random_world``): 1-6 circular obstacles between a random start and target.
- ``hard`` (``hard_world``): rooms. 6-12 obstacles (radius 0.1-0.8 m), obstacles on the start-target
  line, a gap pair across it (0.30-0.95 m between edges) in half the worlds, the target 0.22-0.60 m
  from an obstacle's edge in 40 %, a start facing away from the target in half, an arena box of
  walls in 30 % and an interior wall segment across the line in 25 %. A world is kept only if a
  grid search finds a path from start to target with at least ``clearance_m`` (2 cm) of physical
  clearance (``solvable``); otherwise the generator draws again from the same seed's stream.

Each world carries its feature tags (``Scenario.tags``) for the campaign's breakdown.
"""

from __future__ import annotations

import math
import random

import numpy as np

from plant_sim import Scenario
from plant_sim.physics import PlantParams
from plant_sim.world import Obstacle, Wall, World

FAMILIES = ("easy", "hard")


def random_world(seed: int, *, arena_m: float = 8.0, n_min: int = 1, n_max: int = 6,
                 r_min_m: float = 0.15, r_max_m: float = 0.5, clear_m: float = 0.45,
                 robot: PlantParams | None = None) -> Scenario:
    """A feasible world from ``seed`` alone (random.Random(seed), no global state).

    Start and target are at least half the arena apart; obstacles keep ``clear_m`` (beyond the robot
    radius) from the start and the target so that both are reachable, and do not overlap each
    other (they may be too close to pass between: the controller has to go around both).
    """
    rng = random.Random(seed)
    robot = robot or PlantParams()
    while True:
        sx, sy, tx, ty = (rng.uniform(0.0, arena_m) for _ in range(4))
        if math.hypot(tx - sx, ty - sy) >= 0.5 * arena_m:
            break
    theta = rng.uniform(-math.pi, math.pi)
    n = rng.randint(n_min, n_max)
    obstacles: list[Obstacle] = []
    tries = 0
    while len(obstacles) < n and tries < 2000:
        tries += 1
        r = rng.uniform(r_min_m, r_max_m)
        # Bias obstacles towards the straight path so that most of them matter.
        u = rng.uniform(0.15, 0.85)
        off = rng.gauss(0.0, 0.8)
        L = math.hypot(tx - sx, ty - sy)
        nx, ny = -(ty - sy) / L, (tx - sx) / L
        x, y = sx + u * (tx - sx) + off * nx, sy + u * (ty - sy) + off * ny
        if min(math.hypot(x - sx, y - sy), math.hypot(x - tx, y - ty)) < r + robot.robot_radius_m + clear_m:
            continue
        if any(math.hypot(x - o.x, y - o.y) < r + o.radius + 0.05 for o in obstacles):
            continue
        obstacles.append(Obstacle(x, y, r))
    return Scenario(name=f"random-{seed}", start=(sx, sy, theta), target=(tx, ty, 0.1),
                    world=World(tuple(obstacles)), robot=robot, tags=("easy",))


# -- solvability ------------------------------------------------------------------------------

def clearance_grid(world: World, xs: np.ndarray, ys: np.ndarray, robot_radius_m: float) -> np.ndarray:
    """Physical clearance of the robot's disc at every grid point (rows: y, columns: x)."""
    X, Y = np.meshgrid(xs, ys)
    best = np.full(X.shape, np.inf)
    for o in world.obstacles:
        best = np.minimum(best, np.hypot(X - o.x, Y - o.y) - o.radius)
    for w in world.walls:
        ex, ey = w.x2 - w.x1, w.y2 - w.y1
        l2 = ex * ex + ey * ey
        t = np.clip(((X - w.x1) * ex + (Y - w.y1) * ey) / l2, 0.0, 1.0) if l2 > 0 else np.zeros_like(X)
        best = np.minimum(best, np.hypot(X - (w.x1 + t * ex), Y - (w.y1 + t * ey)))
    return best - robot_radius_m


def solvable(world: World, start: tuple[float, float], target: tuple[float, float, float], robot_radius_m: float,
             clearance_m: float = 0.02, cell_m: float = 0.04, margin_m: float = 1.5) -> bool:
    """Is there a 4-connected grid path from start to the target disc whose every cell keeps
    ``clearance_m`` + half a cell of physical clearance (so the straight moves between cell centres
    keep ``clearance_m``)? A flood fill over a numpy grid: ~10-50 ms for an 8 m world."""
    xs_all = [start[0], target[0]] + [o.x for o in world.obstacles] + [w.x1 for w in world.walls] + \
        [w.x2 for w in world.walls]
    ys_all = [start[1], target[1]] + [o.y for o in world.obstacles] + [w.y1 for w in world.walls] + \
        [w.y2 for w in world.walls]
    x0, x1 = min(xs_all) - margin_m, max(xs_all) + margin_m
    y0, y1 = min(ys_all) - margin_m, max(ys_all) + margin_m
    xs = np.arange(x0, x1 + cell_m, cell_m)
    ys = np.arange(y0, y1 + cell_m, cell_m)
    free = clearance_grid(world, xs, ys, robot_radius_m) >= clearance_m + 0.5 * cell_m * math.sqrt(2.0)
    X, Y = np.meshgrid(xs, ys)
    goal = free & (np.hypot(X - target[0], Y - target[1]) <= target[2])
    si, sj = int(round((start[1] - y0) / cell_m)), int(round((start[0] - x0) / cell_m))
    if not goal.any():
        return False
    reach = np.zeros_like(free)
    # the start cell may sit closer to an obstacle than the grid's margin: seed its free neighbours
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            i, j = si + di, sj + dj
            if 0 <= i < free.shape[0] and 0 <= j < free.shape[1] and free[i, j]:
                reach[i, j] = True
    if not reach.any():
        return False
    while True:
        grown = reach.copy()
        grown[1:, :] |= reach[:-1, :]
        grown[:-1, :] |= reach[1:, :]
        grown[:, 1:] |= reach[:, :-1]
        grown[:, :-1] |= reach[:, 1:]
        grown &= free
        if (grown & goal).any():
            return True
        if (grown == reach).all():
            return False
        reach = grown


# -- the hard family --------------------------------------------------------------------------

def _line_point(sx: float, sy: float, tx: float, ty: float, u: float, off: float) -> tuple[float, float]:
    L = math.hypot(tx - sx, ty - sy)
    nx, ny = -(ty - sy) / L, (tx - sx) / L
    return sx + u * (tx - sx) + off * nx, sy + u * (ty - sy) + off * ny


def _draw_hard(rng: random.Random, robot: PlantParams, arena_m: float):
    rr = robot.robot_radius_m
    while True:
        sx, sy, tx, ty = (rng.uniform(0.5, arena_m - 0.5) for _ in range(4))
        if math.hypot(tx - sx, ty - sy) >= 0.5 * arena_m:
            break
    tags: list[str] = []
    to_target = math.atan2(ty - sy, tx - sx)
    if rng.random() < 0.5:
        theta = to_target + math.pi + rng.uniform(-0.6, 0.6)
        tags.append("facing_away")
    else:
        theta = rng.uniform(-math.pi, math.pi)
    obstacles: list[Obstacle] = []
    walls: list[Wall] = []

    def fits(x: float, y: float, r: float, gap_ok: float = 0.05) -> bool:
        if math.hypot(x - sx, y - sy) < r + rr + 0.3:
            return False
        if math.hypot(x - tx, y - ty) < r + rr + 0.02:
            return False
        return all(math.hypot(x - o.x, y - o.y) >= r + o.radius + gap_ok for o in obstacles)

    if rng.random() < 0.4:   # the target near an obstacle's edge
        for _ in range(50):
            r = rng.uniform(0.1, 0.8)
            gap = rng.uniform(0.22, 0.60)
            ang = rng.uniform(-math.pi, math.pi)
            x, y = tx + (r + gap) * math.cos(ang), ty + (r + gap) * math.sin(ang)
            if fits(x, y, r):
                obstacles.append(Obstacle(x, y, r))
                tags.append("near_target")
                break
    if rng.random() < 0.5:   # a gap pair across the line
        u = rng.uniform(0.3, 0.7)
        gap = rng.uniform(0.30, 0.95)
        r1, r2 = rng.uniform(0.1, 0.8), rng.uniform(0.1, 0.8)
        shift = rng.uniform(-0.3, 0.3)
        c1 = _line_point(sx, sy, tx, ty, u, shift + 0.5 * gap + r1)
        c2 = _line_point(sx, sy, tx, ty, u, shift - 0.5 * gap - r2)
        if fits(*c1, r1) and fits(*c2, r2, gap_ok=gap - 0.01):
            obstacles += [Obstacle(*c1, r1), Obstacle(*c2, r2)]
            tags.append("gap")
    n = rng.randint(6, 12)
    tries = 0
    while len(obstacles) < n and tries < 2000:
        tries += 1
        r = rng.uniform(0.1, 0.8)
        on_line = rng.random() < 0.35
        x, y = _line_point(sx, sy, tx, ty, rng.uniform(0.15, 0.85), rng.gauss(0.0, 0.15 if on_line else 1.2))
        if fits(x, y, r):
            obstacles.append(Obstacle(x, y, r))
            if on_line and "on_line" not in tags:
                tags.append("on_line")
    if rng.random() < 0.3:   # an arena box
        xs = [sx, tx] + [o.x for o in obstacles]
        ys = [sy, ty] + [o.y for o in obstacles]
        m = rng.uniform(0.6, 1.2)
        x0, x1, y0, y1 = min(xs) - m, max(xs) + m, min(ys) - m, max(ys) + m
        walls += [Wall(x0, y0, x1, y0), Wall(x1, y0, x1, y1), Wall(x1, y1, x0, y1), Wall(x0, y1, x0, y0)]
        tags.append("arena")
    if rng.random() < 0.25:  # an interior wall across the line
        u = rng.uniform(0.3, 0.7)
        length = rng.uniform(1.0, 3.0)
        cx, cy = _line_point(sx, sy, tx, ty, u, rng.uniform(-0.6, 0.6))
        ang = to_target + math.pi / 2 + rng.uniform(-0.5, 0.5)
        dx, dy = 0.5 * length * math.cos(ang), 0.5 * length * math.sin(ang)
        wall = Wall(cx - dx, cy - dy, cx + dx, cy + dy)
        walls.append(wall)
        tags.append("wall")
    world = World(tuple(obstacles), tuple(walls))
    return (sx, sy, theta), (tx, ty, 0.1), world, tags


def hard_world(seed: int, *, arena_m: float = 8.0, clearance_m: float = 0.02,
               robot: PlantParams | None = None) -> Scenario:
    """A solvable hard world from ``seed`` alone (see the module docstring)."""
    rng = random.Random(f"hard-{seed}")
    robot = robot or PlantParams()
    for attempt in range(200):
        start, target, world, tags = _draw_hard(rng, robot, arena_m)
        if world.clearance(start[0], start[1], robot.robot_radius_m) < 0.05:
            continue
        if world.clearance(target[0], target[1], robot.robot_radius_m) < clearance_m:
            continue
        if solvable(world, start[:2], target, robot.robot_radius_m, clearance_m):
            if attempt:
                tags.append("redrawn")
            return Scenario(name=f"hard-{seed}", start=start, target=target, world=world, robot=robot,
                            tags=("hard", *tags))
    raise RuntimeError(f"hard world {seed}: no solvable draw in 200 attempts")


def world(family: str, seed: int) -> Scenario:
    """The world of ``seed`` in ``family`` ('easy' or 'hard')."""
    if family == "hard":
        return hard_world(seed)
    if family == "easy":
        return random_world(seed)
    raise ValueError(f"unknown world family {family!r} (known: {', '.join(FAMILIES)})")


def load_source(source: str) -> Scenario:
    """A scenario file (``*.toml``) or a generated world ``FAMILY:SEED`` (e.g. ``hard:10001``); a bad
    one is a ScenarioError naming it."""
    from plant_sim import ScenarioError, load_scenario
    fam, sep, seed = source.partition(":")
    if sep and fam in FAMILIES:
        if not seed.isdigit():
            raise ScenarioError(f"{source!r}: FAMILY:SEED needs a non-negative integer seed")
        return world(fam, int(seed))
    from pathlib import Path
    if not source.endswith(".toml") and not Path(source).exists():
        raise ScenarioError(f"{source!r}: expected a scenario .toml or FAMILY:SEED (families: {', '.join(FAMILIES)})")
    return load_scenario(source)

