"""Controller parameters: one frozen dataclass tree, loaded from TOML and validated.

Every field carries its unit in its name (``_m``, ``_s``, ``_rad_s``...) and its valid range in
the field metadata, so that a bad file gets an error naming the key instead of a strange run.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from can_db.bases import BaseConfig, ProfileError, base_from_table
from can_db.config import base_table, read_toml, ros2_control_names
from can_db.files import CutMessage
from can_db.secoc import SecurityConfig, SecurityError, security_from_table


class ConfigError(CutMessage, ValueError):
    """A parameter file or table is invalid; the message names the source and the key."""


def _f(default: Any, lo: float | None = None, hi: float | None = None, *, choices: tuple | None = None,
       lo_open: bool = False, doc: str = "") -> Any:
    return field(default=default, metadata={"lo": lo, "hi": hi, "choices": choices, "lo_open": lo_open, "doc": doc})


def default_ring(n_beams: int = 16, mount_radius_m: float = 0.2) -> tuple[tuple[float, float, float], ...]:
    """Evenly spaced outward-looking beams on the robot's rim, beam 0 straight ahead."""
    poses = []
    for i in range(n_beams):
        yaw = 2.0 * math.pi * i / n_beams
        poses.append((mount_radius_m * math.cos(yaw), mount_radius_m * math.sin(yaw), yaw))
    return tuple(poses)


@dataclass(frozen=True)
class RobotGeometry:
    """What the controller believes about the base: wheels, encoders, footprint, range sensors."""

    wheel_radius_m: float = _f(0.05, 1e-3, 1.0, lo_open=True)
    track_width_m: float = _f(0.30, 1e-2, 5.0)
    ticks_per_rev: int = _f(4096, 1, 1 << 24)
    encoder_counter_bits: int = _f(32, 8, 32, doc="width of the encoder counters as the controller receives them")
    robot_radius_m: float = _f(0.20, 1e-2, 5.0, doc="R_r")
    max_wheel_speed_rad_s: float = _f(12.0, 1e-3, 1e4)
    max_wheel_accel_rad_s2: float = _f(200.0, 1e-3, 1e6)
    beam_max_range_m: float = _f(2.0, 0.05, 100.0)
    #: (x_m, y_m, yaw_rad) of each range sensor in the robot frame; default a 16-beam rim ring.
    sensor_poses: tuple[tuple[float, float, float], ...] = field(default_factory=default_ring)

    @property
    def max_speed_m_s(self) -> float:
        return self.max_wheel_speed_rad_s * self.wheel_radius_m

    @functools.cached_property
    def sensor_frames(self) -> tuple[tuple[float, float, float, float], ...]:
        """(x_m, y_m, cos yaw, sin yaw) of each range sensor: derived once per geometry, not per scan.
        (cached_property writes the instance __dict__, so it works on a frozen dataclass; it is
        not a field, so eq, hash and replace() ignore it.)"""
        return tuple((x, y, math.cos(yaw), math.sin(yaw)) for x, y, yaw in self.sensor_poses)


