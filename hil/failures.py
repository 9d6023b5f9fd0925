"""What kept a run from its target, from its trace alone: stall, loop, oscillation or wander.

A campaign's timeouts are of few kinds (issue 31), and a fix for one is measured by its count, so
each run is classed from the ground truth of its trace (the plant's pose per tick) and the
controller's record (its mode and the supervisor's decision), never from the controller's belief:

- **stall**: the robot stays within ``STILL_RADIUS_M`` of one place for more than ``STALL_S``
  with a goal and no cause: not yielding to a mover (supervisor not GO, with a real mover within
  ``YIELD_CAUSE_M``: yielding to a phantom in a room without people is no cause) and not in
  SAFE_STOP (a fault stops it for a reason it reports). Counted for every run, reached or not (``still_unexplained_s``
  is the longest such time): a robot held still by a phantom and freed later is still a defect.
- **loop**: the robot comes back, ``RETURN_AFTER_S`` or more later, within ``RETURN_RADIUS_M`` of
  where it was after going ``RETURN_AWAY_M`` away, at least ``RETURNS`` times, and the path between
  encloses area (round and round a box: the enclosed area over the squared path length, which is
  1/(4 pi) = 0.08 for a circle and 0 for a path that retraces itself, above ``LOOP_AREA_RATIO``).
- **oscillation**: such returns along a path that retraces itself (back and forth between two dead ends).
- **wander**: none of these: a timeout spent moving among the obstacles without coming back.

Bounded work: the trace is sampled every ``SAMPLE_S`` (a 120 s run: 240 samples, the returns
test O(n^2) over them).
"""

from __future__ import annotations

import math
from typing import Any, Sequence

STILL_RADIUS_M = 0.05     #: a robot within this of one place is still
STALL_S = 5.0             #: still this long with a goal and no cause: a stall (issue 31's goal)
SAMPLE_S = 0.5            #: the returns test's sampling of the trace
RETURN_AFTER_S = 15.0     #: a return is to where the robot was at least this long before
RETURN_RADIUS_M = 0.3     #: within this of that place
RETURN_AWAY_M = 1.0       #: having gone at least this far from it in between
RETURN_GAP_S = 10.0       #: returns closer in time than this are one
RETURNS = 2               #: this many returns make a loop or an oscillation
LOOP_AREA_RATIO = 0.02    #: enclosed area / path length^2 above this: a loop (encloses), else retracing

CLASSES = ("stall", "loop", "oscillation", "wander")
#: yielding explains a still tick only with a real mover's centre this near the robot's (m): the
#: beams' 2 m reach, both radii and what a person walks before the supervisor lets go
YIELD_CAUSE_M = 3.0


def still_unexplained_s(t: Sequence[float], x: Sequence[float], y: Sequence[float],
                        explained: Sequence[bool]) -> float:
    """The longest time the robot stayed within STILL_RADIUS_M of one place (an anchor: the first pose
    of the stretch) while nothing explains it (``explained[i]``: yielding, SAFE_STOP, goal reached);
    an explained tick ends the stretch."""
    best, i = 0.0, None
    for j in range(len(t)):
        if explained[j]:
            i = None
            continue
        if i is None or math.hypot(x[j] - x[i], y[j] - y[i]) > STILL_RADIUS_M:
            i = j
            continue
        best = max(best, t[j] - t[i])
    return best


def _area_ratio(px: list[float], py: list[float]) -> float:
    """|enclosed area| / path length^2 of the closed polygon through the points (shoelace)."""
    a = 0.0
    length = 0.0
    n = len(px)
    for k in range(n):
        m = (k + 1) % n
        a += px[k] * py[m] - px[m] * py[k]
        if k + 1 < n:
            length += math.hypot(px[k + 1] - px[k], py[k + 1] - py[k])
    return abs(0.5 * a) / (length * length) if length > 0 else 0.0


