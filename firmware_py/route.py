"""Dead-end escape by sub-targets: a coarse memory of where range hits fell, and a grid route through it.

The reactive law has no memory: in a pocket, or behind a cluster whose way round is long, the
dead-end rule (``trap_time_s``: reverse the direction) can shuttle between two pockets until the time
limit. With ``route`` on, the step keeps the cells of every range hit since the goal arrived
(``seen``, cell ``route_cell_m``; never forgotten, unlike tracks) and, at a dead end, searches a route
to the target on that memory: cells within ``route_inflate_m`` of a remembered hit are closed, cells
never seen are open (the free-space assumption of D*-style planners, so the route is optimistic and
revised at the next dead end with more memory). The robot is then given the route's farthest point
in straight sight (``route_lookahead_m`` at most) as a sub-target; the same attraction, avoidance,
selection and gain adaptation drive it there. Reaching it plans again; once the target itself is in
sight on the memory, the sub-target is dropped. A dead end that held the robot in place (a room's
corner) drives to the sub-target by attraction alone, turning on the spot first (``escape_turn``
in the step): the obstacles it faced would stay engaged otherwise.

A change of sub-target is a set-point switch like any other: it raises CONTROLLER_SWITCH and k1 is
adapted for it (eq. 12 then holds towards the new point).

Pure functions of their arguments; the search is bounded by ``route_max_cells`` (a larger memory
gives no route: the dead-end rule acts alone), so its cost is bounded: A* over at most that many
cells, only at a dead end or a reached sub-target.
"""

from __future__ import annotations

import heapq
import math
from typing import Iterable

Cell = tuple[int, int]

_SQRT2 = math.sqrt(2.0)
_STEPS = ((1, 0, 1.0), (-1, 0, 1.0), (0, 1, 1.0), (0, -1, 1.0),
          (1, 1, _SQRT2), (1, -1, _SQRT2), (-1, 1, _SQRT2), (-1, -1, _SQRT2))


def cell_of(x: float, y: float, cell_m: float) -> Cell:
    return (math.floor(x / cell_m), math.floor(y / cell_m))


def centre(c: Cell, cell_m: float) -> tuple[float, float]:
    return ((c[0] + 0.5) * cell_m, (c[1] + 0.5) * cell_m)


def remember(seen: frozenset[Cell], points: Iterable[tuple[float, float]], cell_m: float) -> frozenset[Cell]:
    """``seen`` with the cells of ``points`` added; the same object when none is new (the usual case)."""
    new = {cell_of(x, y, cell_m) for x, y in points}
    new -= seen
    return seen | new if new else seen


def _offsets(inflate_m: float, cell_m: float) -> tuple[Cell, ...]:
    """Cell offsets whose centre lies within ``inflate_m`` + half a cell's diagonal of a hit's cell."""
    n = int(math.ceil(inflate_m / cell_m))
    reach = inflate_m / cell_m + 0.5 * _SQRT2
    return tuple((i, j) for i in range(-n, n + 1) for j in range(-n, n + 1) if math.hypot(i, j) <= reach)


def closed_cells(seen: frozenset[Cell], inflate_m: float, cell_m: float) -> set[Cell]:
    """The cells a robot centre may not enter: within ``inflate_m`` of a remembered hit."""
    offs = _offsets(inflate_m, cell_m)
    return {(i + di, j + dj) for i, j in seen for di, dj in offs}


def _line_open(a: Cell, b: Cell, closed: set[Cell]) -> bool:
    """Every cell on the straight segment between the two cell centres is open (sampled at 1/4 cell)."""
    di, dj = b[0] - a[0], b[1] - a[1]
    n = max(1, int(math.ceil(4.0 * math.hypot(di, dj))))
    for s in range(n + 1):
        u = s / n
        if (math.floor(a[0] + 0.5 + u * di), math.floor(a[1] + 0.5 + u * dj)) in closed:
            return False
    return True


