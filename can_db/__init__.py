"""The CAN database: the single contract between the controller and the base (``robot.dbc``).

``load_database()`` reads the DBC shipped as package data (so an installed wheel works); ``codec``
has typed encode/decode with AUTOSAR E2E (profile 2) protection and checking; ``busload`` the
worst-case bus-load report (``python -m can_db busload``).
"""

from __future__ import annotations

import functools
from importlib import resources

import cantools

DBC_NAME = "robot.dbc"


def dbc_text() -> str:
    return resources.files(__package__).joinpath(DBC_NAME).read_text(encoding="utf-8")


@functools.lru_cache(maxsize=1)
def load_database() -> cantools.database.can.Database:
    """The parsed DBC (strict: overlapping signals or bad layouts fail here, not on the bus)."""
    return cantools.database.load_string(dbc_text(), database_format="dbc", strict=True)


__all__ = ["DBC_NAME", "dbc_text", "load_database"]
