"""The tables of a params file that describe the bus, shared by the controller and the plant.

``[base]`` (``can_db.bases.BaseConfig``: the base's protocol, node IDs, lcnav's frame IDs) and
``[security]`` (``can_db.secoc.SecurityConfig``: the key). The controller reads the whole file
(``firmware_py.params``); the plant, which has its own [robot], reads only these two from it.
"""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path
from typing import Any

from can_db import files
from can_db.files import CutMessage
from can_db.bases import BaseConfig, ProfileError, base_from_table
from can_db.secoc import SecurityConfig, SecurityError, security_from_table


#: ros2_control's diff_drive_controller names for a [robot] key (metres, as there), accepted for ours
#: in a params file and a scenario so an existing robot description can be copied in. Its
#: ``cmd_vel_timeout`` has no controller-side key: it is the base's command watchdog (README,
#: "Scenario format").
ROS2_CONTROL_NAMES: dict[str, str] = {"wheel_separation": "track_width_m", "wheel_radius": "wheel_radius_m"}


def ros2_control_names(table: Any, where: str) -> Any:
    """``table`` with ros2_control's names replaced by ours; a key given under both names is an
    error (``ValueError``, naming both). A non-table is returned as it is, for the caller to refuse."""
    if not isinstance(table, dict) or not any(k in table for k in ROS2_CONTROL_NAMES):
        return table
    out: dict[str, Any] = {}
    for k, v in table.items():
        ours = ROS2_CONTROL_NAMES.get(k)
        if ours is not None and ours in table:
            raise ValueError(f"{where}.{k}: ros2_control's name for {where}.{ours}, which is also given: give one")
        out[ours or k] = v
    return out


class BusConfigError(CutMessage, ValueError):
    """The file cannot be read, or its [base] / [security] table is bad; names the file and key."""


def base_table(cfg: BaseConfig) -> dict[str, Any]:
    """``cfg`` as a [base] table (to override single keys, e.g. the profile from --base)."""
    t = {f.name: getattr(cfg, f.name) for f in fields(cfg) if f.name != "ids"}
    t["ids"] = dict(cfg.ids)
    return t


def read_toml(path: str | Path, error: type[Exception] = ValueError) -> dict[str, Any]:
    """A TOML file's tables; ``error`` (naming the file) when it cannot be read or parsed, is not a
    regular file, is too large or nests too deep (``can_db.files``)."""
    return files.read_toml(path, error, "params file")


def load_bus_config(path: str | Path) -> tuple[BaseConfig, SecurityConfig]:
    p = Path(path)
    data = read_toml(p, BusConfigError)
    try:
        return (base_from_table(data.get("base"), "base"),
                security_from_table(data.get("security"), "security", relative_to=p.parent))
    except (ProfileError, SecurityError) as e:
        raise BusConfigError(f"{p}: {e}") from None
