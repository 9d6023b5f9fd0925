"""Differential-drive base: first-order-lag wheel actuators with saturation, exact integration at a
sub-step, quantised wrapping encoders, range sensors and collision detection.

Integration: over each sub-step h the wheel speed follows w(t) = u + (w0 - u) e^{-t/tau} exactly; the
wheel angle advances by its exact integral, and the pose by the exact arc for the resulting mean
(v, omega). The only approximation is holding (v, omega) constant within a sub-step.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

from plant_sim.world import World


def _default_ring() -> tuple[tuple[float, float, float], ...]:
    return tuple((0.2 * math.cos(2 * math.pi * i / 16), 0.2 * math.sin(2 * math.pi * i / 16), 2 * math.pi * i / 16)
                 for i in range(16))


@dataclass(frozen=True)
class PlantParams:
    """The simulated base's true properties (the controller only has its own beliefs about them)."""

    wheel_radius_m: float = 0.05
    track_width_m: float = 0.30
    ticks_per_rev: int = 4096
    robot_radius_m: float = 0.20
    max_wheel_speed_rad_s: float = 12.0
    #: the controller's acceleration limit; accepted here so one [robot] table serves both sides.
    #: The simulated base itself is limited by its actuator lag (actuator_tau_s), not by a ramp.
    max_wheel_accel_rad_s2: float = 200.0
    beam_max_range_m: float = 2.0
    sensor_poses: tuple[tuple[float, float, float], ...] = field(default_factory=_default_ring)
    actuator_tau_s: float = 0.02        #: wheel-speed loop time constant
    substep_s: float = 0.0025           #: integration sub-step
    range_resolution_m: float = 0.001   #: range readings are quantised to this
    range_noise_std_m: float = 0.0      #: Gaussian range noise sigma on each echo (seeded by noise_seed)
    range_dropout_p: float = 0.0        #: probability that a beam's echo is lost (reads "no echo"; seeded)
    encoder_offset_ticks: int = 0       #: initial counter value (set near 2**32 to exercise wrap)
    noise_seed: int = 0


#: a robot slower than this (|v|, m/s) is at rest when something touches it: the contact was the
#: mover's doing (passive motion safety), not the robot's
AT_REST_M_S = 0.02


@dataclass(frozen=True)
class Contact:
    """The first touch between the robot and a surface: when, with what, and who was moving."""

    t_s: float
    mover: int | None            #: the mover's index in the scenario, None for a static obstacle or wall
    robot_speed_m_s: float       #: |v| of the robot's true motion at that instant
    mover_speed_m_s: float       #: the mover's speed then (0 for a static surface)
    x_m: float
    y_m: float

    @property
    def robot_at_rest(self) -> bool:
        return abs(self.robot_speed_m_s) <= AT_REST_M_S

    def as_dict(self) -> dict:
        return {"t_s": round(self.t_s, 6), "mover": self.mover, "robot_speed_m_s": round(self.robot_speed_m_s, 6),
                "mover_speed_m_s": round(self.mover_speed_m_s, 6), "robot_at_rest": self.robot_at_rest,
                "x_m": round(self.x_m, 6), "y_m": round(self.y_m, 6)}


@dataclass
class PlantState:
    x: float
    y: float
    theta: float
    w_left: float = 0.0     #: actual wheel speeds, rad/s
    w_right: float = 0.0
    angle_left: float = 0.0  #: cumulative wheel angles, rad
    angle_right: float = 0.0
    t: float = 0.0


