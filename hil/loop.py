"""The in-process closed loop: controller node + plant node at a fixed period, no bus.

Per tick k (t = k T): the plant is sampled (encoders, ranges) as frames, the controller steps on
those samples, its command frame is applied to the plant for the next period. The run ends at
GOAL_REACHED, at the first collision, or at the time limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from threading import Event
from typing import Any, Callable, Mapping

from firmware_py import Params
from firmware_py.core.avoidance.shapes import from_segment
from firmware_py.core.geometry import Circle, Pose
from firmware_py.node import ControllerNode, Record
from firmware_py.params import RobotGeometry, params_from_tables
from firmware_py.core.work import PARTS as WORK_PARTS
from firmware_py.core.step import Target
from firmware_py.core.telemetry import Mode
from can_db.bases import build_database
from can_db.codec import Codec
from can_db.secoc import make_authenticator
from can_db.report import switch_table
from plant_sim import Scenario
from plant_sim.node import PlantNode
from plant_sim.scenario import default_time_limit_s

TRACE_COLUMNS = ("t_s", "x_m", "y_m", "theta_rad", "mode", "V", "k1", "v_m_s", "omega_rad_s",
                 "w_left_rad_s", "w_right_rad_s", "theta_tilde", "active", "events", "saturated",
                 "x_odom_m", "y_odom_m")



def controller_params(scenario: Scenario, controller_overrides: Mapping[str, Any] | None = None,
                      base: Params | None = None) -> Params:
    """The controller's parameters for a scenario: its [robot] geometry, its [controller] table, then overrides.

    The [robot] table describes the base; the controller takes the keys it has a belief about.
    """
    geo_keys = {f for f in RobotGeometry.__dataclass_fields__}
    robot = {k: v for k, v in scenario.robot_table.items() if k in geo_keys}
    ctl = dict(scenario.controller_table)
    ctl.update(controller_overrides or {})
    return params_from_tables(robot, ctl, base, where=f"{scenario.name}", base_table=scenario.base_table)


def default_time_limit(scenario: Scenario, params: Params) -> float:
    return default_time_limit_s(scenario, params.controller.v_max_m_s)


@dataclass
class Run:
    scenario: Scenario
    params: Params
    rate_hz: float
    outcome: str = "timeout"
    time_s: float = 0.0
    min_clearance_m: float = math.inf
    path_length_m: float = 0.0
    rows: list[tuple] = field(default_factory=list)
    records: list[Record] = field(default_factory=list)
    #: with a fault layer: its summary, the ticks whose inputs came from a tainted frame, and the
    #: time from the first fault's onset to the first period the base's wheels got a zero command
    faults: dict[str, Any] | None = None
    acted_on_bad_ticks: int = 0
    base_obeyed_bad_ticks: int = 0   #: periods the base's wheels followed a tainted command
    zero_after_onset_s: float | None = None
    #: what the robot touched (``plant_sim.physics.Contact.as_dict``), or None
    collision: dict[str, Any] | None = None
    #: each mover's speed and the closest it came to the robot (``mover_gaps``)
    mover_gaps: list[dict[str, Any]] = field(default_factory=list)
    interrupted: str = ""   #: the signal that stopped the run early (SIGTERM, SIGINT), or empty

    @property
    def telemetry(self) -> list[Record]:
        return self.records

    def switches(self) -> list[dict[str, Any]]:
        return switch_table(self.records, self.params.controller.V_min, 1.0 / self.rate_hz)

    def summary(self) -> dict[str, Any]:
        return make_summary(self.scenario, self.params, self.rate_hz, self.outcome, self.time_s, self.min_clearance_m,
                            self.path_length_m, self.rows, self.switches(), self.records, self.collision,
                            self.mover_gaps)


def work_summary(records: list[Record]) -> dict[str, Any] | None:
    """The steps' work units (``firmware_py.core.work``) over a run: p50, p99 and the worst tick of the
    total, and each part's worst. The same on every machine: a world whose tick would not fit its
    period shows here without a clock."""
    rows = [(sum(r.work), r.tick, r.work) for r in records if r.work]
    if not rows:
        return None
    totals = sorted(t for t, _, _ in rows)
    worst = max(rows)
    return {"p50": totals[len(totals) // 2], "p99": totals[min(len(totals) - 1, int(0.99 * len(totals)))],
            "max": worst[0], "max_tick": worst[1],
            "max_by_part": {p: max(w[i] for _, _, w in rows) for i, p in enumerate(WORK_PARTS)},
            "at_max_by_part": dict(zip(WORK_PARTS, worst[2]))}


#: cornered ticks this far apart (s) are one episode (the supervisor may let go between them)
CORNERED_EPISODE_GAP_S = 0.5


def mover_summary(records: list[Record], period_s: float) -> dict[str, Any] | None:
    """What the supervisor did for movers over a run (None when the perception never followed one):
    the time it held the robot (yield, evade, cornered) and the times it was cornered (stopped with
    no way out: a contact that comes then finds the robot at rest)."""
    from firmware_py.core import supervisor as sv
    if not any(r.n_movers for r in records):
        return None
    held = {name: 0 for name in sv.NAMES[1:]}
    cornered_events = 0
    last_cornered = -math.inf
    for r in records:
        if r.supervisor != sv.GO:
            held[sv.NAMES[r.supervisor]] += 1
        if r.supervisor == sv.CORNERED:
            if (r.tick - last_cornered) * period_s > CORNERED_EPISODE_GAP_S:
                cornered_events += 1        # a new episode: not cornered for a while before it
            last_cornered = r.tick
    return {"followed_max": max(r.n_movers for r in records),
            "ticks_followed": sum(1 for r in records if r.n_movers),
            **{f"{k}_s": round(v * period_s, 6) for k, v in held.items()},
            "held_s": round(sum(held.values()) * period_s, 6),
            "cornered_events": cornered_events}


def make_summary(scenario: Scenario, params: Params, rate_hz: float, outcome: str, time_s: float,
                 min_clearance_m: float, path_length_m: float, rows: list[tuple],
                 switches: list[dict[str, Any]], records: list[Record] | None = None,
                 collision: dict[str, Any] | None = None,
                 mover_gaps: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    last = rows[-1] if rows else None
    final_d = math.hypot(last[1] - scenario.target[0], last[2] - scenario.target[1]) if last else None
    from hil.failures import classify, liveness
    sup = [r.supervisor for r in records] if records else None
    if sup is not None:
        sup = (sup + sup[-1:] * len(rows))[:len(rows)]   # a contact's extra row: the last decision
    progress = classify(rows, outcome, sup)
    return {
        "scenario": scenario.name,
        "outcome": outcome,
        "time_s": round(time_s, 6),
        "min_clearance_m": round(min_clearance_m, 6),
        "path_length_m": round(path_length_m, 6),
        "final_distance_m": round(final_d, 6) if final_d is not None else None,
        "rate_hz": rate_hz,
        "gain": params.controller.gain,
        "velocity_law": params.controller.velocity_law,
        "perception": params.controller.perception,
        "t_min_s": params.t_min_s,
        "work_units": work_summary(records) if records else None,
        "movers": mover_summary(records, 1.0 / rate_hz) if records else None,
        #: what the robot touched: the mover's index (None: a static obstacle or wall), both speeds,
        #: and whether the robot was at rest (|v| <= 0.02 m/s: the mover walked into it)
        "collision": collision if outcome == "collision" else None,
        "mover_gaps": mover_gaps or [],
        #: what kept a run from its target (hil.failures: stall, loop, oscillation, wander; None when it
        #: reached it or collided) and the longest time still with a goal and no cause, reached or not
        "failure": progress["failure"],
        "still_unexplained_s": progress["still_unexplained_s"],
        "returns": progress["returns"],
        #: the controller's own report of it (hil.failures.liveness): its stalls and their causes
        "liveness": liveness(records, 1.0 / rate_hz) if records else None,
        "switches": switches,
    }


def trace_row(truth: tuple[float, ...], r: Record) -> tuple:
    """One trace.csv row: the plant's ground truth at tick k beside the controller's record of tick k,
    then each mover's true position at the same instant (``mover{i}_x_m``, ``mover{i}_y_m``)."""
    return (truth[0], truth[1], truth[2], truth[3], r.mode.name, r.V, r.k1, r.v_m_s, r.omega_rad_s, r.w_left_rad_s,
            r.w_right_rad_s, r.theta_tilde, r.active_obstacle, int(r.events), int(r.saturated), r.x_m,
            r.y_m) + tuple(truth[4:])


