"""The coverage mask: which planner-grid cells the camera footprints have already seen.

A cell counts as seen when its centre lies inside a footprint (the same rule as
``Grid.box_slices``). The planner's revisit penalty reads the mask under candidate waypoints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent.camera.frame import Footprint
from agent.mapping.grid import Grid


@dataclass(frozen=True, eq=False)
class CoverageMask:
    """``seen[iy, ix]`` is ``True`` for each cell of ``grid`` that some footprint has covered.

    Values are immutable: ``mark`` returns a new mask and leaves this one as it was.
    """

    grid: Grid
    seen: np.ndarray

    def __post_init__(self) -> None:
        if self.seen.shape != self.grid.shape:
            raise ValueError(f"expected seen of shape {self.grid.shape}, got {self.seen.shape}")
        if self.seen.dtype != np.bool_:
            raise ValueError(f"expected seen of dtype bool, got {self.seen.dtype}")

    @classmethod
    def empty(cls, grid: Grid) -> CoverageMask:
        """A mask with nothing seen yet."""
        seen = np.zeros(grid.shape, dtype=bool)
        seen.setflags(write=False)
        return cls(grid=grid, seen=seen)

    def mark(self, footprint: Footprint) -> CoverageMask:
        """A new mask with the cells whose centres lie inside ``footprint`` set to seen."""
        rows, cols = self.grid.box_slices(*footprint.bounds_m)
        seen = self.seen.copy()
        seen[rows, cols] = True
        seen.setflags(write=False)
        return CoverageMask(grid=self.grid, seen=seen)

    def values_at(self, xy_m: np.ndarray) -> np.ndarray:
        """Mask value (1.0 seen, 0.0 not) of the cell under each point.

        ``xy_m`` has shape ``(..., 2)`` in field metres; the result has shape ``(...)``. Points
        outside the grid read 0.0 (nothing there has been seen).
        """
        xy = np.asarray(xy_m, dtype=float)
        if xy.shape[-1:] != (2,):
            raise ValueError(f"expected points of shape (..., 2), got {xy.shape}")
        flat = xy.reshape(-1, 2)
        x0, y0 = self.grid.origin_m
        fx = np.floor((flat[:, 0] - x0) / self.grid.cell_m)
        fy = np.floor((flat[:, 1] - y0) / self.grid.cell_m)
        inside = (fx >= 0) & (fx < self.grid.nx) & (fy >= 0) & (fy < self.grid.ny)
        ix = np.where(inside, fx, 0).astype(np.intp)
        iy = np.where(inside, fy, 0).astype(np.intp)
        values = np.where(inside, self.seen[iy, ix], False).astype(float)
        return values.reshape(xy.shape[:-1])

    def seen_fraction(self, region: np.ndarray) -> float:
        """Fraction of the ``True`` cells of ``region`` (``grid.shape`` bool) that have been seen."""
        region = np.asarray(region, dtype=bool)
        if region.shape != self.grid.shape:
            raise ValueError(f"expected region of shape {self.grid.shape}, got {region.shape}")
        total = int(np.count_nonzero(region))
        if total == 0:
            raise ValueError("expected a region with at least one cell, got an empty one")
        return float(np.count_nonzero(self.seen & region)) / total
