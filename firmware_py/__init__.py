"""Navigation controller: the paper's hybrid limit-cycle controller with Lyapunov gain adaptation.

The core (every module but a future runtime) is pure: no clock, no randomness, no I/O, no CAN.
"""

from firmware_py.params import ConfigError, ControllerParams, Params, RobotGeometry, load_params
from firmware_py.step import ControllerState, Inputs, StepResult, WheelCommand, initial_state, step
from firmware_py.telemetry import Event, Mode, Phase, Telemetry

__all__ = [
    "ConfigError", "ControllerParams", "Params", "RobotGeometry", "load_params",
    "ControllerState", "Inputs", "StepResult", "WheelCommand", "initial_state", "step",
    "Event", "Mode", "Phase", "Telemetry",
]
