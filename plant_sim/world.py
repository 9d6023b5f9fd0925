"""The world: circular obstacles, optional wall segments and moving discs, with ray casting and clearance.

Static obstacles and walls never move. A ``Mover`` (a person, a trolley, another robot) is a disc
whose position is a pure function of the plant's own time: a constant velocity, or a walk through
waypoints at a constant speed. It does not react to the robot (the worst case for the robot: it
is never the mover that gets out of the way), and it passes through static obstacles if its path
says so (a generated world's paths avoid them; ``hil.worlds``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property


@dataclass(frozen=True)
class Obstacle:
    x: float
    y: float
    radius: float


@dataclass(frozen=True)
class Wall:
    x1: float
    y1: float
    x2: float
    y2: float


@dataclass(frozen=True)
class Mover:
    """A moving disc. Constant velocity: at (x, y) at t = 0 moving at (vx, vy) m/s. A walk (``waypoints``
    given, at least two): from waypoints[0] through each in turn at ``speed`` m/s; at the last one it
    stops, or with ``loop`` walks back to the first and round again."""

    radius: float
    x: float = 0.0
    y: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    waypoints: tuple[tuple[float, float], ...] = ()
    speed: float = 0.0
    loop: bool = False

    @cached_property
    def _legs(self) -> tuple[tuple[tuple[float, float, float, float, float, float], ...], float]:
        """((x0, y0, ux, uy, s0, length) per leg, total length) of a walk (the closing leg with loop)."""
        pts = list(self.waypoints) + ([self.waypoints[0]] if self.loop else [])
        legs = []
        s = 0.0
        for (x0, y0), (x1, y1) in zip(pts, pts[1:]):
            L = math.hypot(x1 - x0, y1 - y0)
            if L <= 0.0:
                continue
            legs.append((x0, y0, (x1 - x0) / L, (y1 - y0) / L, s, L))
            s += L
        return tuple(legs), s

    def at(self, t_s: float) -> tuple[float, float, float, float]:
        """(x, y, vx, vy) at the plant's time ``t_s``."""
        if not self.waypoints:
            return self.x + self.vx * t_s, self.y + self.vy * t_s, self.vx, self.vy
        legs, total = self._legs
        if not legs:
            x0, y0 = self.waypoints[0]
            return x0, y0, 0.0, 0.0
        s = self.speed * max(0.0, t_s)
        if self.loop:
            s = math.fmod(s, total)
        elif s >= total:
            x0, y0, ux, uy, s0, L = legs[-1]
            return x0 + ux * L, y0 + uy * L, 0.0, 0.0
        for x0, y0, ux, uy, s0, L in legs:
            if s < s0 + L:
                d = s - s0
                return x0 + ux * d, y0 + uy * d, ux * self.speed, uy * self.speed
        x0, y0, ux, uy, s0, L = legs[-1]
        return x0 + ux * L, y0 + uy * L, ux * self.speed, uy * self.speed

    def speed_at(self, t_s: float) -> float:
        _, _, vx, vy = self.at(t_s)
        return math.hypot(vx, vy)


@dataclass(frozen=True)
class World:
    obstacles: tuple[Obstacle, ...] = ()
    walls: tuple[Wall, ...] = ()
    movers: tuple[Mover, ...] = ()

    @cached_property
    def _circles(self) -> tuple[tuple[float, float, float], ...]:
        """(x, y, radius^2) of each obstacle: the ray caster's view, built once per world."""
        return tuple((o.x, o.y, o.radius * o.radius) for o in self.obstacles)

    @cached_property
    def _segments(self) -> tuple[tuple[float, float, float, float], ...]:
        """(x1, y1, x2 - x1, y2 - y1) of each wall, built once per world."""
        return tuple((w.x1, w.y1, w.x2 - w.x1, w.y2 - w.y1) for w in self.walls)

    def movers_at(self, t_s: float) -> tuple[tuple[float, float, float], ...]:
        """(x, y, radius^2) of each mover at ``t_s``: what a scan at that instant sees of them."""
        out = []
        for m in self.movers:
            x, y, _, _ = m.at(t_s)
            out.append((x, y, m.radius * m.radius))
        return tuple(out)

    def ray(self, ox: float, oy: float, dx: float, dy: float, max_range: float,
            movers: tuple[tuple[float, float, float], ...] = ()) -> float:
        """Distance along the unit direction (dx, dy) from (ox, oy) to the first surface, or max_range.
        ``movers``: the moving discs as ``movers_at`` gives them at the scan's instant."""
        best = max_range
        for cx, cy, r2 in self._circles + movers if movers else self._circles:
            fx, fy = ox - cx, oy - cy
            b = fx * dx + fy * dy
            cc = fx * fx + fy * fy - r2
            if cc <= 0.0:
                return 0.0   # the sensor is inside the obstacle
            disc = b * b - cc
            if disc < 0.0 or b > 0.0:
                continue
            t = -b - math.sqrt(disc)
            if 0.0 <= t < best:
                best = t
        for x1, y1, ex, ey in self._segments:
            den = dx * ey - dy * ex
            if abs(den) < 1e-15:
                continue
            qx, qy = x1 - ox, y1 - oy
            t = (qx * ey - qy * ex) / den
            u = (qx * dy - qy * dx) / den
            if 0.0 <= u <= 1.0 and 0.0 <= t < best:
                best = t
        return best

    def clearance(self, x: float, y: float, robot_radius_m: float) -> float:
        """Smallest gap between the robot's disc and any static surface (negative: overlapping)."""
        best = math.inf
        for o in self.obstacles:
            best = min(best, math.hypot(x - o.x, y - o.y) - o.radius - robot_radius_m)
        for w in self.walls:
            ex, ey = w.x2 - w.x1, w.y2 - w.y1
            l2 = ex * ex + ey * ey
            t = 0.0 if l2 == 0.0 else max(0.0, min(1.0, ((x - w.x1) * ex + (y - w.y1) * ey) / l2))
            best = min(best, math.hypot(x - (w.x1 + t * ex), y - (w.y1 + t * ey)) - robot_radius_m)
        return best

    def mover_clearance(self, x: float, y: float, robot_radius_m: float, t_s: float) -> tuple[float, int]:
        """(smallest gap between the robot's disc and any mover at ``t_s``, that mover's index; -1: none)."""
        best, which = math.inf, -1
        for i, m in enumerate(self.movers):
            mx, my, _, _ = m.at(t_s)
            g = math.hypot(x - mx, y - my) - m.radius - robot_radius_m
            if g < best:
                best, which = g, i
        return best, which