@dataclass(frozen=True)
class ControllerParams:
    """Tuning of the hybrid controller, in the paper's terms where it has them."""

    v_max_m_s: float = _f(0.4, 1e-3, 10.0, lo_open=True, doc="v_max of eq. 8a")
    k1_nominal: float = _f(1.0, 0.0, 1e3, lo_open=True, doc="k1 of eq. 8b when no switch is pending")
    epsilon_m: float = _f(0.15, 1e-3, 5.0, doc="safety margin epsilon in R_cl = R_o + R_r + epsilon")
    xi_m: float = _f(0.03, 1e-4, 1.0, doc="xi: limit-cycle offset, R_c = R_cl -/+ xi, xi << epsilon")
    V_min: float = _f(1e-3, 0.0, 10.0, lo_open=True, doc="weak-stability threshold of eq. 17")
    gain: str = _f("discrete", choices=("constant", "paper", "discrete"))
    dynamic_gain: bool | str = field(default="auto", metadata={
        "auto": True, "doc": "k1 back to nominal once V <= max(V(t_bs), V_min): true, false, or \"auto\" "
                             "(on for the discrete gain; off for 'paper', so eq. 16 is as printed)"})
    lag_margin_s: float = _f(0.03, 0.0, 10.0, doc="discrete gain: recover by t_min - margin, budget for actuator lag")
    wheel_lag_s: float = _f(0.02, 0.0, 1.0, doc="discrete gain: the wheels' speed-loop time constant tau (first order) "
                                              "it designs the first period after a switch with (0: wheels follow at once)")
    design_ratio: float = _f(0.5, 0.0, 1.0, lo_open=True, doc="discrete gain: design for V = ratio * max(V(t_bs), V_min), "
                                                             "a margin for what the sampled model leaves out")
    k1T_max: float = _f(0.9, 0.01, 0.999, doc="upper bound on k1*T; k1*T >= 1 makes the loop oscillate")
    velocity_law: str = _f("bounded", choices=("bounded", "paper"))
    setpoint_rate: str = _f("predicted", choices=("predicted", "analytic"), doc="omega_r: the set-point's rate over "
                            "the coming period (sampled-data exact) or the paper's instantaneous derivative")
    d_slow_m: float = _f(0.6, 1e-3, 100.0, doc="bounded law: distance below which v ramps down")
    v_floor_ratio: float = _f(0.25, 0.0, 1.0, lo_open=True, doc="bounded law: v >= ratio*v_max*h(theta_tilde) near the target")
    perception: str = _f("ranges", choices=("ranges", "oracle"))
    detection_range_m: float = _f(2.0, 0.0, 100.0, doc="obstacles farther than this (edge) are ignored")
    obstacle_memory_s: float = _f(4.0, 0.0, 600.0, doc="how long an unseen obstacle is remembered")
    refute_depth_m: float = _f(0.05, 0.0, 1.0, doc="free space refutes a fitted circle: a beam that saw free "
                                                   "deeper than this (and a third of the radius) inside it, scan "
                                                   "after scan (refute_scans), ends the track (0: never)")
    refute_scans: int = _f(2, 1, 1000, doc="scans in a row with a beam through a circle's interior that end it")
    cluster_gap_m: float = _f(0.35, 1e-3, 10.0, doc="neighbouring hits closer than this are one obstacle")
    associate_gate_m: float = _f(0.12, 1e-3, 10.0, doc="hit within this of a track's circle belongs to it")
    obstacle_radius_min_m: float = _f(0.05, 1e-3, 10.0)
    obstacle_radius_max_m: float = _f(1.0, 1e-3, 50.0)
    obstacle_radius_default_m: float = _f(0.25, 1e-3, 50.0, doc="radius assumed until >= 3 hits allow a fit")
    track_points_max: int = _f(48, 3, 4096)
    unseen_margin_m: float = _f(0.02, 0.0, 1.0, doc="speed cap on the raw hits: clearance counted from R_r + this, "
                                                   "for the surface between and beyond the hits")
    unseen_end_m: float = _f(0.06, 0.0, 1.0, doc="speed cap on the raw hits: a hit ending a straight run counts as "
                                                "the run going on this far (a wall's end between two beams)")
    wall_tolerance_m: float = _f(0.02, 0.0, 1.0, doc="points within this RMS of a line are a wall, not a circle")
    wall_min_length_m: float = _f(0.3, 0.0, 100.0, doc="a wall spans at least this")
    wall_join_m: float = _f(0.5, 0.0, 10.0, doc="collinear hits or tracks this close along the line are one wall "
                                               "(below 2 R_r + 2 * 0.05: a gap the robot could not use)")
    wall_extend_m: float = _f(0.3, 0.0, 10.0, doc="a hit on a wall's line this far beyond its seen end belongs to it")
    hinder_hysteresis_m: float = _f(0.02, 0.0, 1.0, doc="an obstacle must hinder by this much to be engaged")
    turn_latch: bool = _f(False, doc="while the robot turns on the spot, only the engaged obstacle's intrusion counts "
                                     "(selection.select: a heading sweeping past a neighbour is no way into it); off: "
                                     "it left more robots still > 5 s (docs/hard_worlds.md)")
    concave_split: bool = _f(False, doc="hits that would turn a circle track's arc concave towards the robot are "
                                        "another surface and start their own track (perception); off: a crowd "
                                        "world met a wall's unseen end (docs/hard_worlds.md)")
    terminal_clearance_m: float = _f(0.02, 0.0, 1.0, doc="a target inside an obstacle's R_cl: the margin shrinks, "
                                                        "never below this physical clearance (+ xi)")
    near_aim_m: float = _f(0.5, 0.0, 100.0, doc="within this of the point attracted to (the target, or the route's "
                                               "sub-target) an obstacle is engaged only by hindering the straight "
                                               "way to it, not by the heading's intrusion on its R_cl "
                                               "(selection.select; 0: off)")
    trap_time_s: float = _f(12.0, 0.0, 1e4, doc="avoiding (or, with route, attracted) without getting trap_progress_m "
                                                "nearer the target for this long: a dead end, route or reverse a (0: never)")
    trap_progress_m: float = _f(0.05, 0.0, 100.0, doc="what counts as progress for trap_time_s")
    stall_time_s: float = _f(2.0, 0.0, 1e4, doc="held still (within 5 cm of one place) this long with a goal, "
                                                "no progress and nothing to yield to: a dead end at once, not "
                                                "after trap_time_s (the liveness rule; 0: off)")
    stall_turn: bool = _f(True, doc="held at v = 0 by a hit ahead that the model misses: turn on the spot until it "
                                    "is behind abeam (control_law.stall_turn), then the control law again")
    stall_slack_m: float = _f(0.01, 0.0, 0.1, doc="stall_turn also for hits up to this beyond R_r + unseen_margin_m "
                                                  "(the cap holds the robot to a creep there)")
    stuck_radius_m: float = _f(0.2, 0.0, 10.0, doc="a dead end where the robot stayed within this of where its "
                                                   "progress window began held it in place (see escape_turn)")
    escape_turn: bool = _f(True, doc="a dead end that held the robot in place, with a route: attraction to the "
                                     "route's sub-target alone until reached, turning on the spot first")
    free_heading: bool = _f(True, doc="escape_turn: while the speed caps hold the way to the sub-target shut, head "
                                      "the nearest way they leave open (step._free_heading), then the sub-target")
    escape_align_rad: float = _f(0.3, 0.0, 3.2, doc="escape_turn: on the spot until the sub-target is this near ahead")
    route: bool = _f(True, doc="at a dead end, route round what the range hits showed (route.py) instead of only "
                                "reversing the direction")
    route_cell_m: float = _f(0.1, 0.01, 1.0, doc="route memory: cell size")
    route_inflate_m: float = _f(0.4, 0.0, 5.0, doc="route: cells this near a remembered hit are closed (passages "
                                                   "narrower than twice this are not routed through)")
    route_inflate_narrow_m: float = _f(0.25, 0.0, 5.0, doc="route: when no route is found with route_inflate_m, "
                                                         "search again with this inflation, then with the robot's "
                                                         "radius, then with it less half a cell's diagonal (0: "
                                                         "none of these)")
    route_tried_m: float = _f(1.0, 0.0, 10.0, doc="route memory: a sub-target this near one that a dead end found "
                                                 "unreached is driven to by attraction alone (the avoidance of the "
                                                 "passage it is in held the robot back there once; 0: never)")
    route_lookahead_m: float = _f(1.0, 0.1, 100.0, doc="route: the sub-target is at most this far along the route")
    route_reach_m: float = _f(0.25, 0.01, 10.0, doc="route: a sub-target this near is reached (plan again)")
    route_max_cells: int = _f(40000, 100, 10_000_000, doc="route: a search box larger than this gives no route "
                                                          "(bounds a plan's work)")
    route_work_per_s: float = _f(200000.0, 1.0, 1e9, doc="route: work units a plan may take per second of control "
                                                         "(x T a tick; at least one atomic step a tick, so any "
                                                         "value makes progress); the rest of a plan continues "
                                                         "next tick while the robot keeps to what it did")
    setpoint_moved_tol_rad: float = _f(0.005, 0.0, 1.0, doc="a pending switch's set-point direction moved by more "
                                                          "(perception revised its obstacle): its record says so")
    movers: bool = _f(True, doc="perceive motion: free space refutes hits, circle tracks with evidence of motion "
                                "get a velocity (motion.py); false: every obstacle is taken as static")
    mover_min_speed_m_s: float = _f(0.12, 0.0, 10.0, lo_open=True, doc="a track with evidence of motion is a mover "
                                                                       "when its fitted speed is at least this")
    mover_still_m_s: float = _f(0.05, 0.0, 10.0, doc="a mover slower than this (or whose centre went no farther "
                                                      "than this speed allows) for mover_still_s is static again")
    mover_still_s: float = _f(1.0, 0.0, 600.0, doc="see mover_still_m_s")
    mover_standing_s: float = _f(1.5, 0.0, 600.0, doc="a mover whose recent hits a standing circle explains as "
                                                       "well as its motion does, with no beam passing freely where "
                                                       "they are, for this long (s) is static again "
                                                       "(perception._standing); 0: never")
    mover_accel_m_s2: float = _f(1.5, 0.0, 100.0, lo_open=True, doc="a mover's filter: the accelerations it "
                                                                      "allows (process noise sigma, m/s^2)")
    mover_sigma_m: float = _f(0.015, 0.0, 1.0, lo_open=True, doc="a mover's filter: one hit's error on its surface")
    mover_memory_s: float = _f(1.0, 0.0, 60.0, doc="a mover not seen for this long is forgotten (its prediction "
                                                   "would no longer say where it is)")
    mover_window_s: float = _f(0.6, 0.05, 10.0, doc="the history a mover's first velocity is fitted to, and how long "
                                                    "evidence of motion counts")
    mover_epsilon_m: float = _f(0.25, 1e-3, 5.0, doc="a mover's margin epsilon (its R_cl = R_o + R_r + this): wider "
                                                     "than a static obstacle's, a person may change course")
    mover_horizon_s: float = _f(3.0, 0.0, 60.0, doc="how far ahead a mover's constant velocity is believed when the "
                                                    "target is seen in its frame (limit_cycle.relative_target)")
    mover_max_speed_m_s: float = _f(1.5, 0.0, 20.0, doc="the fastest a mover is assumed to be: a young obstacle "
                                                         "that came into free space, not yet known to move, is "
                                                         "treated as one this fast near the robot (supervisor)")
    supervisor: bool = _f(True, doc="the time-to-contact supervisor (supervisor.py): yield, evade or stop for movers, "
                                    "so the robot is never the one moving when a contact happens")
    yield_horizon_s: float = _f(2.0, 0.1, 30.0, doc="supervisor: how far ahead contacts with movers are predicted "
                                                    "(where standing still would not avoid one, the robot evades)")
    yield_safe_s: float = _f(0.6, 0.05, 30.0, doc="supervisor: a command whose predicted contact with a mover is "
                                                  "nearer than this is never given (yield, evade or stop)")
    yield_margin_m: float = _f(0.05, 0.0, 2.0, doc="supervisor: the clearance a predicted path must keep from a mover")
    yield_accel_m_s2: float = _f(0.3, 0.0, 10.0, doc="supervisor: the margin grows as a t^2 / 2 with the prediction's "
                                                     "age, up to 0.1 m (what a mover may do unpredicted)")

    @property
    def dynamic_gain_on(self) -> bool:
        """``dynamic_gain`` resolved: "auto" is on only for the discrete gain (eq. 16 stays as printed)."""
        return self.gain == "discrete" if self.dynamic_gain == "auto" else bool(self.dynamic_gain)


