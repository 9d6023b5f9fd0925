"""Switch statistics from per-tick controller telemetry: shared by every harness and by the plant.

Works on any sequence of per-tick rows with the attributes ``tick, mode, V, k1, V_bs, events,
saturated, guarantee_void, active_obstacle``: the controller's own record (full precision) or the
frames seen on the bus (``BusRecord``, quantised), so a summary can be computed on either side.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

from can_db.codec import CtrlStatus, CtrlTelem

CONTROLLER_SWITCH, OBSTACLE_SWITCH, PHASE_SWITCH, RECOVERED = 1, 2, 4, 8
SWITCH_MASK = CONTROLLER_SWITCH | OBSTACLE_SWITCH | PHASE_SWITCH
SWITCH_KINDS = ((CONTROLLER_SWITCH, "controller"), (OBSTACLE_SWITCH, "obstacle"), (PHASE_SWITCH, "phase"))
MODE_NAMES = ("IDLE", "ATTRACTION", "AVOIDANCE_ATTRACTIVE", "AVOIDANCE_REPULSIVE", "GOAL_REACHED", "SAFE_STOP", "EVADE")


@dataclass(frozen=True)
class BusRecord:
    """One tick as CTRL_STATUS + CTRL_TELEM report it (V = theta_tilde^2 / 2)."""

    tick: int
    mode: str
    V: float
    k1: float
    V_bs: float
    events: int
    saturated: bool
    guarantee_void: bool
    active_obstacle: int

    @classmethod
    def from_frames(cls, tick: int, status: CtrlStatus, telem: CtrlTelem) -> "BusRecord":
        mode = MODE_NAMES[status.mode] if 0 <= status.mode < len(MODE_NAMES) else str(status.mode)
        return cls(tick, mode, 0.5 * telem.theta_tilde ** 2, telem.k1, telem.V_bs, status.events,
                   bool(status.saturated), bool(status.guarantee_void),
                   -1 if status.active_obstacle == 255 else status.active_obstacle)


def switch_table(telemetry: Sequence[Any], V_min: float, period_s: float) -> list[dict[str, Any]]:
    """Per switch: when, what kind, V(t_bs), V(t_s), k1, time to get back under max(V_bs, V_min), saturation.

    Recovery is measured from the V trace itself, not from the controller's RECOVERED flag; a switch
    not recovered before the next switch or the end of the run has ``recovered_in_s = None``, and
    ``superseded = True`` when it was the next switch that came first (that switch inherits the
    pending target, see firmware_py.core.step).
    """
    idx = [i for i, t in enumerate(telemetry) if int(t.events) & SWITCH_MASK]
    out = []
    for n, i in enumerate(idx):
        t = telemetry[i]
        end = idx[n + 1] if n + 1 < len(idx) else len(telemetry)
        target = max(t.V_bs, V_min)
        rec = None
        sat = False
        moved: bool | None = getattr(t, "setpoint_moved", None)   # None: the bus records do not carry it
        for j in range(i, end):
            sat = sat or telemetry[j].saturated
            if moved is not None:
                moved = moved or telemetry[j].setpoint_moved
            if telemetry[j].V <= target:
                rec = j
                break
        out.append({
            "t_s": round(t.tick * period_s, 6),
            "kind": "+".join(name for flag, name in SWITCH_KINDS if int(t.events) & flag),
            "to_mode": t.mode if isinstance(t.mode, str) else t.mode.name,
            "obstacle": t.active_obstacle,
            "V_bs": t.V_bs,
            "V_s": t.V,
            "k1": t.k1,
            "recovered_in_s": round((rec - i) * period_s, 6) if rec is not None else None,
            "saturated": sat,
            "superseded": rec is None and n + 1 < len(idx),
            "setpoint_moved": moved,
            # eq. 12 is not what the robot experienced: cut by saturation, infeasible, its set-point
            # moved, or superseded before it recovered (never measured)
            "guarantee_void": bool(telemetry[rec if rec is not None else end - 1].guarantee_void or sat or moved
                                   or (rec is None and n + 1 < len(idx))),
        })
    return out


