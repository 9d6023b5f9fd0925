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

**Bounded work per tick.** A plan is a ``RouteJob`` that the step advances by at most its budget
of work units each tick (``route_work_per_s`` x T; one unit: a cell closed round a hit, a search
neighbour tried, a cell tested for the start's opening) and that continues next tick where it
stopped: an anytime search instead of one that takes as long as the room makes it (8,600
expansions, tens of ms, in one hard world's tick before). Its atomic steps are small (one hit's
cells, one expansion), so every tick makes progress whatever the budget, and the result after a
given number of units is the same however the ticks divided them (the job's progress is part of
the state: ``resume`` rebuilds the job's search when a state is stepped again from an older copy).
The closed cells are derived from the memory once per memory (``RouteMemory``), grown by the cells
new since, not rebuilt for every plan. While a plan is running the robot keeps doing what it did,
under the speed caps that bound it at every tick.

Pure functions of their arguments; the search is bounded by ``route_max_cells`` (a larger memory
gives no route: the dead-end rule acts alone).
"""

from __future__ import annotations

try:
    import cython
except ImportError:  # without Cython: its pure-Python mode's names, doing nothing
    from firmware_py.core import _cython as cython  # type: ignore[no-redef]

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


def forget(seen: frozenset[Cell], points: Iterable[tuple[float, float]], cell_m: float) -> frozenset[Cell]:
    """``seen`` without the cells of ``points`` (hits free space refuted); the same object when none was in it."""
    gone = {cell_of(x, y, cell_m) for x, y in points} & seen
    return seen - gone if gone else seen


def _offsets(inflate_m: float, cell_m: float) -> tuple[Cell, ...]:
    """Cell offsets whose centre lies within ``inflate_m`` + half a cell's diagonal of a hit's cell."""
    n = int(math.ceil(inflate_m / cell_m))
    reach = inflate_m / cell_m + 0.5 * _SQRT2
    return tuple((i, j) for i in range(-n, n + 1) for j in range(-n, n + 1) if math.hypot(i, j) <= reach)


def closed_cells(seen: frozenset[Cell], inflate_m: float, cell_m: float) -> set[Cell]:
    """The cells a robot centre may not enter: within ``inflate_m`` of a remembered hit."""
    offs = _offsets(inflate_m, cell_m)
    return {(i + di, j + dj) for i, j in seen for di, dj in offs}


class RouteMemory:
    """The closed cells of one inflation for the hits in ``seen``, and the box round them: data
    derived from the memory, grown by the cells new since the last plan (``grow``) instead of
    rebuilt for each. Valid for ``seen`` only (``memory_for``)."""

    def __init__(self, inflate_m: float, cell_m: float):
        self.inflate_m, self.cell_m = inflate_m, cell_m
        self.offsets = _offsets(inflate_m, cell_m)
        self.seen: frozenset[Cell] = frozenset()
        self.closed: set[Cell] = set()
        self.box: tuple[int, int, int, int] | None = None   #: (i0, i1, j0, j1) of the seen cells
        self._todo: list[Cell] = []

    def start_growing(self, seen: frozenset[Cell]) -> None:
        """Queue the cells of ``seen`` not yet closed round (in a fixed order: the result is exact)."""
        self._todo = sorted(seen - self.seen) + self._todo
        self.seen = seen

    def grow(self, budget: int) -> int:
        """Close round queued cells until ``budget`` units are spent (at least one cell); the units spent."""
        spent, todo, closed, offs = 0, self._todo, self.closed, self.offsets
        n_off = len(offs)
        while todo and (spent < budget or spent == 0):
            i, j = todo.pop()
            for di, dj in offs:
                closed.add((i + di, j + dj))
            spent += n_off
            b = self.box
            self.box = (i, i, j, j) if b is None else (min(b[0], i), max(b[1], i), min(b[2], j), max(b[3], j))
        return spent

    @property
    def ready(self) -> bool:
        return not self._todo


def memory_for(cache: tuple[RouteMemory, ...] | None, seen: frozenset[Cell], inflations: tuple[float, ...],
               cell_m: float) -> tuple[RouteMemory, ...]:
    """The route memories (one per inflation) for ``seen``: ``cache`` when it belongs to this memory or
    to an older one of the same goal (then it is grown), new ones otherwise."""
    if cache is not None and [m.inflate_m for m in cache] == list(inflations) and cache[0].cell_m == cell_m \
            and cache[0].seen <= seen:
        for m in cache:
            if m.seen is not seen:
                m.start_growing(seen)
        return cache
    mems = tuple(RouteMemory(inf, cell_m) for inf in inflations)
    for m in mems:
        m.start_growing(seen)
    return mems


class _Blocked:
    """The cells a route may not use: closed round a hit and not opened round the start or the goal."""

    __slots__ = ("closed", "opened")

    def __init__(self, closed: set[Cell], opened: set[Cell]):
        self.closed, self.opened = closed, opened

    def __contains__(self, c: object) -> bool:
        return c in self.closed and c not in self.opened


def _line_open(a: Cell, b: Cell, closed) -> bool:
    """Every cell on the straight segment between the two cell centres is open (sampled at 1/4 cell)."""
    di, dj = b[0] - a[0], b[1] - a[1]
    n = max(1, int(math.ceil(4.0 * math.hypot(di, dj))))
    for s in range(n + 1):
        u = s / n
        if (math.floor(a[0] + 0.5 + u * di), math.floor(a[1] + 0.5 + u * dj)) in closed:
            return False
    return True


def _start_disc(closed, seen: frozenset[Cell], start: tuple[float, float], radius_m: float,
                cell_m: float) -> tuple[list[Cell], list[tuple[float, float]], float]:
    """The closed cells within ``radius_m`` of the robot that may be opened (the candidates), the hits
    near it, and the robot's distance to the nearest of them (see ``_open_round_start``)."""
    sx, sy = start
    reach = radius_m + 0.5 * _SQRT2 * cell_m
    # the remembered cells whose centre is within 2 reach (box) of the robot: looked up cell by
    # cell round it (bounded, whatever the memory's size), not found by a pass over the memory
    lo_i, hi_i = math.floor((sx - 2.0 * reach) / cell_m - 0.5), math.ceil((sx + 2.0 * reach) / cell_m - 0.5)
    lo_j, hi_j = math.floor((sy - 2.0 * reach) / cell_m - 0.5), math.ceil((sy + 2.0 * reach) / cell_m - 0.5)
    near = [((i + 0.5) * cell_m, (j + 0.5) * cell_m) for i in range(lo_i, hi_i + 1) for j in range(lo_j, hi_j + 1)
            if (i, j) in seen]
    near = [(x, y) for x, y in near if abs(x - sx) <= 2.0 * reach and abs(y - sy) <= 2.0 * reach]
    d_robot = min((math.hypot(x - sx, y - sy) for x, y in near), default=math.inf)
    ci, cj = cell_of(sx, sy, cell_m)
    n = int(math.ceil(radius_m / cell_m))
    cand = [(ci + di, cj + dj) for di in range(-n, n + 1) for dj in range(-n, n + 1)
            if (ci + di, cj + dj) in closed and math.hypot(di, dj) * cell_m <= radius_m]
    return cand, near, d_robot


def _may_open(c: Cell, near: list[tuple[float, float]], d_robot: float, cell_m: float) -> bool:
    x, y = (c[0] + 0.5) * cell_m, (c[1] + 0.5) * cell_m
    return all(math.hypot(x - hx, y - hy) >= d_robot for hx, hy in near)


def _open_round_start(closed: set[Cell], seen: frozenset[Cell], start: tuple[float, float], radius_m: float,
                      cell_m: float) -> None:
    """Open the cells within ``radius_m`` of the robot that are at least as far from every remembered
    hit as the robot itself: it stands there (orbiting at R_cl it is nearer the hits than the
    inflation's reach), and it may back out the way clearance grows, but not on into a gap
    narrower than where it stopped (the whole disc also opened the cells of a closed gap in front of
    a robot wedged at its mouth; measured only together with the third search, see docs/hard_worlds.md)."""
    closed.discard(cell_of(*start, cell_m))
    cand, near, d_robot = _start_disc(closed, seen, start, radius_m, cell_m)
    for c in cand:
        if _may_open(c, near, d_robot, cell_m):
            closed.discard(c)


def _h(c: Cell, g: Cell) -> float:
    dx, dy = abs(c[0] - g[0]), abs(c[1] - g[1])
    return (dx + dy) + (_SQRT2 - 2.0) * min(dx, dy)


class RouteJob:
    """One plan: the searches with each inflation in turn (the first that finds a route wins), worked
    off a budget at a time (``advance``). ``result`` once ``done``: (path, blocked) or None.

    ``units`` counts the search's own work. The closed cells it searches on are the memory's
    (``memory_to_grow``: grown by the caller, from the same budget, before the try that needs them),
    so the search after a given number of units is the same whatever state the memory cache was in."""

    def __init__(self, seen: frozenset[Cell], start: tuple[float, float], goal: tuple[float, float], cell_m: float,
                 inflations: tuple[float, ...], goal_open: tuple[float, ...], margin_m: float = 1.0,
                 max_cells: int = 40000, memory: tuple[RouteMemory, ...] | None = None):
        self.seen, self.start, self.goal, self.cell_m = seen, start, goal, cell_m
        self.inflations, self.goal_open, self.margin_m, self.max_cells = inflations, goal_open, margin_m, max_cells
        self.memory = memory_for(memory, seen, inflations, cell_m)
        self.units = 0           #: work units spent so far (the progress the state records)
        self.done = False
        self.result: tuple[list[Cell], _Blocked] | None = None
        self._try = 0
        self._phase = "box"
        self._init = (seen, start, goal, cell_m, inflations, goal_open, margin_m, max_cells)

    def memory_to_grow(self) -> RouteMemory | None:
        """The memory the current try needs and that is not ready yet (grow it before ``advance``)."""
        if self.done:
            return None
        m = self.memory[self._try]
        return None if m.ready else m

    # -- the phases of one try ----------------------------------------------------------------
    def _begin_try(self) -> None:
        mem = self.memory[self._try]
        s, g = cell_of(*self.start, self.cell_m), cell_of(*self.goal, self.cell_m)
        inflate = self.inflations[self._try]
        m = int(math.ceil((self.margin_m + inflate) / self.cell_m))
        b = mem.box or (s[0], s[0], s[1], s[1])
        i0, i1 = min(b[0], s[0], g[0]) - m, max(b[1], s[0], g[0]) + m
        j0, j1 = min(b[2], s[1], g[1]) - m, max(b[3], s[1], g[1]) + m
        self._s, self._g, self._bounds = s, g, (i0, i1, j0, j1)
        if (i1 - i0 + 1) * (j1 - j0 + 1) > self.max_cells:
            self._next_try()
            return
        opened = {s}
        ci, cj = g
        n = int(math.ceil(self.goal_open[self._try] / self.cell_m))
        for di in range(-n, n + 1):
            for dj in range(-n, n + 1):
                if math.hypot(di, dj) * self.cell_m <= self.goal_open[self._try]:
                    opened.add((ci + di, cj + dj))
        self._opened = opened
        radius = max(inflate, self.cell_m)
        self._cand, self._near, self._d_robot = _start_disc(mem.closed, self.seen, self.start, radius, self.cell_m)
        self._cand.reverse()      # popped from the end: nearest-first order does not matter, a fixed one does
        self.units += 1 + len(self._near)     # the cells looked up round the start
        self._phase = "open"

    def _next_try(self) -> None:
        self._try += 1
        if self._try >= len(self.inflations):
            self.done, self.result = True, None
            return
        self._phase = "box"

    def _begin_search(self) -> None:
        s = self._s
        self._blocked = _Blocked(self.memory[self._try].closed, self._opened)
        self._came: dict[Cell, Cell] = {}
        self._cost = {s: 0.0}
        self._heap = [(_h(s, self._g), 0.0, s)]
        self._done: set[Cell] = set()
        self._phase = "search"

    # -- the work -----------------------------------------------------------------------------
    def advance(self, budget: int) -> int:
        """Work until ``budget`` units are spent (at least one atomic step) or the plan is done."""
        spent0 = self.units
        while not self.done and (self.units - spent0 < budget or self.units == spent0):
            if self._phase == "box":
                if self.memory_to_grow() is not None:
                    break                  # the caller grows the memory first
                self._begin_try()
            elif self._phase == "open":
                if not self._cand:
                    self._begin_search()
                    continue
                c = self._cand.pop()
                if _may_open(c, self._near, self._d_robot, self.cell_m):
                    self._opened.add(c)
                self.units += 1 + len(self._near)
            else:
                self.units += self._expand()
        return self.units - spent0

    def _expand(self) -> int:
        """One A* expansion (8-connected, octile distance, no corner cutting, inside the box)."""
        heap = self._heap
        if not heap:
            self._next_try()
            return 1
        _, gc, c = heapq.heappop(heap)
        done = self._done
        if c in done:
            return 1
        g = self._g
        if c == g:
            came = self._came
            path = [c]
            while c in came:
                c = came[c]
                path.append(c)
            path.reverse()
            self.done, self.result = True, (path, self._blocked)
            return 1
        done.add(c)
        blocked, cost, came = self._blocked, self._cost, self._came
        i0, i1, j0, j1 = self._bounds
        ci, cj = c
        for di, dj, w in _STEPS:
            nb = (ci + di, cj + dj)
            if nb in blocked or nb in done or not (i0 <= nb[0] <= i1 and j0 <= nb[1] <= j1):
                continue
            if di and dj and ((ci + di, cj) in blocked or (ci, cj + dj) in blocked):
                continue   # no corner cutting between two closed cells
            ng = gc + w
            if ng < cost.get(nb, math.inf):
                cost[nb] = ng
                came[nb] = c
                heapq.heappush(heap, (ng + _h(nb, g), ng, nb))
        return 8

    def run(self, units: int | None = None) -> None:
        """Work (growing the memory as needed) until ``units`` of search are spent, or to the end."""
        while not self.done and (units is None or self.units < units):
            m = self.memory_to_grow()
            if m is not None:
                m.grow(1 << 30)
                continue
            self.advance((1 << 30) if units is None else units - self.units)


def resume(job: RouteJob | None, units: int) -> RouteJob | None:
    """The job as the state that recorded ``units`` of progress left it: that same object, or, for a
    state stepped again from an older copy, a fresh one worked to that point (the same units give
    the same search)."""
    if job is None or job.units == units:
        return job
    fresh = RouteJob(*job._init)
    fresh.run(units)
    return fresh


def plan(seen: frozenset[Cell], start: tuple[float, float], goal: tuple[float, float], cell_m: float,
         inflate_m: float, goal_open_m: float, margin_m: float = 1.0, max_cells: int = 40000):
    """One search to completion (no budget): (path, blocked cells) or None. For tools and tests; the
    step works a ``RouteJob`` off its budget instead.

    Everything within ``inflate_m`` of the robot that is at least as far from the hits as the robot
    is open (it stands there: orbiting at R_cl it is closer to the hits than the inflation's reach),
    and so is everything within ``goal_open_m`` of the goal (a target next to an obstacle is reached
    by the terminal phase, not by the route). The search is confined to the box around the memory,
    start and goal widened by ``margin_m``: outside it nothing is known, and going round the outside
    of everything seen is inside that box.
    """
    job = RouteJob(seen, start, goal, cell_m, (inflate_m,), (goal_open_m,), margin_m, max_cells)
    job.run()
    return job.result


def subtarget(path: list[Cell], closed, cell_m: float, lookahead_m: float,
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


#: what a plan under way is for (``RouteState.plan_for``)
PLAN_NONE, PLAN_DEAD_END, PLAN_NEXT = 0, 1, 2


@cython.dataclasses.dataclass(frozen=True)
@cython.cclass
class RouteState:
    """The route's part of the controller's state (``ControllerState.route``): what the hits showed,
    the sub-target, the plan under way and what earlier plans left unreached. A goal's: a new goal
    starts it afresh."""

    #: the cells of every range hit so far (``remember``/``forget``)
    seen: frozenset = frozenset()
    aim: tuple[float, float] | None = None   #: the sub-target being driven to (None: the target itself)
    #: the plan under way (a ``RouteJob``, worked off ``route_work_per_s`` x T a tick), what it is for
    #: (``PLAN_DEAD_END`` / ``PLAN_NEXT``), whether that dead end held the robot, and the units of
    #: search done (the job's progress as this state knows it: see ``resume``)
    plan: RouteJob | None = cython.dataclasses.field(default=None, compare=False, hash=False)
    plan_for: int = 0
    plan_held: bool = False
    plan_units: int = 0
    #: the closed cells derived from ``seen`` (``RouteMemory`` per inflation): a cache, not state
    memory: tuple | None = cython.dataclasses.field(default=None, compare=False, hash=False, repr=False)
    #: the sub-targets a dead end found unreached (the newest ``TRIED_MAX`` of the step), see ``route_tried_m``
    tried: tuple[tuple[float, float], ...] = ()
    #: after a dead end that held the robot (``escape_turn``): attraction to ``aim`` alone until it
    #: is reached (on the spot while |theta_tilde| > escape_align_rad)
    escape: bool = False
