"""Seeded random worlds for campaigns: each family's world from its seed alone.

- ``easy`` (``random_world``): 1-6 circular obstacles between a random start and target.
- ``hard`` (``hard_world``): rooms. 6-12 obstacles (radius 0.1-0.8 m), obstacles on the start-target
  line, a gap pair across it (0.30-0.95 m between edges) in half the worlds, the target 0.22-0.60 m
  from an obstacle's edge in 40 %, a start facing away from the target in half, an arena box of
  walls in 30 % and an interior wall segment across the line in 25 %. A world is kept only if a
  grid search finds a path from start to target with at least ``clearance_m`` (2 cm) of physical
  clearance (``solvable``); otherwise the generator draws again from the same seed's stream.
- ``box``: hard rooms always closed by an arena box (``hard_world(seed, box=True)``, seeds of their
  own): the hard family's weak point, a sub-family reported on its own.
- ``crowd``, ``crossing``: people walking (below).

Each world carries its feature tags (``Scenario.tags``) for the campaign's breakdown.
"""

from __future__ import annotations

import math
import random

import numpy as np

from plant_sim import Scenario
from plant_sim.physics import PlantParams
from plant_sim.world import Mover, Obstacle, Wall, World

FAMILIES = ("easy", "hard", "box", "crowd", "crossing")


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


def _draw_hard(rng: random.Random, robot: PlantParams, arena_m: float, box: bool = False):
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
    if rng.random() < 0.3 or box:   # an arena box (always in the box family; the draw is made either way)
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
               robot: PlantParams | None = None, box: bool = False) -> Scenario:
    """A solvable hard world from ``seed`` alone (see the module docstring). ``box``: the ``box``
    family, hard rooms always closed by an arena box (the hard family's weak point, issue 31), from
    their own seeds."""
    family = "box" if box else "hard"
    rng = random.Random(f"{family}-{seed}")
    robot = robot or PlantParams()
    for attempt in range(200):
        start, target, world, tags = _draw_hard(rng, robot, arena_m, box)
        if world.clearance(start[0], start[1], robot.robot_radius_m) < 0.05:
            continue
        if world.clearance(target[0], target[1], robot.robot_radius_m) < clearance_m:
            continue
        if solvable(world, start[:2], target, robot.robot_radius_m, clearance_m):
            if attempt:
                tags.append("redrawn")
            return Scenario(name=f"{family}-{seed}", start=start, target=target, world=world, robot=robot,
                            tags=(family, *tags))
    raise RuntimeError(f"{family} world {seed}: no solvable draw in 200 attempts")


# -- movers: paths that keep out of the static obstacles ----------------------------------------

def detour(path: list[tuple[float, float]], world: World, radius_m: float, clearance_m: float = 0.05,
           depth: int = 4) -> list[tuple[float, float]]:
    """``path`` with waypoints added where a leg would bring a disc of ``radius_m`` within
    ``clearance_m`` of a static obstacle: a person walks round a pillar, not through it. Each such
    leg gets a waypoint beside the obstacle, on the side the leg passes it, and is checked again
    (``depth`` times at most)."""
    out = [path[0]]
    for a, b in zip(path, path[1:]):
        out.extend(_detour_leg(a, b, world, radius_m, clearance_m, depth)[1:])
    return out


def _detour_leg(a, b, world: World, radius_m: float, clearance_m: float, depth: int):
    ex, ey = b[0] - a[0], b[1] - a[1]
    l2 = ex * ex + ey * ey
    worst = None
    for o in world.obstacles:
        u = 0.0 if l2 <= 0.0 else max(0.0, min(1.0, ((o.x - a[0]) * ex + (o.y - a[1]) * ey) / l2))
        qx, qy = a[0] + u * ex, a[1] + u * ey
        need = o.radius + radius_m + clearance_m
        d = math.hypot(qx - o.x, qy - o.y)
        if d < need and 0.0 < u < 1.0 and (worst is None or need - d > worst[0]):
            worst = (need - d, o, qx, qy, d, need)
    if worst is None or depth <= 0:
        return [a, b]
    _, o, qx, qy, d, need = worst
    if d > 1e-6:
        nx, ny = (qx - o.x) / d, (qy - o.y) / d
    else:
        L = math.sqrt(l2)
        nx, ny = -ey / L, ex / L
    w = (o.x + nx * need * 1.05, o.y + ny * need * 1.05)
    first = _detour_leg(a, w, world, radius_m, clearance_m, depth - 1)
    return first + _detour_leg(w, b, world, radius_m, clearance_m, depth - 1)[1:]