def trace_columns(n_movers: int) -> tuple[str, ...]:
    return TRACE_COLUMNS + tuple(f"mover{i}_{c}_m" for i in range(n_movers) for c in ("x", "y"))


def run_closed_loop(scenario: Scenario, params: Params, rate_hz: float = 100.0,
                    time_limit_s: float | None = None, faults: str | None = None,
                    fault_seed: int | None = None,
                    observe: "Callable[[ControllerNode], None] | None" = None,
                    stop: "Event | None" = None) -> Run:
    """Controller node + plant node at a fixed period, frames handed over directly (no bus).

    Every value crosses the same DBC codec as over CAN (quantised wheel commands, 24-bit encoder
    counters, 1 mm ranges at the RANGES cycle time), in the order the lockstep SIL delivers them, so
    a lockstep SIL run of the same scenario gives the same trace, byte for byte. ``faults``: a
    ``hil.faults`` SPEC applied between the two nodes (CRCs on, the controller audited).
    ``observe(ctrl)``: called after every controller tick (a replay reads the state it drew from).
    ``stop`` set (SIGTERM/SIGINT at the CLI): the run ends after the tick in progress, outcome "aborted".
    """
    period = 1.0 / rate_hz
    limit = default_time_limit(scenario, params) if time_limit_s is None else time_limit_s
    tx, ty, tr = scenario.target
    oracle = (tuple(Circle(o.x, o.y, o.radius) for o in scenario.world.obstacles)
              + tuple(from_segment(w.x1, w.y1, w.x2, w.y2) for w in scenario.world.walls)) \
        if params.controller.perception == "oracle" else ()
    # Without faults no frame can be corrupted: the codec keeps quantisation and alive counters but
    # skips the CRCs (they change no decoded value; SIL and the unit tests exercise them). The
    # display-only CTRL_TELEM/CTRL_POSE frames are not built: the plant ignores them.
    db = build_database(params.base)
    crc = faults is not None
    ctrl = ControllerNode(params, period, start=Pose(*scenario.start), target=Target(tx, ty, tr), oracle=oracle,
                          codec=Codec(db, e2e_max_delta=params.runtime.e2e_max_delta, e2e_crc=crc), telemetry=False,
                          auth=make_authenticator(params.security, "controller", persist=False))
    plant = PlantNode(scenario, period, Codec(db, e2e_crc=crc, e2e_max_delta=params.runtime.e2e_max_delta),
                      keep_views=False, base=params.base,
                      auth=make_authenticator(params.security, "base", persist=False))
    run = Run(scenario, params, rate_hz)
    n_max = int(round(limit * rate_hz))
    layer = None
    if faults is not None:
        from hil.faults import FaultLayer
        layer = FaultLayer(faults, lambda: Codec(db), fault_seed)
        ctrl.audit = []
    for k in range(n_max + 1):
        if stop is not None and stop.is_set():
            run.outcome, run.time_s = "aborted", k * period
            break
        if layer is None:
            for f in plant.frames():
                ctrl.receive(f)
            for f in ctrl.tick():
                plant.receive(f)
        else:
            _faulty_exchange(layer, ctrl, plant, k * period, period, run)
        rec = ctrl.records[-1]
        if observe is not None:
            observe(ctrl)
        run.rows.append(trace_row(plant.truth[-1], rec))
        if rec.mode == Mode.GOAL_REACHED:
            run.outcome, run.time_s = plant.outcome_at_goal(), k * period   # at the scenario's target?
            break
        if k == n_max:
            run.outcome, run.time_s = "timeout", k * period
            break
        collided = plant.advance()
        if layer is not None:
            _audit_base(layer, plant, k * period, run)
        if collided:
            run.outcome, run.time_s = "collision", (k + 1) * period
            run.collision = plant.contact.as_dict() if plant.contact is not None else None
            run.rows.append(trace_row(plant.truth[-1], rec))   # the contact pose, beside the last command's record
            break
    run.records = ctrl.records
    run.min_clearance_m, run.path_length_m = plant.min_clearance_m, plant.path_length_m
    run.mover_gaps = plant.mover_gaps()
    if layer is not None:
        run.faults = {**layer.summary(), "controller": ctrl.summary(), "base": plant.base.summary()}
    return run