@dataclass(frozen=True)
class RuntimeParams:
    """The I/O shell's safety settings (not used by the pure step)."""

    stale_encoder_periods: int = _f(3, 1, 10000, doc="base feedback older than this many periods (or 3 of the "
                                                      "base's own feedback periods, if longer) -> SAFE_STOP")
    stale_range_periods: int = _f(6, 1, 10000, doc="range data older than this many periods -> SAFE_STOP")
    e2e_max_delta: int = _f(3, 1, 14, doc="largest accepted E2E counter step: 2..n is 'OK, some data lost' "
                                          "(the frame is used), more is a wrong sequence (rejected)")
    telemetry_every: int = _f(1, 1, 1000, doc="send CTRL_TELEM / CTRL_POSE every n-th tick (bus budget)")
    status_every: int = _f(1, 1, 1000, doc="send CTRL_STATUS every n-th tick (realtime; lockstep needs 1)")
    feedback_tolerance_rad_s: float = _f(2.0, 0.0, 1e4, doc="feedback plausibility: how far a wheel may run from "
                                                             "what it was commanded, for up to feedback_lag_s")
    feedback_lag_s: float = _f(0.1, 0.0, 10.0, doc="feedback plausibility: how long a wheel may take to follow a command")
    feedback_delay_max_s: float = _f(0.25, 0.0, 10.0,
                                     doc="feedback plausibility: after rejections, a stream that follows the "
                                         "commands again for 0.2 s is taken back when its jump from the last "
                                         "accepted sample is what the commands of this much time before it "
                                         "explain (its frames were held up and sent in a burst); a larger "
                                         "jump, or one against the commands (a reboot, a replay, a wheel "
                                         "wired backwards), never is (0: never take a stream back)")
    overload_missed_ratio: float = _f(0.5, 0.0, 1.0, lo_open=True,
                                      doc="SAFE_STOP (CTRL_FAULT 'overload') while more than this share of "
                                          "the deadlines of the last overload_window_s got no tick; it ends "
                                          "when the share is back under half of it (1: never)")
    overload_window_s: float = _f(1.0, 0.0, 60.0, lo_open=True, doc="the window of overload_missed_ratio")
    goal_workspace_m: tuple[float, float, float, float] = field(
        default=(-100.0, -100.0, 100.0, 100.0),
        metadata={"doc": "[x_min, y_min, x_max, y_max]: a goal outside is rejected (the first one too)"})
    goal_max_distance_m: float = _f(20.0, 0.0, 1e4, lo_open=True, doc="a goal farther than this from the robot is rejected")
    goal_radius_range_m: tuple[float, float] = field(default=(0.01, 2.55), metadata={"doc": "[min, max] R_T accepted"})


