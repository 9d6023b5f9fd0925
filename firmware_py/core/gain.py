"""Adaptation of k1 at each switch (sec. III-A, eqs. 15-17), plus the discrete-time-exact variant.

Continuous time (``"paper"``): V(t) = V(t_s) e^{-2 k1 (t - t_s)}, so recovering V(t_bs) (or V_min
when V(t_bs) < V_min, eq. 17) within t_min = epsilon / v_max needs
k1 = ln(V_target / V(t_s)) / (-2 t_min)  (eq. 16). At sampling period T with the command held
between ticks the unsaturated loop is theta_tilde_{k+1} = (1 - k1 T) theta_tilde_k, so
V(t_s + n T) = (1 - k1 T)^{2n} V(t_s): eq. 16's k1 is only right when k1 T << 1, oscillates when
k1 T > 1 and diverges when k1 T > 2 (a large jump with a small t_min gives that easily).

``"discrete"`` picks k1 with (1 - k1 T)^{2n} V(t_s) <= design_ratio * V_target,
n = floor((t_min - lag_margin) / T) (at least 1), never below k1_nominal and never with k1 T >= 1
(capped at k1T_max): when the cap binds, recovery within t_min cannot be promised and the telemetry
says so. Three margins for what the sampled kinematic model leaves out:
- ``lag_margin_s``: the wheels follow the command with a lag (a first-order lag of time constant
  tau delays the decay by about tau), so a k1 designed to land exactly on t_min lands late;
- n is rounded *down*: rounded up, at 10 Hz (t_min 0.375 s) the design landed on tick 4 = 0.4 s
  and the lag moved it to tick 5 = 0.5 s, one tick past t_min + T;
- ``design_ratio``: the model theta_tilde_{k+1} = (1 - k1 T) theta_tilde_k ignores how the
  set-point turns within a period (omega_r is held) and the odometry's own error; for a small jump
  (V(t_s) = 2 V_min) k1 stays near nominal and those, not k1, decided the recovery (5 of 248 late
  at 100 Hz in 200 worlds). Designing for half the target leaves them a factor 2 of V.

The wheels' carry-over (``wheel_lag_s``, tau): over the period after a switch the wheels still
leave the previous command, w(t) = u + (w0 - u) e^{-t/tau}, so the heading turns by
omega_k T + (omega_w - omega_k) g, g = tau (1 - e^{-T/tau}), omega_w the turn rate the wheels had
at t_s. With omega_k = omega_r + k1 theta_tilde (eq. 9) the first period is
theta_tilde_{k+1} = theta_tilde_k (1 - k1 (T - g)) - (omega_w - omega_r) g, the others as above.
After a saturated command omega_w is far from omega_r: at 20 Hz (g = 18 ms) a 1.6 rad/s step put
0.03 rad into theta_tilde in one period, a small switch's V doubled and 38 of 17,067 switches in
3216 hard worlds came one or two ticks late, every one after such a step. ``adapt`` takes omega_w
and designs k1 for that first period too; with omega_w = omega_r (or tau = 0) it is the model above.
"""

from __future__ import annotations

try:
    import cython
except ImportError:  # without Cython: its pure-Python mode's names, doing nothing
    from firmware_py.core import _cython as cython  # type: ignore[no-redef]

import math

from firmware_py.params import ControllerParams


@cython.dataclasses.dataclass(frozen=True)
@cython.cclass
class GainState:
    """The Lyapunov bookkeeping of the switches (``ControllerState.gain``): the gain in force and the
    latest switch's pending guarantee."""

    k1: float
    V_prev: float = 0.0      #: V at the previous tick
    V_bs: float = 0.0        #: V(t_bs) of the latest switch
    V_target: float = 0.0    #: max(V(t_bs), V_min) the latest switch must get back under
    recovering: bool = False
    guarantee_void: bool = False   #: the latest switch's guarantee no longer holds
    #: the latest switch's set-point: (shape, R_c, a) of its obstacle, or None for the target
    sp_ref: tuple | None = None
    moved: bool = False      #: the latest switch's set-point moved after t_s


@cython.dataclasses.dataclass(frozen=True)
@cython.cclass
class Adaptation:
    k1: float
    V_target: float       #: max(V(t_bs), V_min): what V must get back under
    feasible: bool        #: False when the chosen k1 cannot meet the deadline (cap or formula)


def steps_within(t_min_s: float, period_s: float) -> int:
    """n = ceil(t_min / T), at least one tick (with a tolerance for t_min an exact multiple of T)."""
    return max(1, math.ceil(t_min_s / period_s - 1e-9))


def k1_paper(V_bs: float, V_s: float, V_min: float, t_min_s: float) -> float:
    """Eq. 16 (V_bs >= V_min) or eq. 17 (V_bs < V_min); only meaningful when V_s > V_target."""
    return math.log(max(V_bs, V_min) / V_s) / (-2.0 * t_min_s)