def _open_round_start(closed: set[Cell], seen: frozenset[Cell], start: tuple[float, float], radius_m: float,
                      cell_m: float) -> None:
    """Open the cells within ``radius_m`` of the robot that are at least as far from every remembered
    hit as the robot itself: it stands there (orbiting at R_cl it is nearer the hits than the
    inflation's reach), and it may back out the way clearance grows, but not on into a gap
    narrower than where it stopped (the whole disc also opened the cells of a closed gap in front of
    a robot wedged at its mouth; measured only together with the third search, see README)."""
    sx, sy = start
    reach = radius_m + 0.5 * _SQRT2 * cell_m
    near = [((i + 0.5) * cell_m, (j + 0.5) * cell_m) for i, j in seen]
    near = [(x, y) for x, y in near if abs(x - sx) <= 2.0 * reach and abs(y - sy) <= 2.0 * reach]
    if not near:
        d_robot = math.inf
    else:
        d_robot = min(math.hypot(x - sx, y - sy) for x, y in near)
    ci, cj = cell_of(sx, sy, cell_m)
    closed.discard((ci, cj))
    n = int(math.ceil(radius_m / cell_m))
    for di in range(-n, n + 1):
        for dj in range(-n, n + 1):
            c = (ci + di, cj + dj)
            if c not in closed or math.hypot(di, dj) * cell_m > radius_m:
                continue
            x, y = (c[0] + 0.5) * cell_m, (c[1] + 0.5) * cell_m
            if all(math.hypot(x - hx, y - hy) >= d_robot for hx, hy in near):
                closed.discard(c)


def plan(seen: frozenset[Cell], start: tuple[float, float], goal: tuple[float, float], cell_m: float,
         inflate_m: float, goal_open_m: float, margin_m: float = 1.0, max_cells: int = 40000
         ) -> tuple[list[Cell], set[Cell]] | None:
    """A* (8-connected, octile distance) from ``start`` to ``goal`` over the memory; None if no route.

    Everything within ``inflate_m`` of the robot is open (it stands there: orbiting at R_cl it is
    closer to the hits than the inflation's reach), and so is everything within ``goal_open_m`` of the goal (a target next to an
    obstacle is reached by the terminal phase, not by the route). The search is confined to the
    box around the memory, start and goal widened by ``margin_m``: outside it nothing is known, and
    going round the outside of everything seen is inside that box.
    """
    s, g = cell_of(*start, cell_m), cell_of(*goal, cell_m)
    xs = [c[0] for c in seen] + [s[0], g[0]]
    ys = [c[1] for c in seen] + [s[1], g[1]]
    m = int(math.ceil((margin_m + inflate_m) / cell_m))
    i0, i1, j0, j1 = min(xs) - m, max(xs) + m, min(ys) - m, max(ys) + m
    if (i1 - i0 + 1) * (j1 - j0 + 1) > max_cells:
        return None
    closed = closed_cells(seen, inflate_m, cell_m)
    _open_round_start(closed, seen, start, max(inflate_m, cell_m), cell_m)
    ci, cj = g
    n = int(math.ceil(goal_open_m / cell_m))
    for di in range(-n, n + 1):
        for dj in range(-n, n + 1):
            if math.hypot(di, dj) * cell_m <= goal_open_m:
                closed.discard((ci + di, cj + dj))

    def h(c: Cell) -> float:
        dx, dy = abs(c[0] - g[0]), abs(c[1] - g[1])
        return (dx + dy) + (_SQRT2 - 2.0) * min(dx, dy)

    came: dict[Cell, Cell] = {}
    cost = {s: 0.0}
    heap = [(h(s), 0.0, s)]
    done: set[Cell] = set()
    while heap:
        _, gc, c = heapq.heappop(heap)
        if c in done:
            continue
        if c == g:
            path = [c]
            while c in came:
                c = came[c]
                path.append(c)
            path.reverse()
            return path, closed
        done.add(c)
        ci, cj = c
        for di, dj, w in _STEPS:
            nb = (ci + di, cj + dj)
            if nb in closed or nb in done or not (i0 <= nb[0] <= i1 and j0 <= nb[1] <= j1):
                continue
            if di and dj and ((ci + di, cj) in closed or (ci, cj + dj) in closed):
                continue   # no corner cutting between two closed cells
            ng = gc + w
            if ng < cost.get(nb, math.inf):
                cost[nb] = ng
                came[nb] = c
                heapq.heappush(heap, (ng + h(nb), ng, nb))
    return None


def subtarget(path: list[Cell], closed: set[Cell], cell_m: float, lookahead_m: float,
              min_m: float = 0.0) -> tuple[tuple[float, float], bool]:
    """The farthest route cell within ``lookahead_m`` (path length) in straight sight of the start,
    but at least ``min_m`` along the route (a sub-target at the robot's feet would be reached at
    once, over and over); as a point, and whether it is the route's end (the target is in sight:
    no sub-target needed)."""
    best = 1
    length = 0.0
    first_far = len(path) - 1
    for n in range(1, len(path)):
        a, b = path[n - 1], path[n]
        length += math.hypot(b[0] - a[0], b[1] - a[1]) * cell_m
        if length >= min_m and first_far == len(path) - 1:
            first_far = n
        if length > lookahead_m:
            break
        if _line_open(path[0], b, closed):
            best = n
    best = min(max(best, first_far), len(path) - 1)
    return centre(path[best], cell_m), best == len(path) - 1