@dataclass(frozen=True)
class Params:
    """Everything the control step needs besides its state and inputs (``runtime`` is for the shell)."""

    robot: RobotGeometry = field(default_factory=RobotGeometry)
    controller: ControllerParams = field(default_factory=ControllerParams)
    runtime: RuntimeParams = field(default_factory=RuntimeParams)
    base: BaseConfig = field(default_factory=BaseConfig)
    security: SecurityConfig = field(default_factory=SecurityConfig)

    def check(self) -> "Params":
        """Cross-field checks that single-field ranges cannot express."""
        c, r = self.controller, self.robot
        if not c.xi_m < c.epsilon_m:
            raise ConfigError(f"controller.xi_m: must be smaller than epsilon_m ({c.epsilon_m}), got {c.xi_m}")
        if not c.obstacle_radius_min_m <= c.obstacle_radius_default_m <= c.obstacle_radius_max_m:
            raise ConfigError("controller.obstacle_radius_default_m: must lie in [obstacle_radius_min_m, obstacle_radius_max_m]")
        if c.v_max_m_s > r.max_speed_m_s:
            raise ConfigError(
                f"controller.v_max_m_s: {c.v_max_m_s} exceeds the wheels' top speed "
                f"{r.max_speed_m_s:.3f} m/s (robot.max_wheel_speed_rad_s * robot.wheel_radius_m)")
        if not c.lag_margin_s < self.t_min_s:
            raise ConfigError(f"controller.lag_margin_s: must be smaller than t_min = epsilon_m / v_max_m_s "
                              f"({self.t_min_s:.3f} s), got {c.lag_margin_s}")
        if not r.sensor_poses:
            raise ConfigError("robot.sensor_poses: at least one range sensor is needed")
        ws = self.runtime.goal_workspace_m
        if not (ws[0] < ws[2] and ws[1] < ws[3]):
            raise ConfigError(f"runtime.goal_workspace_m: must be [x_min, y_min, x_max, y_max] with min < max, got {list(ws)}")
        lo, hi = self.runtime.goal_radius_range_m
        if not 0.0 < lo <= hi:
            raise ConfigError(f"runtime.goal_radius_range_m: must be [min, max] with 0 < min <= max, got {[lo, hi]}")
        if self.security.key_file and "ENCODERS" in self.security.authenticate and self.base.profile != "lcnav":
            raise ConfigError(f"security.authenticate: ENCODERS is lcnav's frame; base profile {self.base.profile!r} "
                              "has no authenticator")
        return self

    @property
    def t_min_s(self) -> float:
        """t_min = epsilon / v_max: the time the robot needs to cover its safety margin (sec. III-A)."""
        return self.controller.epsilon_m / self.controller.v_max_m_s


