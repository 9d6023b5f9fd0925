"""Emulated robot bases: the devices' side of each base protocol, on the plant's physics.

An emulation is what a real base's firmware does, as far as the bus shows it: it takes the
controller's command frames (and bring-up frames), decides what the motors get (zero unless the
device is ready and commanded recently enough), and publishes its feedback and status frames on
its own cycle times, derived from the plant's clock, not from the controller's ticks. Fault
switches (``EmulationConfig``, the scenario's ``[emulation]`` table or ``--emulation KEY=VALUE``)
make it misbehave on purpose, so tests can show the controller's reactions.

- ``lcnav``: the simulated base lcnav's own protocol describes (``lcnav.py``);
- ``odrive``: two ODrive axes, with their state machine and watchdog (``odrive.py``);
- ``agilex``: an AgileX protocol v2 base with its command mode and 500 ms timeout (``agilex.py``).

No clock and no bus here either: ``receive`` and ``publish`` take the plant time ``t`` (s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping

import can

from can_db.bases import BaseConfig
from can_db.codec import Codec, Frame
from can_db.files import CutMessage


class EmulationError(CutMessage, ValueError):
    """A bad [emulation] table or --emulation value; names the key."""


@dataclass(frozen=True)
class EmulationConfig:
    """How the emulated base behaves beyond its protocol (device settings and fault switches)."""

    heartbeat_lost_at_s: float = -1.0     #: from then on, no heartbeat / system state (-1: never)
    feedback_lost_at_s: float = -1.0      #: from then on, no feedback frames (encoders / estimates / odometry)
    axis_error_at_s: float = -1.0         #: odrive: an axis error at this time (-1: never)
    fault_axis: str = "left"              #: odrive: the axis the axis-error and heartbeat-lost switches act on
    axis_error_code: int = 0x20           #: odrive: its Axis_Error (0x20 DRV_FAULT)
    error_code_at_s: float = -1.0         #: agilex: an error code in SYSTEM_STATE from this time
    error_code: int = 0x0100              #: agilex: which (0x0100: motor driver failure, Scout 2.0 / ugv_sdk)
    mode_refused: bool = False            #: odrive: the axes never enter closed loop; agilex: stays in standby
    wheel_backwards: str = ""             #: "left" / "right": that wheel turns against its command
    pos_offset_rev: float = 0.0           #: odrive: the axes' position estimates start here (float32 far from zero)
    watchdog_timeout_s: float = 0.2       #: odrive: axis watchdog (0: disabled)
    vel_ramp_rate_rev_s2: float = 50.0    #: odrive: ramp of input mode VEL_RAMP
    reject_limit: int = 3                 #: lcnav: stop the wheels after this many rejected WHEEL_CMD in a row
    clock_offset_s: float = 0.0           #: phase of the device's own cycles against the plant's ticks


def emulation_from_table(table: Mapping[str, Any] | None, where: str = "emulation") -> EmulationConfig:
    if table is None:
        return EmulationConfig()
    if not isinstance(table, Mapping):
        raise EmulationError(f"{where}: expected a table")
    flds = {f.name: f for f in fields(EmulationConfig)}
    vals: dict[str, Any] = {}
    for k, v in table.items():
        w = f"{where}.{k}"
        if k not in flds:
            raise EmulationError(f"{w}: unknown key (known: {', '.join(sorted(flds))})")
        t = flds[k].type
        if t == "bool":
            if not isinstance(v, bool):
                raise EmulationError(f"{w}: expected true/false, got {v!r}")
        elif t == "int":
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise EmulationError(f"{w}: expected a non-negative integer, got {v!r}")
        elif t == "float":
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise EmulationError(f"{w}: expected a finite number, got {v!r}")
            v = float(v)
            if k in ("watchdog_timeout_s", "clock_offset_s", "vel_ramp_rate_rev_s2") and v < 0:
                raise EmulationError(f"{w}: must be >= 0, got {v!r}")
        elif t == "str":
            allowed = ("left", "right") if k == "fault_axis" else ("", "left", "right")
            if v not in allowed:
                raise EmulationError(f"{w}: must be one of {', '.join(repr(a) for a in allowed)}; got {v!r}")
        vals[k] = v
    if vals.get("reject_limit", 3) < 1:
        raise EmulationError(f"{where}.reject_limit: must be >= 1")
    return EmulationConfig(**vals)


def emulation_table(cfg: EmulationConfig) -> dict[str, Any]:
    """``cfg`` as an [emulation] table (to override single keys)."""
    return {f.name: getattr(cfg, f.name) for f in fields(cfg)}


def parse_assignments(items: list[str], where: str = "--emulation") -> dict[str, Any]:
    """``KEY=VALUE`` strings (TOML values) as a table."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise EmulationError(f"{where}: expected KEY=VALUE, got {item!r}")
        key, value = item.split("=", 1)
        try:
            out[key.strip()] = tomllib.loads(f"v = {value.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            out[key.strip()] = value.strip()
    return out


class Cycle:
    """A device's cyclic frame: due at offset + n * period on the plant's clock, at most once a tick."""

    def __init__(self, period_s: float, offset_s: float = 0.0):
        self.period_s, self.next_s = period_s, offset_s

    def due(self, t: float) -> bool:
        if t + 1e-9 < self.next_s:
            return False
        # the latest instant due; those in between are not sent twice
        n = math.floor((t + 1e-9 - self.next_s) / self.period_s) + 1
        self.next_s += n * self.period_s
        return True


class BaseEmulation:
    """The interface every emulated base implements (see the module docstring)."""

    profile = ""

    def __init__(self, cfg: BaseConfig, emu: EmulationConfig, robot, codec: Codec, period_s: float):
        self.cfg, self.emu, self.robot, self.codec, self.period_s = cfg, emu, robot, codec, period_s
        self.listen_ids: frozenset[int] = frozenset()
        #: frames the device reads by their bytes whatever their length: ID -> the fewest bytes it
        #: needs (shorter: padded with zeros, as the device's buffer is; fewer than that: ignored)
        self.reads: dict[int, int] = {}
        self.padded = 0            #: frames read with a length other than the DBC's
        self.malformed = 0
        self.cmd_timeouts = 0
        self.rejected = 0

    def receive(self, frame: Frame, msg: can.Message, t: float) -> None:
        raise NotImplementedError

    def publish(self, t: float, wheel_angles_rad: tuple[float, float], wheel_speeds_rad_s: tuple[float, float]
                ) -> list[can.Message]:
        """The frames due at plant time t (feedback and status), from the physics' wheel state."""
        raise NotImplementedError

    def setpoints(self, t: float) -> tuple[float, float]:
        """Wheel-speed set-points [rad/s] the motors get for the next period (what the device decided)."""
        raise NotImplementedError

    def applied_msgs(self) -> list:
        """The command frames the wheels are obeying now (an audit of what drives the base)."""
        return []

    def reply_seen(self, k: int) -> bool:
        """Lockstep: the command of controller tick k arrived (protocols without a tick: True)."""
        return True

    def end(self, t: float) -> list[can.Message]:
        """Frames when the run ends (lcnav: BASE_STATUS ENDED)."""
        return []

    def state_name(self) -> str:
        return ""

    def summary(self) -> dict:
        return {"profile": self.profile, "cmd_timeouts": self.cmd_timeouts, "rejected": self.rejected,
                "malformed": self.malformed, "read_with_other_length": self.padded}


def make_emulation(cfg: BaseConfig, emu: EmulationConfig, robot, codec: Codec, period_s: float,
                   auth=None) -> BaseEmulation:
    if cfg.profile == "odrive":
        from plant_sim.bases.odrive import ODriveEmulation
        return ODriveEmulation(cfg, emu, robot, codec, period_s)
    if cfg.profile == "agilex":
        from plant_sim.bases.agilex import AgilexEmulation
        return AgilexEmulation(cfg, emu, robot, codec, period_s)
    from plant_sim.bases.lcnav import LcnavEmulation
    return LcnavEmulation(cfg, emu, robot, codec, period_s, auth)
