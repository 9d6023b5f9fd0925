"""A campaign: its definition (family, seeds, grid points), its tasks, and running them on an engine."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping

from hil.campaign.executors import Executor, make_executor
from hil.campaign.points import Task, point_hash, run_task
from hil.campaign.stats import report


@dataclass(frozen=True)
class CampaignSpec:
    family: str
    first: int
    count: int
    points: tuple[Mapping[str, Any], ...]     #: the grid (one point without --sweep)
    axes: tuple[str, ...] = ()               #: the swept keys, in --sweep order

    def as_dict(self) -> dict[str, Any]:
        return {"family": self.family, "first": self.first, "count": self.count,
                "points": [dict(p) for p in self.points], "axes": list(self.axes)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "CampaignSpec":
        return cls(d["family"], d["first"], d["count"], tuple(d["points"]), tuple(d["axes"]))

    def tasks(self, done: set[tuple[str, int]] = frozenset()) -> list[Task]:  # type: ignore[assignment]
        out = []
        for p in self.points:
            h = point_hash(self.family, p)
            out.extend(Task(self.family, s, tuple(sorted(p.items()))) for s in range(self.first, self.first + self.count)
                       if (h, s) not in done)
        return out

    @property
    def total(self) -> int:
        return self.count * len(self.points)


def execute(tasks: Iterable[Task], executor: Executor, on_row: Callable[[dict[str, Any]], None]) -> None:
    """Run every task on the engine, handing each row over as it finishes (store it, count it)."""
    for row in executor.imap_unordered(run_task, tasks):
        on_row(row)


def point_report(spec: CampaignSpec, point: Mapping[str, Any], rows: list[dict[str, Any]]) -> dict[str, Any]:
    rows = sorted(rows, key=lambda r: r["seed"])
    ov = {k.partition(".")[2]: v for k, v in point.items() if k.startswith("controller.")}
    rep = report(rows, spec.first, len(rows), ov, float(point.get("rate", 100.0)), spec.family)
    rep["point"] = dict(point)
    return rep


def run_campaign(first: int = 0, count: int = 200, overrides: dict[str, Any] | None = None, rate_hz: float = 100.0,
                 jobs: int = 1, family: str = "easy", scheduler: str | None = None) -> dict[str, Any]:
    """One point's campaign, in memory (no store): the report of ``hil.campaign``'s statistics."""
    point = {"rate": rate_hz, **{f"controller.{k}": v for k, v in (overrides or {}).items()}}
    spec = CampaignSpec(family, first, count, (point,))
    rows: list[dict[str, Any]] = []
    with make_executor(jobs, scheduler) as ex:
        execute(spec.tasks(), ex, rows.append)
    return point_report(spec, point, rows)
