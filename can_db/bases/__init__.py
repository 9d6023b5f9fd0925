"""Base profiles: which protocol the robot base speaks, and the bus database the nodes use with it.

Every profile's bus carries lcnav's own frames (``robot.dbc``: range sensor, goal, controller
status and telemetry; SYNC only in lockstep simulation) plus the base's protocol:

- ``lcnav`` (default): ``bases/lcnav.dbc`` (WHEEL_CMD, ENCODERS, BASE_STATUS), what the simulated base speaks;
- ``odrive``: ``bases/odrive.dbc``, two ODrive axes (CANSimple) at ``left_node_id`` / ``right_node_id``;
- ``agilex``: ``bases/agilex.dbc``, AgileX UGV protocol v2 (Scout / Tracer class).

``BaseConfig`` is the ``[base]`` table of a params or scenario file, shared by the controller and
the plant; ``build_database`` assembles the profile's database (lcnav's IDs as configured under
``[base.ids]``, ODrive frames per axis) and refuses one where two messages share an ID.
"""

from __future__ import annotations

import copy
import functools
import math
from dataclasses import dataclass, field, fields
from importlib import resources
from typing import Any, Mapping

import cantools

from can_db.bases import agilex, lcnav, odrive
from can_db.files import CutMessage

BASES = ("lcnav", "odrive", "agilex")
ROBOT_DBC = "robot.dbc"


class ProfileError(CutMessage, ValueError):
    """A bad [base] table or an impossible bus layout; the message names the key."""


def dbc_path(profile: str | None = None):
    """The packaged DBC file: robot.dbc (profile None) or bases/<profile>.dbc."""
    root = resources.files("can_db")
    return root.joinpath(ROBOT_DBC) if profile is None else root.joinpath("bases", f"{profile}.dbc")


def dbc_text(profile: str | None = None) -> str:
    return dbc_path(profile).read_text(encoding="utf-8")


@functools.lru_cache(maxsize=None)
def load_dbc(profile: str | None = None) -> cantools.database.can.Database:
    """One DBC file as cantools reads it (strict: overlapping signals fail here, not on the bus)."""
    return cantools.database.load_string(dbc_text(profile), database_format="dbc", strict=True)


@dataclass(frozen=True)
class BaseConfig:
    """The [base] table: the base's protocol and what the controller must know to speak it."""

    profile: str = field(default="lcnav", metadata={"doc": "lcnav | odrive | agilex"})
    left_node_id: int = field(default=0, metadata={"doc": "odrive: CAN node ID of the left wheel's axis (0-63)"})
    right_node_id: int = field(default=1, metadata={"doc": "odrive: CAN node ID of the right wheel's axis (0-63)"})
    gear_ratio: float = field(default=1.0, metadata={"doc": "odrive: motor turns per wheel turn (> 0)"})
    left_sign: int = field(default=1, metadata={"doc": "odrive: +1 when a positive motor turn drives the left wheel forward, else -1"})
    right_sign: int = field(default=-1, metadata={"doc": "odrive: the same for the right wheel (motors are usually mirrored)"})
    heartbeat_timeout_s: float = field(default=0.35, metadata={"doc": "no heartbeat / system state for this long -> SAFE_STOP"})
    rearm: str = field(default="watchdog", metadata={"doc": "odrive: re-arm an axis after an error: 'watchdog' (only after its "
                                                            "watchdog expired, e.g. after a bus outage) or 'never'"})
    model: str = field(default=agilex.DEFAULT_MODEL,
                       metadata={"doc": "agilex: the base model, for its cycles and its error word: "
                                        + " | ".join(agilex.MODELS)})
    ids: tuple[tuple[str, int], ...] = field(default=(), metadata={"doc": "[base.ids]: lcnav frame name -> 11-bit ID"})

    def id_overrides(self) -> dict[str, int]:
        return dict(self.ids)

    def nodes(self) -> dict[str, int]:
        return {"Left": self.left_node_id, "Right": self.right_node_id}


