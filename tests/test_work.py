"""Bounded work per tick, in work units (``firmware_py.core.work``): the same on every machine, so
these bounds hold whatever the load (no clock here)."""

from __future__ import annotations

import dataclasses

import pytest

from firmware_py.core import route
from firmware_py.core.work import PARTS
from hil.loop import controller_params, run_closed_loop
from hil.worlds import load_source

ROUTE = PARTS.index("route")
#: a tick's total over every part, on the hard worlds below (the worst seen at 213ab32: 13,656 on
#: hard 10011 at 20 Hz, a plan's tick; 6,963 on hard 10009 at 100 Hz; over the 10,000-world
#: campaign at 20 Hz the worst was 19,732, seed 10067): a regression guard, not a goal
TOTAL_BOUND = 20_000


def _atomic(params) -> int:
    """The most one atomic step of a plan can spend past its budget: closing the cells round one hit
    (the widest inflation's offsets) or looking up the cells round the start."""
    c = params.controller
    widest = max(c.route_inflate_m, c.route_inflate_narrow_m)
    return len(route.RouteMemory(widest, c.route_cell_m).offsets) + 64


def _run(source: str, rate: float, **controller):
    sc = load_source(source)
    params = controller_params(sc)
    if controller:
        params = dataclasses.replace(params, controller=dataclasses.replace(params.controller, **controller))
    return params, run_closed_loop(sc, params, rate)


@pytest.mark.parametrize("source,rate", [("hard:10011", 20.0), ("hard:10009", 100.0)])
def test_every_tick_keeps_the_route_budget_and_a_bounded_total(source, rate):
    params, run = _run(source, rate)
    budget = max(1, int(params.controller.route_work_per_s / rate))
    works = [r.work for r in run.records if r.work]
    assert len(works) == len(run.records)
    assert max(w[ROUTE] for w in works) <= budget + _atomic(params)
    assert max(sum(w) for w in works) <= TOTAL_BOUND
    s = run.summary()["work_units"]
    assert s["max"] == max(sum(w) for w in works) and s["p99"] <= s["max"]


def test_a_plan_larger_than_its_budget_spans_ticks_and_a_tiny_budget_still_ends_the_run():
    """hard 10011 at 20 Hz reaches a dead end and plans. With a budget of 500 units a tick, that plan
    needs many ticks, none over budget + one atomic step; the run ends by its own time limit or
    outcome, never hangs, and the robot kept moving under what bounds it (no collision)."""
    # movers off: the static perception this world's dead end was found with (with motion perception
    # its hits are fitted differently and the robot gets through without one)
    params, run = _run("hard:10011", 20.0, route_work_per_s=10_000.0, movers=False)
    route_ticks = [r.work[ROUTE] for r in run.records if r.work and r.work[ROUTE] > 0]
    assert len(route_ticks) >= 10                      # the plan ran over many ticks
    assert max(route_ticks) <= 500 + _atomic(params)
    assert run.outcome in ("reached", "timeout")
