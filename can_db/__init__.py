"""The CAN database: the contract between the controller and the base.

``robot.dbc`` (package data) has lcnav's own frames; ``bases/<profile>.dbc`` each base protocol
(``can_db.bases``). ``load_database()`` is the default bus (profile lcnav, default IDs);
``can_db.bases.build_database(cfg)`` any other. ``codec`` has typed encode/decode with AUTOSAR E2E
(profile 2); ``link`` the guarded bus edge both nodes share; ``busload`` the worst-case bus-load report.
"""

from __future__ import annotations

import functools

import cantools

DBC_NAME = "robot.dbc"


def dbc_text() -> str:
    from can_db.bases import dbc_text as _text
    return _text(None)


@functools.lru_cache(maxsize=1)
def load_database() -> cantools.database.can.Database:
    """The default bus: lcnav's frames and the lcnav base protocol, default IDs."""
    from can_db.bases import BaseConfig, build_database
    return build_database(BaseConfig())


__all__ = ["DBC_NAME", "dbc_text", "load_database"]