# -- the crossing runs: one person on the paper scenario's straight line ------------------------

#: the kinds of crossing, the mover's speeds (m/s) and the times it reaches the line's midpoint (s)
CROSSING_KINDS = ("crossing", "head_on", "overtaking")
CROSSING_SPEEDS_M_S = (0.2, 0.4, 0.8)
CROSSING_TIMES_S = (4.0, 6.0, 8.0, 10.0, 12.0, 14.0, 16.0)
CROSSING_COUNT = len(CROSSING_KINDS) * len(CROSSING_SPEEDS_M_S) * len(CROSSING_TIMES_S)
#: a person's radius in the crossing runs (m)
PERSON_RADIUS_M = 0.25


def crossing_world(seed: int) -> Scenario:
    """The paper scenario with one person (a disc of 0.25 m) at the midpoint of its straight line (or
    the nearest point of the line where a person fits: the midpoint is 0.65 m from the middle
    obstacle's centre, 5 cm too close for a 0.25 m person beside a 0.45 m obstacle) at one of seven times: seeds 0-20 cross the line at right angles (0.2, 0.4, 0.8 m/s; 4, 6, ..., 16 s),
    21-41 walk the line head-on (from the target's side), 42-62 along it in the robot's direction
    (overtaking the robot, or overtaken by it). The person walks round the scenario's obstacles
    (``detour``: 5 cm clear), at its speed, and walks on past the scene. No randomness: the seed is
    the index of the run."""
    if not 0 <= seed < CROSSING_COUNT:
        raise ValueError(f"crossing world {seed}: the crossing runs are seeds 0-{CROSSING_COUNT - 1}")
    from pathlib import Path
    from plant_sim import load_scenario
    base = load_scenario(Path(__file__).parent / "scenarios" / "paper.toml")
    kind = CROSSING_KINDS[seed // 21]
    v = CROSSING_SPEEDS_M_S[(seed % 21) // 7]
    t_line = CROSSING_TIMES_S[seed % 7]
    (sx, sy, _), (tx, ty, _) = base.start, base.target
    L = math.hypot(tx - sx, ty - sy)
    ux, uy = (tx - sx) / L, (ty - sy) / L
    mx, my = _clear_on_line(sx, sy, ux, uy, 0.5 * L, base.world, PERSON_RADIUS_M + 0.05)
    dx, dy = {"crossing": (-uy, ux), "head_on": (-ux, -uy), "overtaking": (ux, uy)}[kind]
    # a straight walk through the midpoint, long enough to start and end off the scene, bent round
    # the obstacles; it starts where it is t_line before the midpoint along the bent path
    far = 40.0
    path = detour([(mx - dx * far, my - dy * far), (mx, my), (mx + dx * far, my + dy * far)], base.world,
                  PERSON_RADIUS_M)
    to_mid = 0.0
    for (ax, ay), (bx, by) in zip(path, path[1:]):
        if (ax, ay) == (mx, my):
            break
        to_mid += math.hypot(bx - ax, by - ay)
    start_s = to_mid - v * t_line
    pts = _walk_from(path, start_s)
    if kind == "overtaking" and math.hypot(pts[0][0] - sx, pts[0][1] - sy) < PERSON_RADIUS_M + 0.2 + 0.05:
        raise ValueError(f"crossing world {seed}: the person would start on the robot")   # none of the 63 does
    mover = Mover(PERSON_RADIUS_M, pts[0][0], pts[0][1], waypoints=tuple(pts), speed=v)
    world = World(base.world.obstacles, base.world.walls, (mover,))
    return Scenario(name=f"crossing-{seed}", start=base.start, target=base.target, world=world,
                    robot=base.robot, tags=("crossing", kind, f"v{v:g}", f"t{t_line:g}"))


def _clear_on_line(sx: float, sy: float, ux: float, uy: float, s_mid: float, world: World,
                   reach_m: float) -> tuple[float, float]:
    """The point of the line s -> u nearest to arc length ``s_mid`` that is ``reach_m`` clear of every
    static obstacle (searched in 1 cm steps either way)."""
    for k in range(0, 400):
        for sgn in ((1,) if k == 0 else (-1, 1)):
            d = s_mid + sgn * 0.01 * k
            x, y = sx + ux * d, sy + uy * d
            if all(math.hypot(x - o.x, y - o.y) >= o.radius + reach_m for o in world.obstacles):
                return x, y
    return sx + ux * s_mid, sy + uy * s_mid


def _walk_from(path: list[tuple[float, float]], s0: float) -> list[tuple[float, float]]:
    """The part of the polyline ``path`` from arc length ``s0`` on."""
    s = 0.0
    for i, ((ax, ay), (bx, by)) in enumerate(zip(path, path[1:])):
        L = math.hypot(bx - ax, by - ay)
        if s + L > s0:
            u = (s0 - s) / L
            return [(ax + u * (bx - ax), ay + u * (by - ay))] + list(path[i + 1:])
        s += L
    return list(path[-2:])


# -- the crowd family: the hard family's rooms with people walking through them ------------------

#: the kinds of walk a crowd world's movers take
CROWD_KINDS = ("crossing", "head_on", "overtaking", "wander")
#: the share of crowd worlds whose movers are all slow (0.2-0.3 m/s: slower than the robot)
CROWD_SLOW_SHARE = 0.4
#: a mover keeps this far (beyond the robot's footprint) from the robot's start for its first seconds
_SPAWN_CLEAR_M, _SPAWN_CLEAR_S = 0.3, 3.0
#: a mover that stands at the end of its walk stands this far (beyond both footprints) from the
#: start and the target
_STAND_CLEAR_M = 1.0


def crowd_world(seed: int) -> Scenario:
    """The hard family's room of ``seed`` (``hard_world(seed)``) with 1-6 movers, from ``seed`` alone.

    Each mover is a person (radius 0.2-0.3 m) on one of four walks: once across the start-target line
    at right angles at a random point, once head-on along it from beyond the target, once along it in
    the robot's direction from behind the start (overtaking or overtaken), each starting somewhere
    before the line (or the robot's way) and standing at its end, or round 3-5 random points of the
    room for the whole run (a wanderer). Speeds: 0.2-0.3 m/s for every mover of
    the ``slow`` worlds (40 %), 0.2-1.5 m/s otherwise. Walks go round the room's obstacles
    (``_WalkGrid``: 5 cm clear of obstacles and walls), start where the mover keeps clear of the
    robot's start (and of the target) for its first seconds, and end, for the walks that end, where
    the person stands 1 m clear of start and target and the room stays solvable with every standing
    person in it; a mover no draw can place is left out. Tags: the
    room's, ``crowd``, ``slow`` or ``fast``, each kind present, and the number of movers."""
    room = hard_world(seed)
    rng = random.Random(f"crowd-{seed}")
    slow = rng.random() < CROWD_SLOW_SHARE
    n = rng.randint(1, 6)
    movers: list[Mover] = []
    kinds: list[str] = []
    for _ in range(n):
        for _attempt in range(40):
            kind = rng.choice(CROWD_KINDS)
            m = _draw_mover(rng, room, kind, slow)
            if m is not None and _mover_fits(m, room, movers):
                movers.append(m)
                kinds.append(kind)
                break
    world = World(room.world.obstacles, room.world.walls, tuple(movers))
    tags = tuple(t for t in room.tags if t != "hard") + ("crowd", "slow" if slow else "fast") + \
        tuple(sorted(set(kinds))) + (f"movers_{len(movers)}",)
    return Scenario(name=f"crowd-{seed}", start=room.start, target=room.target, world=world, robot=room.robot,
                    tags=tags)


def _draw_mover(rng: random.Random, room: Scenario, kind: str, slow: bool) -> Mover | None:
    (sx, sy, _), (tx, ty, _) = room.start, room.target
    L = math.hypot(tx - sx, ty - sy)
    ux, uy = (tx - sx) / L, (ty - sy) / L
    nx, ny = -uy, ux
    v = rng.uniform(0.2, 0.3) if slow else rng.uniform(0.2, 1.5)
    r = round(rng.uniform(0.2, 0.3), 2)
    walls = room.world.walls
    if kind == "crossing":
        u = rng.uniform(0.2, 0.8)
        px, py = sx + u * L * ux, sy + u * L * uy
        d1, d2 = rng.uniform(1.5, 3.5), rng.uniform(1.5, 3.5)
        a = _pull_inside((px, py), (px - d1 * nx, py - d1 * ny), walls, r + 0.1)
        b = _pull_inside((px, py), (px + d2 * nx, py + d2 * ny), walls, r + 0.1)
        path = [a, b]
        meet: float | None = math.hypot(px - a[0], py - a[1])    # how far along its walk it meets the line
    elif kind in ("head_on", "overtaking"):
        off = rng.gauss(0.0, 0.3)
        e1, e2 = rng.uniform(1.0, 2.5), rng.uniform(1.0, 2.5)
        u = rng.uniform(0.2, 0.8)
        px, py = sx + u * L * ux + off * nx, sy + u * L * uy + off * ny
        a = _pull_inside((px, py), (sx - e1 * ux + off * nx, sy - e1 * uy + off * ny), walls, r + 0.1)
        b = _pull_inside((px, py), (tx + e2 * ux + off * nx, ty + e2 * uy + off * ny), walls, r + 0.1)
        path = [b, a] if kind == "head_on" else [a, b]
        meet = math.hypot(px - path[0][0], py - path[0][1])
    else:   # wander: through random points of the room
        xs = [sx, tx] + [o.x for o in room.world.obstacles]
        ys = [sy, ty] + [o.y for o in room.world.obstacles]
        x0, x1, y0, y1 = min(xs) - 0.5, max(xs) + 0.5, min(ys) - 0.5, max(ys) + 0.5
        path = [(rng.uniform(x0, x1), rng.uniform(y0, y1)) for _ in range(rng.randint(3, 5))]
        meet = None
    grid = _walk_grid(room, r)
    free_path = [grid._nearest_free(p) for p in path]
    if any(p is None for p in free_path):
        return None
    path = free_path      # type: ignore[assignment]
    loop = meet is None
    legs = list(zip(path, path[1:] + [path[0]])) if loop else list(zip(path, path[1:]))
    walk = [path[0]]
    for a, b in legs:     # a wanderer round its points; the others once through, then they stand
        leg = grid.route(a, b)
        if leg is None:
            return None
        walk.extend(leg[1:])
    total = sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(walk, walk[1:]))
    if total <= 0.1:
        return None
    if loop:
        pts = _rotate_loop(walk, rng.uniform(0.0, total))
    else:
        # it starts between its first point and where it meets the robot's line, so it meets it
        # within (that distance) / v of the start
        pts = _walk_from(walk, rng.uniform(0.0, min(meet, total - 0.05)))   # type: ignore[type-var]
    return Mover(r, pts[0][0], pts[0][1], waypoints=tuple(pts), speed=v, loop=loop)


class _WalkGrid:
    """Where a person of one radius can walk in a room: a 0.1 m grid of the cells with 5 cm of
    clearance (obstacles and walls), routed through by A* and smoothed by line of sight."""

    CELL_M = 0.1
    CLEAR_M = 0.05

    def __init__(self, world: World, x0: float, y0: float, x1: float, y1: float, radius_m: float):
        self.world, self.radius_m = world, radius_m
        self.x0, self.y0 = x0, y0
        xs = np.arange(x0, x1 + self.CELL_M, self.CELL_M)
        ys = np.arange(y0, y1 + self.CELL_M, self.CELL_M)
        half_diag = 0.5 * self.CELL_M * math.sqrt(2.0)
        self.free = clearance_grid(world, xs, ys, radius_m) >= self.CLEAR_M + half_diag
        self.nx, self.ny = len(xs), len(ys)

    def _cell(self, p: tuple[float, float]) -> tuple[int, int]:
        return (min(self.ny - 1, max(0, int(round((p[1] - self.y0) / self.CELL_M)))),
                min(self.nx - 1, max(0, int(round((p[0] - self.x0) / self.CELL_M)))))

    def _point(self, c: tuple[int, int]) -> tuple[float, float]:
        return (self.x0 + c[1] * self.CELL_M, self.y0 + c[0] * self.CELL_M)

    def _clear(self, a: tuple[float, float], b: tuple[float, float]) -> bool:
        """Every point of a -> b within half a cell of a free cell's centre (samples every 5 cm):
        the grid's margin (half a cell's diagonal) then keeps CLEAR_M along the whole leg."""
        n = max(1, int(math.hypot(b[0] - a[0], b[1] - a[1]) / 0.05))
        free = self.free
        for k in range(n + 1):
            x, y = a[0] + (b[0] - a[0]) * k / n, a[1] + (b[1] - a[1]) * k / n
            i, j = int(round((y - self.y0) / self.CELL_M)), int(round((x - self.x0) / self.CELL_M))
            if not (0 <= i < self.ny and 0 <= j < self.nx) or not free[i, j]:
                return False
        return True

    def _nearest_free(self, p: tuple[float, float], reach_cells: int = 10) -> tuple[float, float] | None:
        """p when it is clear, else the centre of the nearest free cell within ``reach_cells``."""
        if self._clear(p, p):
            return p
        ci, cj = self._cell(p)
        best = None
        for i in range(max(0, ci - reach_cells), min(self.ny, ci + reach_cells + 1)):
            for j in range(max(0, cj - reach_cells), min(self.nx, cj + reach_cells + 1)):
                if self.free[i, j]:
                    d = (i - ci) ** 2 + (j - cj) ** 2
                    if best is None or d < best[0]:
                        best = (d, (i, j))
        return None if best is None else self._point(best[1])

    def route(self, a: tuple[float, float], b: tuple[float, float]) -> list[tuple[float, float]] | None:
        """Waypoints from a to b (each moved to the nearest free place if it is not one), or None
        when no walk joins them."""
        a, b = self._nearest_free(a), self._nearest_free(b)    # type: ignore[assignment]
        if a is None or b is None:
            return None
        if self._clear(a, b):
            return [a, b]
        import heapq
        ca, cb = self._cell(a), self._cell(b)
        if not (self.free[ca] and self.free[cb]):
            return None
        came: dict[tuple[int, int], tuple[int, int] | None] = {ca: None}
        cost = {ca: 0.0}
        heap = [(0.0, ca)]
        steps = [(di, dj, math.hypot(di, dj)) for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj]
        while heap:
            _, cur = heapq.heappop(heap)
            if cur == cb:
                break
            for di, dj, w in steps:
                nb = (cur[0] + di, cur[1] + dj)
                if not (0 <= nb[0] < self.ny and 0 <= nb[1] < self.nx) or not self.free[nb]:
                    continue
                g = cost[cur] + w
                if g < cost.get(nb, math.inf):
                    cost[nb], came[nb] = g, cur
                    heapq.heappush(heap, (g + math.hypot(nb[0] - cb[0], nb[1] - cb[1]), nb))
        if cb not in came:
            return None
        cells = []
        c: tuple[int, int] | None = cb
        while c is not None:
            cells.append(c)
            c = came[c]
        pts = [a] + [self._point(c) for c in reversed(cells[1:-1])] + [b]
        out = [pts[0]]
        i = 0
        while i < len(pts) - 1:          # line of sight: the farthest point still in straight view
            j = len(pts) - 1
            while j > i + 1 and not self._clear(pts[i], pts[j]):
                j -= 1
            out.append(pts[j])
            i = j
        return out


_GRIDS: dict[tuple[str, float], _WalkGrid] = {}


def _walk_grid(room: Scenario, radius_m: float) -> _WalkGrid:
    """The room's walk grid for a person of ``radius_m`` (radii rounded to 1 cm; a few are kept)."""
    key = (room.name, round(radius_m + 0.005, 2))
    g = _GRIDS.get(key)
    if g is None:
        xs = [room.start[0], room.target[0]] + [o.x for o in room.world.obstacles] + \
            [w.x1 for w in room.world.walls] + [w.x2 for w in room.world.walls]
        ys = [room.start[1], room.target[1]] + [o.y for o in room.world.obstacles] + \
            [w.y1 for w in room.world.walls] + [w.y2 for w in room.world.walls]
        m = 4.0
        g = _WalkGrid(room.world, min(xs) - m, min(ys) - m, max(xs) + m, max(ys) + m, key[1])
        if len(_GRIDS) > 16:
            _GRIDS.clear()
        _GRIDS[key] = g
    return g


def _pull_inside(p: tuple[float, float], q: tuple[float, float], walls, reach_m: float) -> tuple[float, float]:
    """q, or the point of p -> q ``reach_m`` short of the first wall that leg would meet."""
    for _ in range(60):
        if not any(_crosses_wall(p, q, w, reach_m) for w in walls):
            return q
        q = (p[0] + 0.9 * (q[0] - p[0]), p[1] + 0.9 * (q[1] - p[1]))
    return p


def _crosses_wall(a, b, w: Wall, reach_m: float) -> bool:
    """Does the leg a -> b come within ``reach_m`` of the wall segment (or cross it)?"""
    def seg_dist(p, q, r1, r2):
        ex, ey = q[0] - p[0], q[1] - p[1]
        l2 = ex * ex + ey * ey
        best = math.inf
        for cx, cy in (r1, r2):
            u = 0.0 if l2 <= 0.0 else max(0.0, min(1.0, ((cx - p[0]) * ex + (cy - p[1]) * ey) / l2))
            best = min(best, math.hypot(cx - p[0] - u * ex, cy - p[1] - u * ey))
        return best
    p1, p2 = (w.x1, w.y1), (w.x2, w.y2)
    d1x, d1y = b[0] - a[0], b[1] - a[1]
    d2x, d2y = p2[0] - p1[0], p2[1] - p1[1]
    den = d1x * d2y - d1y * d2x
    if abs(den) > 1e-12:
        t = ((p1[0] - a[0]) * d2y - (p1[1] - a[1]) * d2x) / den
        u = ((p1[0] - a[0]) * d1y - (p1[1] - a[1]) * d1x) / den
        if 0.0 <= t <= 1.0 and 0.0 <= u <= 1.0:
            return True
    return min(seg_dist(a, b, p1, p2), seg_dist(p1, p2, a, b)) < reach_m


def _rotate_loop(closed: list[tuple[float, float]], s0: float) -> list[tuple[float, float]]:
    """The closed polyline (first point = last) as waypoints starting at arc length ``s0``, for a
    ``loop`` walk (its closing leg returns to the start)."""
    s = 0.0
    legs = list(zip(closed, closed[1:]))
    for i, (a, b) in enumerate(legs):
        L = math.hypot(b[0] - a[0], b[1] - a[1])
        if s + L > s0 or i == len(legs) - 1:
            u = 0.0 if L <= 0.0 else min(1.0, max(0.0, (s0 - s) / L))
            p = (a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1]))
            rest = [q for q in closed[i + 1:-1]] + [q for q in closed[:i + 1]]
            pts = [p] + rest
            return [q for j, q in enumerate(pts) if j == 0 or math.hypot(q[0] - pts[j - 1][0], q[1] - pts[j - 1][1]) > 1e-9]
        s += L
    return closed[:-1]


