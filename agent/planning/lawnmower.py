"""The lawnmower (boustrophedon) baseline: parallel lanes along the field's long axis.

The long axis is the longer side of the minimum-area rectangle around the field-mask cells
(``cv2.minAreaRect``). Lanes run along it, ``spacing · (1 − overlap)`` apart and centred on the
field's extent across it; along each lane, frames are taken at most ``spacing`` apart from half a
frame inside one end of the field (the extent of the mask cells in the lane's band) to half a
frame inside the other. Lanes alternate direction, and the route starts at the lane end nearest
``start_m``.

Footprints are north-up squares (``Footprint``), so on a field rotated by θ the spacing is the
side of the largest lane-aligned square inside a footprint, ``side / (|cos θ| + |sin θ|)``: the
lane-aligned squares then tile the field and the union of footprints covers it with no gaps.
This equals the footprint side when the field is aligned with the grid. ``literal_spacing=True``
uses the footprint side itself at any angle (fewer frames; on a field rotated ~45° it leaves
roughly a tenth of the field between footprints unseen).

Frames that fall outside the mask move to the nearest mask cell centre of the lane's band when
one lies within half a spacing, and are dropped otherwise, so every waypoint is in the field.
"""

from __future__ import annotations

import cv2
import numpy as np

from agent.area import MissionArea
from agent.mapping.grid import Grid


def _long_axis(points_m: np.ndarray) -> np.ndarray:
    """Unit vector along the longer side of the minimum-area rectangle around ``points_m``."""
    if points_m.shape[0] < 2:
        return np.array([1.0, 0.0])
    box = cv2.boxPoints(cv2.minAreaRect(points_m.astype(np.float32))).astype(float)
    e1, e2 = box[1] - box[0], box[2] - box[1]
    edge = e1 if np.hypot(*e1) >= np.hypot(*e2) else e2
    norm = float(np.hypot(*edge))
    if norm == 0.0:
        return np.array([1.0, 0.0])
    axis = edge / norm
    if axis[0] < 0 or (axis[0] == 0 and axis[1] < 0):
        axis = -axis
    return axis


def frame_offsets(u0: float, u1: float, step: float) -> np.ndarray:
    """Frame positions from ``u0 + step/2`` to ``u1 − step/2`` at most ``step`` apart."""
    length = u1 - u0
    if length <= step:
        return np.array([(u0 + u1) / 2.0])
    n = int(np.ceil((length - step) / step - 1e-9)) + 1
    return np.linspace(u0 + step / 2.0, u1 - step / 2.0, n)


def lawnmower_waypoints(
    grid: Grid,
    field_mask: np.ndarray,
    *,
    footprint_side_m: float,
    overlap: float = 0.0,
    start_m: np.ndarray | None = None,
    literal_spacing: bool = False,
) -> np.ndarray:
    """Boustrophedon waypoints ``(n, 2)`` in field metres over ``field_mask`` (``grid.shape`` bool).

    ``overlap`` in ``[0, 1)`` is the side overlap between neighbouring lanes. Raises
    ``ValueError`` for a bad overlap or footprint side, a mask of the wrong shape, or an empty
    mask.
    """
    if not 0.0 <= overlap < 1.0:
        raise ValueError(f"expected overlap in [0, 1), got {overlap}")
    if not footprint_side_m > 0:
        raise ValueError(f"expected footprint_side_m > 0, got {footprint_side_m}")
    mask = np.asarray(field_mask, dtype=bool)
    if mask.shape != grid.shape:
        raise ValueError(f"expected field_mask of shape {grid.shape}, got {mask.shape}")
    flat = np.flatnonzero(mask.ravel())
    if flat.size == 0:
        raise ValueError("expected a field mask with at least one cell, got an empty mask")

    cells_m = grid.centers_m()[flat]
    along = _long_axis(cells_m)
    across = np.array([-along[1], along[0]])
    origin = cells_m.mean(axis=0)
    u = (cells_m - origin) @ along
    v = (cells_m - origin) @ across
    tilt = abs(along[0]) + abs(along[1])  # 1 when aligned with the grid, √2 at 45°
    pad = grid.cell_m * tilt / 2.0  # half the extent of a grid cell along either axis
    step = footprint_side_m if literal_spacing else footprint_side_m / tilt
    lane_gap = step * (1.0 - overlap)

    v_lo, v_hi = v.min() - pad, v.max() + pad
    n_lanes = max(1, int(np.ceil((v_hi - v_lo) / lane_gap - 1e-9)))
    lane_v = (v_lo + v_hi) / 2.0 + (np.arange(n_lanes) - (n_lanes - 1) / 2.0) * lane_gap
    half_band = max(lane_gap, step) / 2.0

    lanes: list[np.ndarray] = []
    for lv in lane_v:
        band = np.abs(v - lv) <= half_band
        if not band.any():
            continue
        offsets = frame_offsets(u[band].min() - pad, u[band].max() + pad, step)
        points = origin + offsets[:, None] * along + lv * across
        points = _into_mask(grid, mask, points, cells_m[band], step / 2.0)
        if points.shape[0]:
            lanes.append(points)
    if not lanes:
        raise ValueError("no lawnmower frame lies inside the field mask")
    return _order(lanes, start_m)


