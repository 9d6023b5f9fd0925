"""Seeded random worlds for campaigns: 1-6 circular obstacles between a random start and target."""

from __future__ import annotations

import math
import random

from plant_sim import Scenario
from plant_sim.physics import PlantParams
from plant_sim.world import Obstacle, World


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
                    world=World(tuple(obstacles)), robot=robot)
