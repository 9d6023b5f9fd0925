"""AgileX UGV protocol v2 (``agilex.dbc``): motion command, system state, motion state, odometry, mode.

Facts from AgileX's published description and the open ugv_sdk: 500 kbit/s, big-endian signals,
the base ignores motion commands unless in CAN command mode (requested with CTRL_MODE_CONFIG,
confirmed in SYSTEM_STATE.Control_Mode) and stops when no motion command came for 500 ms. The
models differ in their cycles and in their error word: ``MODELS`` (``[base] model``), each with
its source.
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
#: SYSTEM_STATE.Error_Code is one big-endian 16-bit word: the manuals' "byte [4]" is its high byte
#: (bit n of byte 4 is 0x0100 << n), "byte [5]" its low byte (bit n is 0x0001 << n)
ERROR_BATTERY_LOW_FAILURE, ERROR_BATTERY_LOW_WARNING, ERROR_RC_LOST = 0x1, 0x2, 0x4


@dataclass(frozen=True)
class ErrorBit:
    """One bit of a model's Error_Code: its name, whether it stops the robot, and the source."""

    mask: int
    name: str
    stops: bool      #: True: a fault (the controller stops, the base does too); False: a warning, drive on


@dataclass(frozen=True)
class Model:
    """What differs between AgileX bases that speak protocol v2: the cycles and the error word. Only
    differential (skid-steer) bases: the controller commands v and omega; an Ackermann base (Hunter)
    steers by its Steering_Angle, which this controller does not command."""

    name: str
    title: str
    system_state_period_s: float   #: SYSTEM_STATE (0x211), the heartbeat
    motion_state_period_s: float   #: MOTION_STATE (0x221)
    odometry_period_s: float       #: ODOMETRY (0x311)
    errors: tuple[ErrorBit, ...]
    source: str                    #: where the facts are from

    @property
    def warning_bits(self) -> int:
        return sum(b.mask for b in self.errors if not b.stops)

    @property
    def names(self) -> dict[int, str]:
        return {b.mask: b.name for b in self.errors}

    def fault_bits(self, code: int) -> int:
        """The bits of ``code`` that stop the robot: every bit not a known warning (an unknown bit
        is a fault: nothing says it is harmless)."""
        return code & ~self.warning_bits

    def error_names(self, code: int) -> str:
        return flag_names(code, self.names)


_B = ErrorBit
#: ugv_sdk's protocol v2 error word (``agilex_message.h``), the vendor's own host decoder
_UGV_SDK = (_B(0x0001, "BATTERY_UNDER_VOLTAGE_FAILURE", True), _B(0x0002, "BATTERY_UNDER_VOLTAGE_WARNING", False),
            _B(0x0004, "RC_SIGNAL_LOST", True), _B(0x0008, "MOTOR1_COMM_FAILURE", True),
            _B(0x0010, "MOTOR2_COMM_FAILURE", True), _B(0x0020, "MOTOR3_COMM_FAILURE", True),
            _B(0x0040, "MOTOR4_COMM_FAILURE", True), _B(0x0080, "STEERING_ENCODER_FAILURE", True),
            _B(0x0100, "MOTOR_DRIVER_FAILURE", True), _B(0x0200, "HIGH_LEVEL_COMM_FAILURE", True))
MODELS: dict[str, Model] = {m.name: m for m in (
    Model("scout2", "Scout 2.0", 0.1, 0.02, 0.02, _UGV_SDK,
          "cycles: Scout 2.0 user manual, protocol v2 (SYSTEM_STATE 100 ms, MOTION_STATE 20 ms); error word: "
          "ugv_sdk agilex_message.h, which the Hunter 2.0 manual's failure table (same protocol, same 100 ms) "
          "agrees with wherever it defines a bit; ODOMETRY's 20 ms assumed as MOTION_STATE's"),
    Model("tracer", "Tracer / Tracer Mini", 0.02, 0.02, 0.02,
          (_B(0x0001, "BATTERY_UNDER_VOLTAGE_FAILURE", True), _B(0x0002, "BATTERY_UNDER_VOLTAGE_WARNING", False),
           _B(0x0004, "RC_DISCONNECTED", True), _B(0x0200, "EXT_12V_OVERCURRENT", False),
           _B(0x8000, "ANTI_COLLISION_STRIP", True)),
          "Tracer Mini user manual, table 3.1 and its fault description (SYSTEM_STATE 20 ms, MOTION_STATE 20 ms); "
          "ODOMETRY 20 ms assumed"),
    Model("generic", "any other protocol v2 base", 0.02, 0.02, 0.02, _UGV_SDK,
          "ugv_sdk agilex_message.h; 20 ms cycles (the fastest any model's manual gives: a timeout from "
          "them is the strictest)"),
)}
DEFAULT_MODEL = "scout2"
#: the default model's table (what code without a [base] model means)
WARNING_BITS = MODELS[DEFAULT_MODEL].warning_bits
ERROR_NAMES = MODELS[DEFAULT_MODEL].names


def model(name: str) -> Model:
    """The model ``name``; ValueError listing the models otherwise."""
    try:
        return MODELS[name]
    except KeyError:
        raise ValueError(f"unknown AgileX model {name!r} (models: {', '.join(MODELS)})") from None


def error_names(code: int, model_name: str = DEFAULT_MODEL) -> str:
    """The error code's bits by name, as ``model_name`` defines them ('NONE' for 0)."""
    return MODELS[model_name].error_names(code)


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