def _into_mask(
    grid: Grid, mask: np.ndarray, points_m: np.ndarray, band_cells_m: np.ndarray, reach_m: float
) -> np.ndarray:
    """Keep points on mask cells; move the others to the nearest band cell within ``reach_m``."""
    x0, y0 = grid.origin_m
    fx = np.floor((points_m[:, 0] - x0) / grid.cell_m)
    fy = np.floor((points_m[:, 1] - y0) / grid.cell_m)
    on_grid = (fx >= 0) & (fx < grid.nx) & (fy >= 0) & (fy < grid.ny)
    ok = on_grid.copy()
    ok[on_grid] = mask[fy[on_grid].astype(int), fx[on_grid].astype(int)]
    out = points_m.copy()
    keep = ok.copy()
    for i in np.flatnonzero(~ok):
        d2 = np.sum((band_cells_m - points_m[i]) ** 2, axis=1)
        j = int(np.argmin(d2))
        if d2[j] <= reach_m**2:
            out[i] = band_cells_m[j]
            keep[i] = True
    out = out[keep]
    if out.shape[0] > 1:
        fresh = np.r_[True, np.any(np.diff(out, axis=0) != 0, axis=1)]
        out = out[fresh]
    return out


def _order(lanes: list[np.ndarray], start_m: np.ndarray | None) -> np.ndarray:
    """Alternate lane directions, starting from the lane end nearest ``start_m``."""
    best: np.ndarray | None = None
    best_d = np.inf
    for lane_order in (lanes, lanes[::-1]):
        for flip_first in (False, True):
            route = [lane[::-1] if (k % 2 == 1) != flip_first else lane for k, lane in enumerate(lane_order)]
            points = np.concatenate(route, axis=0)
            if start_m is None:
                return points
            d = float(np.hypot(*(points[0] - np.asarray(start_m, dtype=float).reshape(2))))
            if d < best_d:
                best, best_d = points, d
    assert best is not None
    return best


def area_lawnmower_waypoints(
    area: MissionArea, *, footprint_side_m: float, overlap: float = 0.0, flyable_margin_m: float = 0.0
) -> np.ndarray:
    """The lawnmower's frames over the mission area: over its geometry (a boundary less its
    no-fly zones) a boustrophedon of cells, each swept whole, joined by the shortest transitions
    inside the fence (``agent.planning.boustrophedon``); over a field mask, ``lawnmower_waypoints``."""
    start = np.asarray(area.start_m, dtype=float)
    if area.geometry is None:
        return lawnmower_waypoints(
            area.grid, area.field_mask, footprint_side_m=footprint_side_m, overlap=overlap, start_m=start
        )
    from agent.planning.boustrophedon import boustrophedon_waypoints

    free = area.geometry.free_space(flyable_margin_m)
    return boustrophedon_waypoints(
        area.geometry.mapped_m, footprint_side_m=footprint_side_m, overlap=overlap, start_m=start, free=free
    )