class Plant:
    """The simulated robot in its world. Mutable: it is the physical thing, not the controller."""

    def __init__(self, params: PlantParams, world: World, x: float, y: float, theta: float):
        self.params = params
        self.world = world
        self.state = PlantState(x, y, theta)
        self._rng = random.Random(params.noise_seed)
        self._cmd = (0.0, 0.0)
        #: the first contact with a mover (checked at every sub-step: a person at 1.5 m/s moves 7.5 cm
        #: in a 20 Hz period) and the smallest gap to any mover so far
        self.mover_contact: Contact | None = None
        self.min_mover_clearance_m = math.inf
        #: the closest each mover came (gap between the discs, m), checked at every sub-step
        self.mover_min_gaps = [math.inf] * len(world.movers)

    def command(self, w_left_rad_s: float, w_right_rad_s: float) -> None:
        """Set the wheel-speed set-points; the base clamps them to its limits."""
        m = self.params.max_wheel_speed_rad_s
        self._cmd = (max(-m, min(m, w_left_rad_s)), max(-m, min(m, w_right_rad_s)))

    def advance(self, duration_s: float) -> None:
        """Integrate the physics for ``duration_s`` under the current set-points."""
        p, s = self.params, self.state
        n = max(1, math.ceil(duration_s / p.substep_s - 1e-9))
        h = duration_s / n
        if p.actuator_tau_s > 0.0:
            e = math.exp(-h / p.actuator_tau_s)
            avg = p.actuator_tau_s / h * (1.0 - e)
        else:
            e, avg = 0.0, 0.0
        ul, ur = self._cmd
        r, b = p.wheel_radius_m, p.track_width_m
        # the state in locals over the substeps (the same arithmetic as on its attributes: this runs
        # period / substep_s times a tick), and each trigonometric value computed once
        wl, wr, al, ar, x, y, th = s.w_left, s.w_right, s.angle_left, s.angle_right, s.x, s.y, s.theta
        sin, cos = math.sin, math.cos
        movers = self.world.movers
        t0 = s.t
        for i in range(n):
            ml = ul + (wl - ul) * avg
            mr = ur + (wr - ur) * avg
            wl = ul + (wl - ul) * e
            wr = ur + (wr - ur) * e
            al += ml * h
            ar += mr * h
            v = 0.5 * r * (ml + mr)
            w = r * (mr - ml) / b
            dth = w * h
            s1, c1 = sin(th + dth), cos(th + dth)
            if abs(dth) < 1e-9:
                mid = th + 0.5 * dth
                x += v * h * cos(mid)
                y += v * h * sin(mid)
            else:
                rad = v / w
                x += rad * (s1 - sin(th))
                y -= rad * (c1 - cos(th))
            th = math.atan2(s1, c1)
            if movers:
                self._check_movers(x, y, v, t0 + (i + 1) * h)
        s.w_left, s.w_right, s.angle_left, s.angle_right, s.x, s.y, s.theta = wl, wr, al, ar, x, y, th
        s.t += duration_s

    def _check_movers(self, x: float, y: float, v: float, t_s: float) -> None:
        rr = self.params.robot_radius_m
        gap, which = math.inf, -1
        gaps = self.mover_min_gaps
        for i, m in enumerate(self.world.movers):
            mx, my, _, _ = m.at(t_s)
            g = math.hypot(x - mx, y - my) - m.radius - rr
            if g < gaps[i]:
                gaps[i] = g
            if g < gap:
                gap, which = g, i
        self.min_mover_clearance_m = min(self.min_mover_clearance_m, gap)
        if gap < 0.0 and self.mover_contact is None:
            self.mover_contact = Contact(t_s, which, abs(v), self.world.movers[which].speed_at(t_s), x, y)

    def speed(self) -> float:
        """|v| of the robot's true motion now (from the wheels' actual speeds)."""
        s = self.state
        return abs(0.5 * self.params.wheel_radius_m * (s.w_left + s.w_right))

    def encoders(self) -> tuple[int, int]:
        """Cumulative ticks of each wheel as uint32 counters (quantised, wrapping)."""
        p, s = self.params, self.state
        k = p.ticks_per_rev / (2.0 * math.pi)
        return ((math.floor(s.angle_left * k) + p.encoder_offset_ticks) % (1 << 32),
                (math.floor(s.angle_right * k) + p.encoder_offset_ticks) % (1 << 32))

    def ranges(self) -> tuple[float, ...]:
        """One reading per sensor, quantised; exactly beam_max_range_m when nothing echoes."""
        p, s = self.params, self.state
        c, sn = math.cos(s.theta), math.sin(s.theta)
        res, rmax = p.range_resolution_m, p.beam_max_range_m
        movers = self.world.movers_at(s.t) if self.world.movers else ()
        out = []
        for mx, my, yaw in p.sensor_poses:
            ox = s.x + c * mx - sn * my
            oy = s.y + sn * mx + c * my
            a = s.theta + yaw
            r = self.world.ray(ox, oy, math.cos(a), math.sin(a), rmax, movers)
            if r < rmax and p.range_dropout_p > 0.0 and self._rng.random() < p.range_dropout_p:
                r = rmax
            if r < rmax:
                if p.range_noise_std_m > 0.0:
                    r += self._rng.gauss(0.0, p.range_noise_std_m)
                r = min(max(round(r / res) * res, 0.0), rmax)
                if r >= rmax:
                    r = rmax
            out.append(r)
        return tuple(out)

    def clearance(self) -> float:
        """The smallest gap to any surface now: static ones, and the movers where they are now."""
        s = self.state
        c = self.world.clearance(s.x, s.y, self.params.robot_radius_m)
        if self.world.movers:
            c = min(c, self.world.mover_clearance(s.x, s.y, self.params.robot_radius_m, s.t)[0])
        return c

    def collided(self) -> bool:
        return self.clearance() < 0.0 or self.mover_contact is not None

    def contact(self) -> Contact | None:
        """What the robot touched: the first mover contact (at its sub-step), else the static surface
        it overlaps now (checked at the period's end, as every static contact always was)."""
        if self.mover_contact is not None:
            return self.mover_contact
        s = self.state
        if self.world.clearance(s.x, s.y, self.params.robot_radius_m) < 0.0:
            return Contact(s.t, None, self.speed(), 0.0, s.x, s.y)
        return None
