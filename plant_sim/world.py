"""The world: circular obstacles and optional wall segments, with ray casting and clearance."""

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
class World:
    obstacles: tuple[Obstacle, ...] = ()
    walls: tuple[Wall, ...] = ()

    @cached_property
    def _circles(self) -> tuple[tuple[float, float, float], ...]:
        """(x, y, radius^2) of each obstacle: the ray caster's view, built once per world."""
        return tuple((o.x, o.y, o.radius * o.radius) for o in self.obstacles)

    @cached_property
    def _segments(self) -> tuple[tuple[float, float, float, float], ...]:
        """(x1, y1, x2 - x1, y2 - y1) of each wall, built once per world."""
        return tuple((w.x1, w.y1, w.x2 - w.x1, w.y2 - w.y1) for w in self.walls)

    def ray(self, ox: float, oy: float, dx: float, dy: float, max_range: float) -> float:
        """Distance along the unit direction (dx, dy) from (ox, oy) to the first surface, or max_range."""
        best = max_range
        for cx, cy, r2 in self._circles:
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
        """Smallest gap between the robot's disc and any surface (negative: overlapping)."""
        best = math.inf
        for o in self.obstacles:
            best = min(best, math.hypot(x - o.x, y - o.y) - o.radius - robot_radius_m)
        for w in self.walls:
            ex, ey = w.x2 - w.x1, w.y2 - w.y1
            l2 = ex * ex + ey * ey
            t = 0.0 if l2 == 0.0 else max(0.0, min(1.0, ((x - w.x1) * ex + (y - w.y1) * ey) / l2))
            best = min(best, math.hypot(x - (w.x1 + t * ex), y - (w.y1 + t * ey)) - robot_radius_m)
        return best