def _int(where: str, v: Any, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ProfileError(f"{where}: expected an integer, got {v!r}")
    if not lo <= v <= hi:
        raise ProfileError(f"{where}: must be in {lo}..{hi}, got {v!r}")
    return v


def _pos(where: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        raise ProfileError(f"{where}: expected a finite number > 0, got {v!r}")
    return float(v)


def base_from_table(table: Mapping[str, Any] | None, where: str = "base") -> BaseConfig:
    """Validate a [base] table (None: the defaults). Errors name ``where.key``."""
    if table is None:
        return BaseConfig()
    if not isinstance(table, Mapping):
        raise ProfileError(f"{where}: expected a table")
    known = {f.name for f in fields(BaseConfig)}
    vals: dict[str, Any] = {}
    for k, v in table.items():
        w = f"{where}.{k}"
        if k not in known:
            raise ProfileError(f"{w}: unknown key (known: {', '.join(sorted(known))})")
        if k == "profile":
            if v not in BASES:
                raise ProfileError(f"{w}: must be one of {', '.join(BASES)}; got {v!r}")
            vals[k] = v
        elif k in ("left_node_id", "right_node_id"):
            vals[k] = _int(w, v, 0, odrive.NODE_ID_MAX)
        elif k in ("left_sign", "right_sign"):
            if v not in (1, -1) or isinstance(v, bool):
                raise ProfileError(f"{w}: must be 1 or -1, got {v!r}")
            vals[k] = v
        elif k in ("gear_ratio", "heartbeat_timeout_s"):
            vals[k] = _pos(w, v)
        elif k == "model":
            if v not in agilex.MODELS:
                raise ProfileError(f"{w}: unknown AgileX model {v!r}; models: "
                                   + ", ".join(f"{n} ({m.title})" for n, m in agilex.MODELS.items()))
            vals[k] = v
        elif k == "rearm":
            if v not in ("watchdog", "never"):
                raise ProfileError(f"{w}: must be 'watchdog' or 'never'; got {v!r}")
            vals[k] = v
        elif k == "ids":
            if not isinstance(v, Mapping):
                raise ProfileError(f"{w}: expected a table of frame name = ID")
            vals[k] = tuple(sorted((str(n), _int(f"{w}.{n}", i, 0, 0x7FF)) for n, i in v.items()))
    cfg = BaseConfig(**vals)
    if cfg.profile == "odrive" and cfg.left_node_id == cfg.right_node_id:
        raise ProfileError(f"{where}.right_node_id: must differ from left_node_id ({cfg.left_node_id})")
    if cfg.profile == "agilex":
        m = agilex.MODELS[cfg.model]
        least = 3.0 * m.system_state_period_s
        if cfg.heartbeat_timeout_s < least - 1e-9:
            raise ProfileError(f"{where}.heartbeat_timeout_s: {cfg.heartbeat_timeout_s} s is under 3 cycles of the "
                               f"{m.title}'s SYSTEM_STATE ({1000 * m.system_state_period_s:.0f} ms): the controller "
                               f"would stop on a base that is fine; use at least {least:.2f} s")
    build_database(cfg, where)   # refuse a bus where two messages share an ID, naming the key
    return cfg


def _renamed(msg, name: str, frame_id: int):
    m = copy.deepcopy(msg)
    m.name = name
    m.frame_id = frame_id
    return m


@functools.lru_cache(maxsize=32)
def build_database(cfg: BaseConfig = BaseConfig(), where: str = "base") -> cantools.database.can.Database:
    """lcnav's frames (IDs as configured) plus the base protocol's, as one cantools database."""
    robot = load_dbc(None)
    base = load_dbc(cfg.profile)
    own = {m.name: m for m in robot.messages}
    if cfg.profile == "lcnav":
        own.update({m.name: m for m in base.messages})
    overrides = cfg.id_overrides()
    for name in overrides:
        if name not in own:
            raise ProfileError(f"{where}.ids.{name}: not one of lcnav's frames for profile {cfg.profile!r} "
                               f"(known: {', '.join(sorted(own))})")
    messages = [_renamed(m, m.name, overrides.get(m.name, m.frame_id)) for m in own.values()]
    origin = {m.name: f"{where}.ids.{m.name}" if m.name in overrides else f"the default ID of {m.name}"
              for m in messages}
    if cfg.profile == "odrive":
        for axis, node in cfg.nodes().items():
            key = f"{where}.{axis.lower()}_node_id"
            for m in base.messages:
                messages.append(_renamed(m, f"{axis}_{m.name}", odrive.frame_id(node, m.frame_id)))
                origin[f"{axis}_{m.name}"] = f"{key} = {node}"
    elif cfg.profile == "agilex":
        for m in base.messages:
            messages.append(_renamed(m, m.name, m.frame_id))
            origin[m.name] = f"AgileX's fixed ID of {m.name}"
    seen: dict[int, str] = {}
    for m in messages:
        other = seen.get(m.frame_id)
        if other is not None:
            raise ProfileError(f"{origin[m.name]}: ID 0x{m.frame_id:03X} of {m.name} is also {other}'s "
                               f"({origin[other]}); every ID on the bus needs exactly one sender")
        seen[m.frame_id] = m.name
    # A device owns more IDs than the frames we use: an ODrive axis takes every ID of its node's
    # block (node << 5 | 0..31) as a command to itself (and as food for its watchdog); AgileX
    # defines its whole protocol table. None of lcnav's frames may sit there.
    reserved: dict[int, str] = {}
    if cfg.profile == "odrive":
        for axis, node in cfg.nodes().items():
            for cmd in range(32):
                reserved[odrive.frame_id(node, cmd)] = f"the {axis.lower()} ODrive axis (node {node}, IDs " \
                                                       f"0x{node << 5:03X}-0x{(node << 5) | 31:03X}); set by " \
                                                       f"{where}.{axis.lower()}_node_id"
    elif cfg.profile == "agilex":
        for fid in agilex.PROTOCOL_IDS:
            reserved[fid] = "AgileX protocol v2"
    lcnav_frames = {m.name for m in robot.messages}
    for m in messages:
        if m.name in lcnav_frames and m.frame_id in reserved:
            raise ProfileError(f"{origin[m.name]}: ID 0x{m.frame_id:03X} of {m.name} belongs to "
                               f"{reserved[m.frame_id]}")
    return cantools.database.can.Database(messages=messages, nodes=list(robot.nodes) + list(base.nodes),
                                          dbc_specifics=robot.dbc, strict=True)


FRAME_CLASSES = lcnav.FRAMES + odrive.FRAMES + agilex.FRAMES

__all__ = ["BASES", "BaseConfig", "ProfileError", "base_from_table", "build_database", "dbc_path", "dbc_text",
           "load_dbc", "FRAME_CLASSES", "agilex", "lcnav", "odrive"]
