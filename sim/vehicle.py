"""The kinematic vehicle: constant speed along straight lines on a simulated clock.

It stands in for the drone in tests and in the built-in simulator. It knows nothing about
MAVLink or the agent; the in-process autopilot backend and the MAVLink simulator drive it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass
class KinematicVehicle:
    """A point vehicle that flies at ``speed_m_s`` in straight lines and climbs at ``climb_m_s``.

    Time only passes when ``advance`` or ``fly_to`` is called: ``time_s`` is simulated.
    """

    start_xy_m: tuple[float, float]
    speed_m_s: float = 2.0
    climb_m_s: float = 1.0
    x_m: float = field(init=False)
    y_m: float = field(init=False)
    alt_m: float = field(init=False, default=0.0)
    time_s: float = field(init=False, default=0.0)
    distance_m: float = field(init=False, default=0.0)
    target: tuple[float, float, float] | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        if not self.speed_m_s > 0:
            raise ValueError(f"expected speed_m_s > 0, got {self.speed_m_s}")
        if not self.climb_m_s > 0:
            raise ValueError(f"expected climb_m_s > 0, got {self.climb_m_s}")
        self.x_m, self.y_m = float(self.start_xy_m[0]), float(self.start_xy_m[1])

    @property
    def position_m(self) -> tuple[float, float, float]:
        return (self.x_m, self.y_m, self.alt_m)

    def set_target(self, x_m: float, y_m: float, alt_m: float) -> None:
        """Head for a point; ``advance`` moves towards it."""
        self.target = (float(x_m), float(y_m), float(alt_m))

    def time_to(self, x_m: float, y_m: float, alt_m: float | None = None) -> float:
        """Seconds to reach a point from here: horizontal and vertical legs flown in turn."""
        horizontal_s = math.hypot(x_m - self.x_m, y_m - self.y_m) / self.speed_m_s
        vertical_s = 0.0 if alt_m is None else abs(alt_m - self.alt_m) / self.climb_m_s
        return horizontal_s + vertical_s

    @property
    def at_target(self) -> bool:
        return self.target is None or self.time_to(*self.target) == 0.0

    def advance(self, dt_s: float) -> None:
        """Let ``dt_s`` seconds pass, moving towards the target (climb first, then cruise)."""
        if dt_s < 0:
            raise ValueError(f"expected dt_s >= 0, got {dt_s}")
        self.time_s += dt_s
        if self.target is None:
            return
        tx, ty, talt = self.target
        left_s = dt_s
        dz = talt - self.alt_m
        if dz != 0.0:
            climb_s = abs(dz) / self.climb_m_s
            step_s = min(left_s, climb_s)
            self.alt_m += math.copysign(step_s * self.climb_m_s, dz)
            if step_s == climb_s:
                self.alt_m = talt
            left_s -= step_s
        dx, dy = tx - self.x_m, ty - self.y_m
        dist_m = math.hypot(dx, dy)
        if left_s <= 0.0 or dist_m == 0.0:
            return
        step_m = min(dist_m, left_s * self.speed_m_s)
        self.x_m += dx / dist_m * step_m
        self.y_m += dy / dist_m * step_m
        if step_m == dist_m:
            self.x_m, self.y_m = tx, ty
        self.distance_m += step_m

    def fly_to(self, x_m: float, y_m: float, alt_m: float) -> float:
        """Fly to a point and return the seconds it took."""
        self.set_target(x_m, y_m, alt_m)
        dt_s = self.time_to(x_m, y_m, alt_m)
        self.advance(dt_s)
        self.x_m, self.y_m, self.alt_m = x_m, y_m, alt_m
        return dt_s

    def hold(self, dt_s: float) -> None:
        """Hover in place for ``dt_s`` seconds."""
        self.target = None
        self.advance(dt_s)
