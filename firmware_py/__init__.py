"""Navigation controller: the paper's hybrid limit-cycle controller with Lyapunov gain adaptation.

``firmware_py.core`` is the pure core (the step and what it calls: no clock, no randomness, no I/O,
no CAN); around it the shell: ``node`` (frames in, one step, frames out), ``bases`` (the base
protocols), ``runtime`` (the bus and the scheduler), ``commission``, ``__main__``; ``params`` is the
configuration both read.
"""

from firmware_py.params import ConfigError, ControllerParams, Params, RobotGeometry, load_params
from firmware_py.core.step import ControllerState, Inputs, StepResult, WheelCommand, initial_state, step
from firmware_py.core.telemetry import Event, Mode, Phase, Telemetry

__all__ = [
    "ConfigError", "ControllerParams", "Params", "RobotGeometry", "load_params",
    "ControllerState", "Inputs", "StepResult", "WheelCommand", "initial_state", "step",
    "Event", "Mode", "Phase", "Telemetry",
]