def _mover_fits(m: Mover, room: Scenario, movers: list[Mover]) -> bool:
    """Clear of the robot's start (for its first seconds) and of the target at t = 0, and of the
    other movers at t = 0 (the room's obstacles and walls its walk keeps clear of by construction)."""
    (sx, sy, _), (tx, ty, _) = room.start, room.target
    rr = room.robot.robot_radius_m
    for k in range(int(_SPAWN_CLEAR_S / 0.05) + 1):
        x, y, _, _ = m.at(k * 0.05)
        if math.hypot(x - sx, y - sy) < m.radius + rr + _SPAWN_CLEAR_M:
            return False
    x0, y0, _, _ = m.at(0.0)
    if math.hypot(x0 - tx, y0 - ty) < m.radius + rr + 0.05:
        return False
    if any(math.hypot(x0 - o.at(0.0)[0], y0 - o.at(0.0)[1]) < m.radius + o.radius for o in movers):
        return False
    if not m.loop:
        # where it stands at the end of its walk: clear of the start and the target, of the others
        # standing, and the room still solvable with every standing person in it
        ex, ey = m.waypoints[-1]
        if min(math.hypot(ex - sx, ey - sy), math.hypot(ex - tx, ey - ty)) < m.radius + rr + _STAND_CLEAR_M:
            return False
        standing = [o for o in movers if not o.loop] + [m]
        ends = [o.waypoints[-1] for o in standing]
        if any(math.hypot(a[0] - b[0], a[1] - b[1]) < o1.radius + o2.radius + 0.05
               for i, (a, o1) in enumerate(zip(ends, standing)) for b, o2 in list(zip(ends, standing))[i + 1:]):
            return False
        world = World(room.world.obstacles + tuple(Obstacle(e[0], e[1], o.radius) for e, o in zip(ends, standing)),
                      room.world.walls)
        if not solvable(world, room.start[:2], room.target, rr):
            return False
    return True     # the walk itself keeps clear by construction (_WalkGrid.route)


def world(family: str, seed: int) -> Scenario:
    """The world of ``seed`` in ``family`` ('easy', 'hard', 'box', 'crowd' or 'crossing')."""
    if family == "crowd":
        return crowd_world(seed)
    if family == "hard":
        return hard_world(seed)
    if family == "box":
        return hard_world(seed, box=True)
    if family == "easy":
        return random_world(seed)
    if family == "crossing":
        return crossing_world(seed)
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

