"""The evaluation grid: a regular lattice of square cells over the field, in field metres.

Arrays on the grid are indexed ``[iy, ix]`` with ``iy`` growing north and ``ix`` growing east,
so ``grid[0, 0]`` is the south-west cell. Plot them with ``origin="lower"``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np


@dataclass(frozen=True)
class Grid:
    """A ``ny × nx`` lattice of ``cell_m``-sided cells whose south-west corner is ``origin_m``."""

    origin_m: tuple[float, float]
    cell_m: float
    shape: tuple[int, int]  # (ny, nx)

    @classmethod
    def covering(cls, width_m: float, height_m: float, *, cells: int) -> Grid:
        """A square ``cells × cells`` grid whose side is the field's larger extent.

        The grid is square so that a quadtree over it has square leaves; the part that lies
        beyond the shorter side of the field is outside the field mask.
        """
        if cells < 2:
            raise ValueError(f"expected cells >= 2, got {cells}")
        side_m = max(width_m, height_m)
        return cls(origin_m=(0.0, 0.0), cell_m=side_m / cells, shape=(cells, cells))

    @property
    def ny(self) -> int:
        return self.shape[0]

    @property
    def nx(self) -> int:
        return self.shape[1]

    @property
    def size(self) -> int:
        return self.shape[0] * self.shape[1]

    @property
    def extent_m(self) -> tuple[float, float, float, float]:
        """``(x_min, x_max, y_min, y_max)`` for ``matplotlib.imshow(extent=...)``."""
        x0, y0 = self.origin_m
        return (x0, x0 + self.nx * self.cell_m, y0, y0 + self.ny * self.cell_m)

    def centers_m(self) -> np.ndarray:
        """Cell centres, shape ``(ny * nx, 2)`` as ``(x_m, y_m)``, row-major over ``[iy, ix]``
        (read-only: computed once per grid, as every step of a mission asks for them)."""
        return _centers_m(self)

    def cell_of(self, xy_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Indices ``(iy, ix)`` of the cells holding points ``xy_m`` (shape ``(n, 2)``), clipped."""
        xy = np.atleast_2d(np.asarray(xy_m, dtype=float))
        x0, y0 = self.origin_m
        ix = np.clip(np.floor((xy[:, 0] - x0) / self.cell_m).astype(int), 0, self.nx - 1)
        iy = np.clip(np.floor((xy[:, 1] - y0) / self.cell_m).astype(int), 0, self.ny - 1)
        return iy, ix

    def box_slices(self, x_min_m: float, x_max_m: float, y_min_m: float, y_max_m: float) -> tuple[slice, slice]:
        """Slices ``(rows, cols)`` of the cells whose centres lie inside an axis-aligned box."""
        x0, y0 = self.origin_m
        c0 = int(np.ceil((x_min_m - x0) / self.cell_m - 0.5))
        c1 = int(np.floor((x_max_m - x0) / self.cell_m - 0.5)) + 1
        r0 = int(np.ceil((y_min_m - y0) / self.cell_m - 0.5))
        r1 = int(np.floor((y_max_m - y0) / self.cell_m - 0.5)) + 1
        return (
            slice(max(r0, 0), max(min(r1, self.ny), 0)),
            slice(max(c0, 0), max(min(c1, self.nx), 0)),
        )


@lru_cache(maxsize=16)
def _centers_m(grid: Grid) -> np.ndarray:
    x0, y0 = grid.origin_m
    xs = x0 + (np.arange(grid.nx) + 0.5) * grid.cell_m
    ys = y0 + (np.arange(grid.ny) + 0.5) * grid.cell_m
    gx, gy = np.meshgrid(xs, ys)
    out = np.stack([gx.ravel(), gy.ravel()], axis=1)
    out.flags.writeable = False
    return out