def _faulty_exchange(layer, ctrl: ControllerNode, plant: PlantNode, t: float, period: float, run: Run) -> None:
    """One tick's frames both ways through the fault layer, and the controller's audit of them."""
    from hil.faults import DOWN, UP
    layer.send(plant.frames(), t, UP)
    layer.inject(t, period)
    for f in layer.due(t, UP):
        ctrl.receive(f)
    layer.send(ctrl.tick(), t, DOWN)
    for f in layer.due(t, DOWN):
        plant.receive(f)
    tainted = layer.tainted
    if any(id(m) in tainted for m in ctrl.audit):
        run.acted_on_bad_ticks += 1
    ctrl.audit.clear()


def _audit_base(layer, plant: PlantNode, t: float, run: Run) -> None:
    """After a period: did the base's wheels obey a tainted frame; the first zero command after the onset."""
    if any(id(m) in layer.tainted for m in plant.base.applied_msgs()):
        run.base_obeyed_bad_ticks += 1
    if run.zero_after_onset_s is None and t + 1e-9 >= layer.onset and plant.plant._cmd == (0.0, 0.0):
        run.zero_after_onset_s = round(t - layer.onset, 6)


def format_value(v: Any) -> str:
    """Deterministic, round-trippable text for the trace (repr of floats is exact and stable)."""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def trace_csv(rows: list[tuple]) -> str:
    n_movers = (len(rows[0]) - len(TRACE_COLUMNS)) // 2 if rows else 0
    lines = [",".join(trace_columns(n_movers))]
    lines.extend(",".join(format_value(v) for v in r) for r in rows)
    return "\n".join(lines) + "\n"
