"""ODrive CANSimple (``odrive.dbc``): the frames of one axis, instantiated per axis at its node ID.

Facts from ODrive's published protocol description: arbitration ID = node_id << 5 | cmd_id
(node IDs 0-63); little-endian; IEEE float32 positions in motor turns. The axis names used here
are the robot's sides, "Left" and "Right".
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from can_db.frame import Frame, flag_names

AXES = ("Left", "Right")
NODE_ID_MAX = 63

# Axis_State
AXIS_STATE_UNDEFINED, AXIS_STATE_IDLE, AXIS_STATE_CLOSED_LOOP = 0, 1, 8
# Control_Mode / Input_Mode
CONTROL_MODE_VELOCITY = 2
INPUT_MODE_PASSTHROUGH, INPUT_MODE_VEL_RAMP = 1, 2
# Axis_Error bits (firmware 0.6)
ERROR_INITIALIZING = 0x1
ERROR_MISSING_INPUT = 0x40
ERROR_WATCHDOG_TIMER_EXPIRED = 0x1000000
ERROR_ESTOP_REQUESTED = 0x2000000
ERROR_SPINOUT_DETECTED = 0x4000000
ERROR_NAMES = {0x1: "INITIALIZING", 0x2: "SYSTEM_LEVEL", 0x4: "TIMING_ERROR", 0x8: "MISSING_ESTIMATE",
               0x10: "BAD_CONFIG", 0x20: "DRV_FAULT", 0x40: "MISSING_INPUT", 0x100: "DC_BUS_OVER_VOLTAGE",
               0x200: "DC_BUS_UNDER_VOLTAGE", 0x400: "DC_BUS_OVER_CURRENT", 0x800: "DC_BUS_OVER_REGEN_CURRENT",
               0x1000: "CURRENT_LIMIT_VIOLATION", 0x2000: "MOTOR_OVER_TEMP", 0x4000: "INVERTER_OVER_TEMP",
               0x8000: "VELOCITY_LIMIT_VIOLATION", 0x10000: "POSITION_LIMIT_VIOLATION",
               0x1000000: "WATCHDOG_TIMER_EXPIRED", 0x2000000: "ESTOP_REQUESTED", 0x4000000: "SPINOUT_DETECTED",
               0x8000000: "BRAKE_RESISTOR_DISARMED", 0x10000000: "THERMISTOR_DISCONNECTED",
               0x40000000: "CALIBRATION_ERROR"}
STATE_NAMES = {0: "UNDEFINED", 1: "IDLE", 2: "STARTUP_SEQUENCE", 3: "FULL_CALIBRATION_SEQUENCE",
               4: "MOTOR_CALIBRATION", 6: "ENCODER_INDEX_SEARCH", 7: "ENCODER_OFFSET_CALIBRATION",
               8: "CLOSED_LOOP_CONTROL", 9: "LOCKIN_SPIN", 10: "ENCODER_DIR_FIND", 11: "HOMING"}


def error_names(code: int) -> str:
    """'WATCHDOG_TIMER_EXPIRED|MISSING_INPUT' for an Axis_Error value ('NONE' for 0)."""
    return flag_names(code, ERROR_NAMES)


def frame_id(node_id: int, cmd_id: int) -> int:
    return (node_id << 5) | cmd_id


@dataclass(frozen=True)
class OdHeartbeat(Frame):
    axis: str
    axis_error: int
    axis_state: int
    procedure_result: int = 0
    trajectory_done: int = 0
    MESSAGE: ClassVar[str] = "{axis}_Heartbeat"
    KEYS: ClassVar[tuple[str, ...]] = ("axis",)
    SIGNALS: ClassVar[dict[str, str]] = {"axis_error": "Axis_Error", "axis_state": "Axis_State",
                                         "procedure_result": "Procedure_Result",
                                         "trajectory_done": "Trajectory_Done_Flag"}


@dataclass(frozen=True)
class OdError(Frame):
    axis: str
    active_errors: int
    disarm_reason: int = 0
    MESSAGE: ClassVar[str] = "{axis}_Get_Error"
    KEYS: ClassVar[tuple[str, ...]] = ("axis",)
    SIGNALS: ClassVar[dict[str, str]] = {"active_errors": "Active_Errors", "disarm_reason": "Disarm_Reason"}


@dataclass(frozen=True)
class OdSetAxisState(Frame):
    axis: str
    requested_state: int
    MESSAGE: ClassVar[str] = "{axis}_Set_Axis_State"
    KEYS: ClassVar[tuple[str, ...]] = ("axis",)
    SIGNALS: ClassVar[dict[str, str]] = {"requested_state": "Axis_Requested_State"}


@dataclass(frozen=True)
class OdEncoderEstimates(Frame):
    axis: str
    pos_rev: float
    vel_rev_s: float
    MESSAGE: ClassVar[str] = "{axis}_Get_Encoder_Estimates"
    KEYS: ClassVar[tuple[str, ...]] = ("axis",)
    SIGNALS: ClassVar[dict[str, str]] = {"pos_rev": "Pos_Estimate", "vel_rev_s": "Vel_Estimate"}


@dataclass(frozen=True)
class OdSetControllerMode(Frame):
    axis: str
    control_mode: int
    input_mode: int
    MESSAGE: ClassVar[str] = "{axis}_Set_Controller_Mode"
    KEYS: ClassVar[tuple[str, ...]] = ("axis",)
    SIGNALS: ClassVar[dict[str, str]] = {"control_mode": "Control_Mode", "input_mode": "Input_Mode"}


@dataclass(frozen=True)
class OdSetInputVel(Frame):
    axis: str
    vel_rev_s: float
    torque_ff_nm: float = 0.0
    MESSAGE: ClassVar[str] = "{axis}_Set_Input_Vel"
    KEYS: ClassVar[tuple[str, ...]] = ("axis",)
    SIGNALS: ClassVar[dict[str, str]] = {"vel_rev_s": "Input_Vel", "torque_ff_nm": "Input_Torque_FF"}


@dataclass(frozen=True)
class OdClearErrors(Frame):
    axis: str
    identify: int = 0
    MESSAGE: ClassVar[str] = "{axis}_Clear_Errors"
    KEYS: ClassVar[tuple[str, ...]] = ("axis",)
    SIGNALS: ClassVar[dict[str, str]] = {"identify": "Identify"}


FRAMES = (OdHeartbeat, OdError, OdSetAxisState, OdEncoderEstimates, OdSetControllerMode, OdSetInputVel, OdClearErrors)