def returns(t: Sequence[float], x: Sequence[float], y: Sequence[float]) -> list[tuple[float, float, float]]:
    """The returns (t_from, t_back, area ratio of the path between) on the trace sampled every SAMPLE_S."""
    idx, next_t = [], -math.inf
    for i, ti in enumerate(t):
        if ti >= next_t:
            idx.append(i)
            next_t = ti + SAMPLE_S
    st = [t[i] for i in idx]
    sx = [x[i] for i in idx]
    sy = [y[i] for i in idx]
    n = len(st)
    # the first sample at least RETURN_AWAY_M from each sample (n: never): O(n^2) at most
    first_away = [n] * n
    for i in range(n):
        for k in range(i + 1, n):
            if math.hypot(sx[k] - sx[i], sy[k] - sy[i]) >= RETURN_AWAY_M:
                first_away[i] = k
                break
    out: list[tuple[float, float, float]] = []
    last_back = -math.inf
    for j in range(n):
        if st[j] - last_back < RETURN_GAP_S:
            continue
        for i in range(j):
            if st[j] - st[i] < RETURN_AFTER_S:
                break
            if first_away[i] >= j or math.hypot(sx[j] - sx[i], sy[j] - sy[i]) > RETURN_RADIUS_M:
                continue
            out.append((st[i], st[j], _area_ratio(sx[i:j + 1], sy[i:j + 1])))
            last_back = st[j]
            break
    return out


def _mover_near(row: tuple) -> bool:
    """A real mover within YIELD_CAUSE_M of the robot (the trace row's true poses: the robot's at
    1-2, the movers' (x, y) pairs after the controller's 17 columns)."""
    x, y = row[1], row[2]
    m = row[17:]
    return any(math.hypot(m[i] - x, m[i + 1] - y) <= YIELD_CAUSE_M for i in range(0, len(m) - 1, 2))


def classify(rows: Sequence[tuple], outcome: str, supervisor: Sequence[int] | None = None) -> dict[str, Any]:
    """The run's progress figures and, unless it reached its target or collided, its failure class.
    ``rows``: trace rows (t, x, y, theta, mode name, ...) of ``hil.loop.trace_row``; ``supervisor``:
    the supervisor's decision per row (0 GO), when known."""
    t = [r[0] for r in rows]
    x = [r[1] for r in rows]
    y = [r[2] for r in rows]
    sup = supervisor if supervisor is not None else [0] * len(rows)
    explained = [r[4] in ("SAFE_STOP", "GOAL_REACHED", "IDLE") or (s != 0 and _mover_near(r))
                 for r, s in zip(rows, sup)]
    still = still_unexplained_s(t, x, y, explained)
    rets = returns(t, x, y) if outcome == "timeout" else []
    loops = sum(1 for r in rets if r[2] > LOOP_AREA_RATIO)
    failure = None
    if outcome == "timeout":
        if still > STALL_S:
            failure = "stall"
        elif len(rets) >= RETURNS:
            failure = "loop" if loops * 2 >= len(rets) else "oscillation"
        else:
            failure = "wander"
    return {"failure": failure, "still_unexplained_s": round(still, 3), "returns": len(rets),
            "returns_enclosing": loops}


def liveness(records, period_s: float) -> dict[str, Any]:
    """The controller's own liveness report over a run (its records' ``still_s`` and ``hold``, the
    step's view: firmware_py.core.telemetry.Hold): the stalls it counted (still >= STALL_S with a
    goal, no tick of the episode yielding or in SAFE_STOP; the node's ``stalls`` counts the same),
    the longest, and the time spent still for 1 s or more by the cause it gave. The trace's
    ``still_unexplained_s`` is the ground truth; this says why."""
    from firmware_py.core.telemetry import Hold
    held: dict[str, float] = {}
    stalls, longest, excused, counted = 0, 0.0, False, False
    for r in records:
        if r.still_s == 0.0:
            excused = counted = False
        if r.hold == Hold.YIELD or r.hold == Hold.FAULT:
            excused = True
        if r.still_s >= STALL_S and not excused:
            if not counted:
                stalls, counted = stalls + 1, True
            longest = max(longest, r.still_s)
        if r.still_s >= 1.0 and r.hold:
            name = Hold(r.hold).name.lower()
            held[name] = held.get(name, 0.0) + period_s
    return {"stalls": stalls, "longest_stall_s": round(longest, 6),
            "held_s": {k: round(v, 6) for k, v in sorted(held.items())}}

