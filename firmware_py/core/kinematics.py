"""Differential-drive wheel kinematics with curvature-preserving saturation and acceleration limits."""

from __future__ import annotations

from firmware_py.params import RobotGeometry


def to_wheels(v_m_s: float, omega_rad_s: float, robot: RobotGeometry) -> tuple[float, float]:
    """(v, omega) -> (left, right) wheel speeds in rad/s."""
    half = 0.5 * robot.track_width_m * omega_rad_s
    return (v_m_s - half) / robot.wheel_radius_m, (v_m_s + half) / robot.wheel_radius_m


def from_wheels(w_left: float, w_right: float, robot: RobotGeometry) -> tuple[float, float]:
    """(left, right) wheel speeds in rad/s -> (v, omega)."""
    r = robot.wheel_radius_m
    return 0.5 * r * (w_left + w_right), r * (w_right - w_left) / robot.track_width_m


def limit(w_left: float, w_right: float, prev: tuple[float, float], period_s: float,
          robot: RobotGeometry) -> tuple[float, float, bool]:
    """Apply the wheel-speed limit, then the acceleration limit; report whether either cut.

    Speed: both wheels are scaled by one factor, so omega / v (the path's curvature) is kept and
    the robot stays on the path it was asked to follow, only slower. Acceleration: the change from
    the previous command is scaled by one factor, so the command moves straight towards the
    requested one in wheel-speed space.
    """
    w_max = robot.max_wheel_speed_rad_s
    peak = max(abs(w_left), abs(w_right))
    saturated = False
    if peak > w_max:
        s = w_max / peak
        w_left, w_right = w_left * s, w_right * s
        saturated = True
    dl, dr = w_left - prev[0], w_right - prev[1]
    step_max = robot.max_wheel_accel_rad_s2 * period_s
    dpeak = max(abs(dl), abs(dr))
    if dpeak > step_max:
        s = step_max / dpeak
        w_left, w_right = prev[0] + dl * s, prev[1] + dr * s
        saturated = True
    return w_left, w_right, saturated
