"""What the agent knows of the field it maps: its extent, its mask on the planner grid, the start.

In the simulator this comes from the field's label image; over a real vehicle it comes from the
field polygon in the mission file. The GP and the planner see nothing else of the field.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from agent.mapping.grid import Grid


@dataclass(frozen=True)
class MissionArea:
    """``field_mask`` is ``grid.shape`` bool: cells whose centre is inside the field.
    ``ground_mask`` (None where not known) marks the cells holding any of the field's ground,
    centre inside or not, on the grid split k × k (the weed objective's raster): what a mission
    must see to have seen all the field."""

    width_m: float
    height_m: float
    grid: Grid
    field_mask: np.ndarray
    start_m: tuple[float, float]
    ground_mask: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.field_mask.shape != self.grid.shape:
            raise ValueError(f"expected field_mask of shape {self.grid.shape}, got {self.field_mask.shape}")
        if self.ground_mask is not None:
            gy, gx = self.ground_mask.shape
            k = gy // self.grid.ny
            if k < 1 or (gy, gx) != (k * self.grid.ny, k * self.grid.nx):
                raise ValueError(f"expected ground_mask of shape k x {self.grid.shape}, got {self.ground_mask.shape}")
        if not self.field_mask.any():
            raise ValueError("the field mask holds no cell of the grid")

    def contains(self, xy_m: np.ndarray) -> np.ndarray:
        """``(n, 2)`` points → ``(n,)`` bool: inside the grid and in a field cell."""
        xy = np.atleast_2d(np.asarray(xy_m, dtype=float))
        x0, x1, y0, y1 = self.grid.extent_m
        inside = (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)
        iy, ix = self.grid.cell_of(xy)
        return inside & self.field_mask[iy, ix]

    def field_centre_m(self) -> tuple[float, float]:
        """The field cell nearest the centroid of the field mask (inside even for a curved field)."""
        centers = self.grid.centers_m()[self.field_mask.ravel()]
        centroid = centers.mean(axis=0)
        nearest = centers[np.argmin(np.sum((centers - centroid) ** 2, axis=1))]
        return (float(nearest[0]), float(nearest[1]))


def exclude_around(area: MissionArea, xy_m: tuple[float, float], radius_m: float) -> MissionArea | None:
    """``area`` without the field cells whose centres lie within ``radius_m`` of ``xy_m`` (and the
    cell under it), so the planner proposes that ground no more; None when no cell is left."""
    grid = area.grid
    centres = grid.centers_m().reshape(*grid.shape, 2)
    near = np.hypot(centres[..., 0] - xy_m[0], centres[..., 1] - xy_m[1]) <= radius_m
    iy, ix = grid.cell_of(np.asarray([xy_m], dtype=float))
    near[int(iy[0]), int(ix[0])] = True
    mask = area.field_mask & ~near
    if not mask.any():
        return None
    ground = None
    if area.ground_mask is not None:
        k = area.ground_mask.shape[0] // grid.ny
        ground = area.ground_mask & ~np.repeat(np.repeat(near, k, axis=0), k, axis=1)
    return replace(area, field_mask=mask, ground_mask=ground)
