"""What the controller reports each tick: enough to redraw the paper's Figs. 4-6 and to audit switches."""

from __future__ import annotations

try:
    import cython
except ImportError:  # without Cython: its pure-Python mode's names, doing nothing
    from firmware_py.core import _cython as cython  # type: ignore[no-redef]

import enum



class Mode(enum.IntEnum):
    """Active behaviour (Fig. 3's action selection), plus the two zero-command modes."""

    IDLE = 0                  #: no goal yet: zero command
    ATTRACTION = 1            #: attraction to the target (sec. II-A)
    AVOIDANCE_ATTRACTIVE = 2  #: limit cycle R_c = R_cl - xi
    AVOIDANCE_REPULSIVE = 3   #: limit cycle R_c = R_cl + xi
    GOAL_REACHED = 4          #: d <= R_T: zero command until a new goal
    SAFE_STOP = 5             #: inputs stale or invalid: zero command until fresh valid data
    EVADE = 6                 #: out of a mover's way (the supervisor's escape direction; supervisor.py)


class Phase(enum.IntEnum):
    NONE = 0
    ATTRACTIVE = 1
    REPULSIVE = 2


class Event(enum.IntFlag):
    """The three switch events of sec. III-A that trigger gain adaptation (several may coincide)."""

    NONE = 0
    CONTROLLER_SWITCH = 1   #: attraction <-> avoidance (or back from SAFE_STOP)
    OBSTACLE_SWITCH = 2     #: avoidance moves from one obstacle to another
    PHASE_SWITCH = 4        #: attractive -> repulsive phase
    RECOVERED = 8           #: V back under max(V(t_bs), V_min) after the last switch


class Hold(enum.IntEnum):
    """Why the robot stands still with a goal, as the step sees it (CTRL_PROGRESS ``Hold``): the
    liveness report of issue 31. The first that applies, in the order FAULT, YIELD, HITS, SHAPE,
    TURN, LAW (a cap comes before a turn: the stall turn and an escape's alignment turn because a cap
    holds v at 0)."""

    NONE = 0      #: moving (or no goal)
    FAULT = 1     #: SAFE_STOP: stale or invalid inputs
    YIELD = 2     #: the supervisor: yielding to a mover, or cornered
    TURN = 3      #: turning on the spot, no cap holding (an escape's alignment, the law's v = 0 at a large theta_tilde)
    HITS = 4      #: the speed cap on the raw hits (a surface the model misses, a wall end's continuation)
    SHAPE = 5     #: the speed cap on a fitted shape (``held_by``: its track)
    LAW = 6       #: the control law itself commands (almost) no speed, no cap binding


@cython.dataclasses.dataclass(frozen=True)
@cython.cclass
class Telemetry:
    """One tick's report. Angles in rad, V dimensionless (rad^2), speeds in m/s, rad/s."""

    tick: int
    mode: Mode
    active_obstacle: int   #: track id of the obstacle being orbited, -1 if none
    a: int                 #: direction of avoidance (+1 clockwise, -1 counter-clockwise), 0 if none
    phase: Phase
    theta_tilde: float
    V: float
    k1: float
    V_bs: float            #: V(t_bs) of the most recent switch
    events: Event
    saturated: bool        #: this tick's command was cut by wheel-speed or acceleration limits
    guarantee_void: bool   #: the pending switch cannot be guaranteed to recover within t_min
    d_target_m: float
    v_m_s: float           #: commanded linear speed after saturation
    omega_rad_s: float     #: commanded angular speed after saturation
    x_m: float             #: odometry estimate
    y_m: float
    theta_rad: float
    n_obstacles: int
    #: the pending switch's set-point moved after t_s (perception revised its obstacle, or a new
    #: goal during attraction): the decay of eq. 12 is not what the robot experienced
    setpoint_moved: bool = False
    #: the supervisor's decision (``supervisor.GO``, ``YIELD``, ``EVADE``, ``CORNERED``), the predicted
    #: time to contact with a mover of the command as the control law gave it (s, inf: none within
    #: the horizon), and the number of movers followed
    supervisor: int = 0
    ttc_s: float = float("inf")
    n_movers: int = 0
    #: liveness (issue 31): how long the robot has stayed within ``STILL_RADIUS_M`` of one place with
    #: a goal (s), why it does not move this tick (``Hold``), the track whose shape holds it (-1: none),
    #: and the dead ends met since the goal arrived
    still_s: float = 0.0
    hold: int = 0
    held_by: int = -1
    dead_ends: int = 0
