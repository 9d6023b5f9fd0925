"""Work units: what one control step did, counted by part, the same on every machine.

A tick's wall time depends on the machine and on what else runs; its work does not. One unit is
one elementary test of the kind that grows with the room: a point against the robot (speed caps),
a hit against a track (association), a point through a fit iteration, a pair of obstacles, a
neighbour tried by the route search, a cell closed round a remembered hit. Tests bound it, campaigns
report its worst and p99 per world (``summary.json`` -> ``work_units``), so a world whose tick would
not fit its period shows on any machine without a clock.
"""

from __future__ import annotations

#: the parts, in the order of ``Work.parts()``
PARTS = ("perception", "near", "caps", "obstacles", "route")


class Work:
    """A step's counters (created by the step, one per call: the step stays a pure function)."""

    __slots__ = PARTS

    def __init__(self) -> None:
        self.perception = 0   #: hits against tracks, points through fits, track pairs merged
        self.near = 0         #: points gathered as the speed cap's evidence
        self.caps = 0         #: points (and continuations) tested by the speed caps and the stall turn
        self.obstacles = 0    #: obstacle pairs (margins, groups) and candidates of the selection
        self.route = 0        #: the route search: cells closed, neighbours tried, cells opened

    def parts(self) -> tuple[int, int, int, int, int]:
        return (self.perception, self.near, self.caps, self.obstacles, self.route)