def _check_value(where: str, f: dataclasses.Field, value: Any) -> Any:
    ftype = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
    md = f.metadata
    if md.get("auto"):
        if not (isinstance(value, bool) or value == "auto"):
            raise ConfigError(f"{where}: expected true/false or \"auto\", got {value!r}")
        return value
    if ftype.startswith("tuple[float"):
        n = ftype.count("float")
        if (not isinstance(value, list) or len(value) != n
                or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in value)):
            raise ConfigError(f"{where}: expected a list of {n} finite numbers, got {value!r}")
        return tuple(float(v) for v in value)
    if ftype.startswith("tuple[str"):
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f"{where}: expected a list of strings, got {value!r}")
        return tuple(value)
    if ftype == "bool":
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {value!r}")
        return value
    if ftype == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
    elif ftype == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{where}: must be finite, got {value!r}")
    elif ftype == "str":
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        if md.get("choices") and value not in md["choices"]:
            raise ConfigError(f"{where}: must be one of {', '.join(md['choices'])}; got {value!r}")
        return value
    lo, hi = md.get("lo"), md.get("hi")
    if lo is not None and (value < lo or (md.get("lo_open") and value == lo)):
        raise ConfigError(f"{where}: must be {'>' if md.get('lo_open') else '>='} {lo}, got {value!r}")
    if hi is not None and value > hi:
        raise ConfigError(f"{where}: must be <= {hi}, got {value!r}")
    return value


