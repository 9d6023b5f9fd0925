"""lcnav's own base protocol (``lcnav.dbc``): wheel-speed commands, encoder counters, the base's heartbeat."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from can_db.frame import Frame

ENCODER_BITS = 24         #: the ENCODERS frame carries the low 24 bits of the base's counters
ENCODER_MASK = (1 << ENCODER_BITS) - 1

#: BASE_STATUS.State
STATE_RUNNING, STATE_CMD_TIMEOUT, STATE_COLLISION, STATE_ENDED, STATE_CMD_REJECTED, STATE_WATCHDOG, STATE_LATCHED = range(7)


@dataclass(frozen=True)
class WheelCmd(Frame):
    left_rad_s: float
    right_rad_s: float
    tick: int = 0
    enc_counter_used: int = 0
    counter: int = 0
    MESSAGE: ClassVar[str] = "WHEEL_CMD"
    SIGNALS: ClassVar[dict[str, str]] = {"left_rad_s": "WheelLeft", "right_rad_s": "WheelRight", "tick": "Tick",
                                         "enc_counter_used": "EncCounterUsed", "counter": "Counter"}


@dataclass(frozen=True)
class Encoders(Frame):
    ticks_left: int
    ticks_right: int
    counter: int = 0
    MESSAGE: ClassVar[str] = "ENCODERS"
    SIGNALS: ClassVar[dict[str, str]] = {"ticks_left": "TicksLeft", "ticks_right": "TicksRight", "counter": "Counter"}


@dataclass(frozen=True)
class BaseStatus(Frame):
    state: int
    cmd_timeouts: int = 0
    e2e_errors: int = 0
    tick: int = 0
    counter: int = 0
    MESSAGE: ClassVar[str] = "BASE_STATUS"
    SIGNALS: ClassVar[dict[str, str]] = {"state": "State", "cmd_timeouts": "CmdTimeouts", "e2e_errors": "E2EErrors",
                                         "tick": "Tick", "counter": "Counter"}


FRAMES = (WheelCmd, Encoders, BaseStatus)
