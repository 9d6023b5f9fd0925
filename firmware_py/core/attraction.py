"""Attraction to the target (eqs. 2-6).

With the OCR fixed, eq. 4 reads theta_tilde = atan2(y_T - y, x_T - x) - theta, wrapped to ]-pi, pi],
and eq. 6 gives d(theta_tilde)/dt = omega_r - omega with omega_r = v sin(theta_tilde) / d.
"""

from __future__ import annotations

import math

from firmware_py.core.geometry import Pose, wrap_angle


def target_distance(pose: Pose, x_t: float, y_t: float) -> float:
    """d of eq. 3."""
    return math.hypot(x_t - pose.x, y_t - pose.y)


def theta_tilde_attraction(pose: Pose, x_t: float, y_t: float) -> float:
    """theta_tilde of eq. 4 in ]-pi, pi]."""
    return wrap_angle(math.atan2(y_t - pose.y, x_t - pose.x) - pose.theta)


def omega_r_attraction(v_m_s: float, theta_tilde: float, d_m: float) -> float:
    """omega_r = v sin(theta_tilde) / d (eq. 6): the set-point's own rotation rate as the robot moves."""
    return v_m_s * math.sin(theta_tilde) / d_m if d_m > 0.0 else 0.0