def k1_discrete(V_target: float, V_s: float, n: int, period_s: float) -> float:
    """Smallest k1 with (1 - k1 T)^{2n} V_s <= V_target (the sampled-data counterpart of eq. 16)."""
    return (1.0 - (V_target / V_s) ** (1.0 / (2 * n))) / period_s


def nominal_k1(c: ControllerParams, period_s: float) -> float:
    """k1 between switches; ``"discrete"`` also keeps it below the k1 T bound."""
    return min(c.k1_nominal, c.k1T_max / period_s) if c.gain == "discrete" else c.k1_nominal


def design_steps(t_min_s: float, lag_margin_s: float, period_s: float) -> int:
    """n the discrete gain designs for: whole periods within t_min - lag_margin, at least one."""
    return max(1, math.floor((t_min_s - lag_margin_s) / period_s + 1e-9))


def carry_s(wheel_lag_s: float, period_s: float) -> float:
    """g = tau (1 - e^{-T/tau}): how much of a period's turn still follows the previous command."""
    return wheel_lag_s * (1.0 - math.exp(-period_s / wheel_lag_s)) if wheel_lag_s > 0.0 else 0.0


def theta_after(k1: float, theta_s: float, n: int, period_s: float, g_s: float, b_rad: float) -> float:
    """theta_tilde n periods after the switch: the first with the wheels' carry-over b, then eq. 9 sampled."""
    return (1.0 - k1 * period_s) ** (n - 1) * (theta_s * (1.0 - k1 * (period_s - g_s)) - b_rad)


def k1_discrete_lag(theta_goal: float, theta_s: float, n: int, period_s: float, g_s: float, b_rad: float,
                    k1_lo: float, k1_hi: float) -> float:
    """Smallest k1 in [k1_lo, k1_hi] with |theta_after(k1)| <= theta_goal (k1_hi when none).

    A fixed grid then bisection: deterministic, no tolerance on the clock, 64 + 40 evaluations
    (only at a switch). |theta_after| need not be monotone in k1 (a carry-over that helps makes
    it cross zero), so the grid finds the first k1 that meets the goal, not just any.
    """
    def ok(k1: float) -> bool:
        return abs(theta_after(k1, theta_s, n, period_s, g_s, b_rad)) <= theta_goal

    if ok(k1_lo):
        return k1_lo
    lo, steps = k1_lo, 64
    for i in range(1, steps + 1):
        hi = k1_lo + (k1_hi - k1_lo) * i / steps
        if ok(hi):
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                lo, hi = (lo, mid) if ok(mid) else (mid, hi)
            return hi
        lo = hi
    return k1_hi


def adapt(c: ControllerParams, V_bs: float, V_s: float, t_min_s: float, period_s: float,
          theta_s: float | None = None, omega_w_minus_r: float = 0.0) -> Adaptation:
    """k1 to apply from the switch at t_s on; ``feasible`` is judged against t_min itself.

    ``theta_s`` (theta_tilde at t_s) and ``omega_w_minus_r`` (the wheels' turn rate at t_s minus
    the set-point's rate, rad/s): with both the discrete gain also designs for the wheels'
    carry-over over the first period (``c.wheel_lag_s``); without them it is the lag-free model.
    """
    V_target = max(V_bs, c.V_min)
    k1_nom = nominal_k1(c, period_s)
    n = steps_within(t_min_s, period_s)
    n_design = design_steps(t_min_s, c.lag_margin_s, period_s)
    g = carry_s(c.wheel_lag_s, period_s) if theta_s is not None else 0.0
    b = omega_w_minus_r * g
    k1_hi = c.k1T_max / period_s
    if c.gain == "discrete" and g > 0.0 and theta_s is not None and V_s > V_target:
        goal = math.sqrt(2.0 * c.design_ratio * V_target)
        k1 = k1_discrete_lag(goal, theta_s, n_design, period_s, g, b, k1_nom, k1_hi)
        feasible = abs(theta_after(k1, theta_s, n, period_s, g, b)) <= math.sqrt(2.0 * V_target) * (1.0 + 1e-9)
        return Adaptation(k1, V_target, feasible)
    if c.gain == "constant" or V_s <= V_target:
        k1 = k1_nom
    elif c.gain == "paper":
        k1 = k1_paper(V_bs, V_s, c.V_min, t_min_s)
    else:
        k1 = min(max(k1_discrete(c.design_ratio * V_target, V_s, n_design, period_s), k1_nom), k1_hi)
    feasible = V_s <= V_target or (1.0 - k1 * period_s) ** (2 * n) * V_s <= V_target * (1.0 + 1e-9)
    return Adaptation(k1, V_target, feasible)
