"""What the agent knows of the field it maps: its extent, its mask on the planner grid, the start.

The area comes from the mission's ``area:`` (a grower's boundary less its no-fly zones, as
``AreaGeometry`` in field metres, placed on Earth by its ``GeoFrame``), or from a ``field:``'s
label image or rectangle (its field mask, no geometry). The GP and the planner see nothing else
of the field.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any

import numpy as np

from agent.extras import require
from agent.geo import GeoFrame
from agent.mapping.grid import Grid


@dataclass(frozen=True)
class AreaGeometry:
    """The area in field metres (shapely polygons): ``outline_m`` the boundary, ``exclusions_m`` the
    no-fly zones grown by their margins; what is mapped and planned over is ``mapped_m``, the
    boundary less the zones. ``x_axis`` says how the frame's +x axis was chosen."""

    outline_m: Any
    exclusions_m: tuple[Any, ...] = ()
    x_axis: str = ""
    warnings: tuple[str, ...] = field(default=(), compare=False)

    @cached_property
    def mapped_m(self) -> Any:
        import shapely

        if not self.exclusions_m:
            return self.outline_m
        return self.outline_m.difference(shapely.union_all(list(self.exclusions_m)))

    @cached_property
    def _flyable_by_margin(self) -> dict[tuple[float, float], Any]:
        return {}

    def flyable_m(self, margin_m: float, clearance_m: float = 0.0) -> Any:
        """Where the vehicle may fly: the boundary grown by ``margin_m`` less the no-fly zones
        (their edges included in them) grown by ``clearance_m``, prepared for fast point tests."""
        import shapely

        key = (margin_m, clearance_m)
        region = self._flyable_by_margin.get(key)
        if region is None:
            region = self.outline_m.buffer(margin_m)
            if self.exclusions_m:
                zones = shapely.union_all(list(self.exclusions_m))
                region = region.difference(zones.buffer(clearance_m) if clearance_m > 0 else zones)
            shapely.prepare(region)
            self._flyable_by_margin[key] = region
        return region

    @cached_property
    def _free_by_margin(self) -> dict[float, Any]:
        return {}

    def free_space(self, margin_m: float) -> Any:
        """The ``FreeSpace`` (``agent.planning.detour``) of ``flyable_m``: shortest ways around the zones."""
        from agent.planning.detour import FreeSpace

        free = self._free_by_margin.get(margin_m)
        if free is None:
            free = FreeSpace(self.flyable_m(margin_m))
            self._free_by_margin[margin_m] = free
        return free

    def legs_m(self, a_xy_m: tuple[float, float], b_xy_m: tuple[float, float], margin_m: float) -> list[float]:
        """The lengths of the legs the vehicle flies from ``a_xy_m`` to ``b_xy_m``: one, straight,
        where nothing is in the way; else one per stretch of the shortest way around the no-fly
        zones inside the fence (``flyable_m``; each corner is a stop). Straight where no way is."""
        import math

        from agent.planning.detour import NoPathError

        free = self.free_space(margin_m)
        a, b = np.asarray(a_xy_m, dtype=float), np.asarray(b_xy_m, dtype=float)
        try:
            if free.visible(a, b):
                return [math.dist(a_xy_m, b_xy_m)]
            path = free.path(a, b)
        except NoPathError:
            return [math.dist(a_xy_m, b_xy_m)]
        return [float(v) for v in np.hypot(*np.diff(path, axis=0).T)]

    def admits(self, xy_m: np.ndarray, margin_m: float, clearance_m: float = 0.0) -> np.ndarray:
        """``(n,)`` bool: each of the ``(n, 2)`` points may be flown to and is ``clearance_m``
        or more from every no-fly zone (``flyable_m``)."""
        import shapely

        xy = np.asarray(xy_m, dtype=float).reshape(-1, 2)
        region = self.flyable_m(margin_m, clearance_m)
        return np.asarray(shapely.contains_xy(region, xy[:, 0], xy[:, 1]), dtype=bool)

    @property
    def size_m(self) -> tuple[float, float]:
        """The boundary's bounding box, which starts at (0, 0)."""
        _, _, x1, y1 = self.outline_m.bounds
        return (float(x1), float(y1))

    @property
    def area_ha(self) -> float:
        """The mapped area (boundary less no-fly zones), hectares."""
        return float(self.mapped_m.area) / 10_000.0

    def rings_m(self) -> tuple[tuple[tuple[float, float], ...], tuple[tuple[tuple[float, float], ...], ...]]:
        """The boundary's outer ring and each zone's outer ring, as vertex tuples (closing vertex dropped)."""

        def ring(poly: Any) -> tuple[tuple[float, float], ...]:
            return tuple((float(x), float(y)) for x, y in list(poly.exterior.coords)[:-1])

        return ring(self.outline_m), tuple(ring(e) for e in self.exclusions_m)

    def on_grid(self, grid: Grid) -> np.ndarray:
        """``grid.shape`` bool: the cell centre lies in the mapped area."""
        import shapely

        centres = grid.centers_m()
        return shapely.contains_xy(self.mapped_m, centres[:, 0], centres[:, 1]).reshape(grid.shape)

    def touching_grid(self, grid: Grid) -> np.ndarray:
        """``grid.shape`` bool: the cell holds any of the mapped area (what a mission must see)."""
        require("rasterio", "a mission area (area:)")
        from affine import Affine
        from rasterio.features import rasterize

        x0, y0 = grid.origin_m
        # rows of the grid run south to north: a raster transform with a positive y step
        transform = Affine(grid.cell_m, 0.0, x0, 0.0, grid.cell_m, y0)
        out = rasterize([(self.mapped_m, 1)], out_shape=grid.shape, transform=transform, all_touched=True, fill=0)
        return out.astype(bool) | self.on_grid(grid)


@dataclass(frozen=True)
class MissionArea:
    """``field_mask`` is ``grid.shape`` bool: cells whose centre is inside the field.
    ``ground_mask`` (None where not known) marks the cells holding any of the field's ground,
    centre inside or not, on the grid split k × k (the weed objective's raster): what a mission
    must see to have seen all the field. ``geometry``: the boundary and no-fly zones where the
    mission gave them (``area:``); ``geo``: the area's place on Earth where its boundary fixes it."""

    width_m: float
    height_m: float
    grid: Grid
    field_mask: np.ndarray
    start_m: tuple[float, float]
    ground_mask: np.ndarray | None = None
    geometry: AreaGeometry | None = None
    geo: GeoFrame | None = None  # where the area lies on Earth, where its boundary says so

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


def area_preview(area: MissionArea) -> np.ndarray:
    """A small RGB picture of the area (row 0 south) for a flight with no world under it: the
    cells to map dark, no-fly ground and the rest grey."""
    rgb = np.full((*area.grid.shape, 3), 60, dtype=np.uint8)
    rgb[area.field_mask] = (25, 18, 12)
    return rgb
