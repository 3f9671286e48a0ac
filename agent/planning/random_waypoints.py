"""The random baseline: waypoints drawn uniformly over the field-mask cells, a frame at each.

Each waypoint is the centre of a field cell of the planner grid drawn uniformly (with
replacement) by a generator seeded with the mission's ``seed``, so a mission's route depends on
its seed and nothing else. An interrupted leg is flown again to the same waypoint; a blocked
waypoint's cell is never drawn again. It never runs out of waypoints: the mission ends on the
budget or the return reserve.
"""

from __future__ import annotations

import numpy as np

from agent.camera.frame import Footprint
from agent.mapping.grid import Grid
from agent.stop_reason import StopReason


class RandomWaypoints:
    """Uniform random field cells; ``next_waypoint`` holds its draw until ``leg_done`` says the
    leg arrived (or was blocked)."""

    stop_reason = StopReason.RANDOM_COMPLETE  # only when every cell has been blocked
    charges_compute = True

    def __init__(self, grid: Grid, field_mask: np.ndarray, *, seed: int) -> None:
        mask = np.asarray(field_mask, dtype=bool)
        if mask.shape != grid.shape:
            raise ValueError(f"expected field_mask of shape {grid.shape}, got {mask.shape}")
        self._centres = grid.centers_m()[np.flatnonzero(mask.ravel())]
        if self._centres.shape[0] == 0:
            raise ValueError("expected a field mask with at least one cell, got an empty mask")
        self._rng = np.random.default_rng(seed)
        self._pending: int | None = None

    def observed(self, footprint: Footprint) -> None:
        """Frames change nothing: the route is drawn blind."""

    def next_waypoint(self, here_m: tuple[float, float]) -> tuple[float, float] | None:
        if self._centres.shape[0] == 0:
            return None
        if self._pending is None:
            self._pending = int(self._rng.integers(self._centres.shape[0]))
        x, y = self._centres[self._pending]
        return (float(x), float(y))

    def leg_done(self, target_m: tuple[float, float], *, arrived: bool, moved: bool) -> None:
        if not moved and self._pending is not None:  # blocked by the geofence: that cell no more
            self._centres = np.delete(self._centres, self._pending, axis=0)
        if arrived or not moved:
            self._pending = None


def random_waypoints(grid: Grid, field_mask: np.ndarray, *, seed: int, n: int) -> np.ndarray:
    """The first ``n`` waypoints ``(n, 2)`` a mission with this seed flies (when none is blocked)."""
    source = RandomWaypoints(grid, field_mask, seed=seed)
    out = np.empty((n, 2))
    for k in range(n):
        wp = source.next_waypoint((0.0, 0.0))
        assert wp is not None
        out[k] = wp
        source.leg_done(wp, arrived=True, moved=True)
    return out