def _sensor_poses(where: str, value: Any) -> tuple[tuple[float, float, float], ...]:
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{where}: expected a non-empty list of [x_m, y_m, yaw_rad]")
    out = []
    for i, p in enumerate(value):
        if (not isinstance(p, list) or len(p) != 3
                or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in p)):
            raise ConfigError(f"{where}[{i}]: expected [x_m, y_m, yaw_rad] as three numbers, got {p!r}")
        out.append((float(p[0]), float(p[1]), float(p[2])))
    return tuple(out)


def dataclass_from_table(cls: type, table: Mapping[str, Any], where: str, base: Any = None) -> Any:
    """Build (or override ``base`` of) a frozen dataclass from a TOML table, naming bad keys."""
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where}: expected a table")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    values: dict[str, Any] = {}
    if cls is RobotGeometry:
        try:
            table = ros2_control_names(dict(table), where)
        except ValueError as e:
            raise ConfigError(str(e)) from None
    for key, value in table.items():
        if key not in fields:
            raise ConfigError(f"{where}.{key}: unknown key (known: {', '.join(sorted(fields))})")
        if key == "sensor_poses":
            values[key] = _sensor_poses(f"{where}.{key}", value)
        else:
            values[key] = _check_value(f"{where}.{key}", fields[key], value)
    return dataclasses.replace(base, **values) if base is not None else cls(**values)


