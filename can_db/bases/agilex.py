"""AgileX UGV protocol v2 (``agilex.dbc``): motion command, system state, motion state, odometry, mode.

Facts from AgileX's published description and the open ugv_sdk: 500 kbit/s, big-endian signals,
the base ignores motion commands unless in CAN command mode (requested with CTRL_MODE_CONFIG,
confirmed in SYSTEM_STATE.Control_Mode) and stops when no motion command came for 500 ms.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from can_db.frame import Frame, flag_names

BITRATE = 500000
#: every ID the protocol defines (control, feedback, sensors, query/config groups), not only those we use
PROTOCOL_IDS = frozenset([0x111, 0x121, 0x131, 0x141, 0x211, 0x221, 0x231, 0x241, *range(0x251, 0x259),
                          *range(0x261, 0x269), 0x271, 0x281, 0x291, 0x311, 0x321, 0x322, 0x323, 0x331,
                          *range(0x341, 0x349), *range(0x351, 0x355), 0x361, 0x362, 0x411, 0x41A, 0x421, 0x431,
                          0x43A, 0x441])
COMMAND_TIMEOUT_S = 0.5
MODE_STANDBY, MODE_CAN_COMMAND = 0, 1
VEHICLE_NORMAL, VEHICLE_ESTOP, VEHICLE_EXCEPTION = 0, 1, 2
ERROR_BATTERY_LOW_FAILURE, ERROR_BATTERY_LOW_WARNING, ERROR_RC_LOST = 0x1, 0x2, 0x4
#: error bits that are warnings (the base keeps driving); any other bit is a fault
WARNING_BITS = ERROR_BATTERY_LOW_WARNING
ERROR_NAMES = {0x1: "BATTERY_UNDER_VOLTAGE_FAILURE", 0x2: "BATTERY_UNDER_VOLTAGE_WARNING", 0x4: "RC_SIGNAL_LOST",
               0x100: "MOTOR1_COMM_FAILURE", 0x200: "MOTOR2_COMM_FAILURE", 0x400: "MOTOR3_COMM_FAILURE",
               0x800: "MOTOR4_COMM_FAILURE"}


def error_names(code: int) -> str:
    """The error code's bits by name ('NONE' for 0)."""
    return flag_names(code, ERROR_NAMES)


@dataclass(frozen=True)
class AgxMotionCommand(Frame):
    linear_m_s: float
    angular_rad_s: float
    lateral_m_s: float = 0.0
    steering_rad: float = 0.0
    MESSAGE: ClassVar[str] = "MOTION_COMMAND"
    SIGNALS: ClassVar[dict[str, str]] = {"linear_m_s": "Linear_Velocity", "angular_rad_s": "Angular_Velocity",
                                         "lateral_m_s": "Lateral_Velocity", "steering_rad": "Steering_Angle"}


@dataclass(frozen=True)
class AgxSystemState(Frame):
    vehicle_state: int
    control_mode: int
    battery_v: float = 0.0
    error_code: int = 0
    count: int = 0
    MESSAGE: ClassVar[str] = "SYSTEM_STATE"
    SIGNALS: ClassVar[dict[str, str]] = {"vehicle_state": "Vehicle_State", "control_mode": "Control_Mode",
                                         "battery_v": "Battery_Voltage", "error_code": "Error_Code", "count": "Count"}


@dataclass(frozen=True)
class AgxMotionState(Frame):
    linear_m_s: float
    angular_rad_s: float
    lateral_m_s: float = 0.0
    steering_rad: float = 0.0
    MESSAGE: ClassVar[str] = "MOTION_STATE"
    SIGNALS: ClassVar[dict[str, str]] = {"linear_m_s": "Linear_Velocity", "angular_rad_s": "Angular_Velocity",
                                         "lateral_m_s": "Lateral_Velocity", "steering_rad": "Steering_Angle"}


@dataclass(frozen=True)
class AgxOdometry(Frame):
    left_mm: int
    right_mm: int
    MESSAGE: ClassVar[str] = "ODOMETRY"
    SIGNALS: ClassVar[dict[str, str]] = {"left_mm": "Left_Wheel", "right_mm": "Right_Wheel"}


@dataclass(frozen=True)
class AgxCtrlModeConfig(Frame):
    mode: int
    MESSAGE: ClassVar[str] = "CTRL_MODE_CONFIG"
    SIGNALS: ClassVar[dict[str, str]] = {"mode": "Mode"}


@dataclass(frozen=True)
class AgxStateReset(Frame):
    error_clear: int = 0
    MESSAGE: ClassVar[str] = "STATE_RESET"
    SIGNALS: ClassVar[dict[str, str]] = {"error_clear": "Error_Clear"}


FRAMES = (AgxMotionCommand, AgxSystemState, AgxMotionState, AgxOdometry, AgxCtrlModeConfig, AgxStateReset)