TABLES = ("robot", "controller", "runtime", "base", "security")


def params_from_tables(robot: Mapping[str, Any] | None = None, controller: Mapping[str, Any] | None = None,
                       base: Params | None = None, where: str = "",
                       runtime: Mapping[str, Any] | None = None, base_table: Mapping[str, Any] | None = None,
                       security: Mapping[str, Any] | None = None, relative_to: Path | None = None) -> Params:
    """Apply ``[robot]``, ``[controller]``, ``[runtime]``, ``[base]`` and ``[security]`` tables to ``base``
    (default parameters) and check them."""
    base = base or Params()
    prefix = f"{where}: " if where else ""
    try:
        rob = dataclass_from_table(RobotGeometry, robot, "robot", base.robot) if robot is not None else base.robot
        ctl = dataclass_from_table(ControllerParams, controller, "controller", base.controller) \
            if controller is not None else base.controller
        rt = dataclass_from_table(RuntimeParams, runtime, "runtime", base.runtime) \
            if runtime is not None else base.runtime
        try:
            sec = security_from_table(security, "security", base.security, relative_to) \
                if security is not None else base.security
        except SecurityError as e:
            raise ConfigError(str(e)) from None
        try:
            bc = base_from_table(_merge_base(base.base, base_table), "base") if base_table is not None else base.base
        except ProfileError as e:
            raise ConfigError(str(e)) from None
        return Params(robot=rob, controller=ctl, runtime=rt, base=bc, security=sec).check()
    except ConfigError as e:
        raise ConfigError(f"{prefix}{e}") from None


def _merge_base(cfg: BaseConfig, table: Mapping[str, Any]) -> dict[str, Any]:
    """``table`` over ``cfg`` as one [base] table (so a later file overrides single keys)."""
    if not isinstance(table, Mapping):
        raise ConfigError("base: expected a table")
    merged = base_table(cfg)
    for k, v in table.items():
        if k == "ids" and isinstance(v, Mapping):
            merged["ids"] = {**merged["ids"], **v}
        else:
            merged[k] = v
    return merged


def load_params(path: str | Path, base: Params | None = None) -> Params:
    """Load a params TOML file with optional ``[robot]`` and ``[controller]`` tables."""
    path = Path(path)
    data = read_toml(path, ConfigError)
    unknown = set(data) - set(TABLES)
    if unknown:
        raise ConfigError(f"{path}: {sorted(unknown)[0]}: unknown table (known: {', '.join(TABLES)})")
    # file names in a params file ([security]) are relative to the file, not to wherever the tool runs
    return params_from_tables(data.get("robot"), data.get("controller"), base, where=str(path),
                              runtime=data.get("runtime"), base_table=data.get("base"), security=data.get("security"),
                              relative_to=path.parent)


def params_to_toml(p: Params) -> str:
    """TOML text that ``load_params`` reads back to ``p`` (used to hand parameters to a process)."""
    def val(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v + '"'
        if isinstance(v, tuple):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)
    out = []
    for name in TABLES:
        out.append(f"[{name}]")
        obj = getattr(p, name)
        for f in dataclasses.fields(obj):
            if name == "base" and f.name == "ids":
                continue
            out.append(f"{f.name} = {val(getattr(obj, f.name))}")
        out.append("")
    if p.base.ids:
        out.append("[base.ids]")
        out += [f"{n} = {i}" for n, i in p.base.ids]
        out.append("")
    return "\n".join(out)
