"""Treatment zones: where the mapped weed fraction calls for spraying, as polygons a sprayer imports.

A zone is ground of the mean-weed-fraction raster above ``treat_above``, grown by ``buffer_m``
(the boom's margin around a patch), kept inside the field, and dropped when smaller than
``min_area_m2`` (a sprayer cannot switch sections for less). Each zone carries the mean weed
fraction of the raster pixels inside it and its area in square metres. All geometry is in the
raster's UTM metres; the writers reproject where a format wants WGS84.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon, shape
from shapely.geometry.base import BaseGeometry

from agent.export.raster import UtmGrid


@dataclass(frozen=True)
class Zone:
    polygon: Polygon  # UTM metres
    weed_fraction: float
    area_m2: float


def _polygons(mask: np.ndarray, ugrid: UtmGrid) -> BaseGeometry:
    from rasterio.features import shapes

    if not mask.any():
        return Polygon()
    parts = [shape(geom) for geom, value in shapes(mask.astype(np.uint8), mask=mask, transform=ugrid.transform)]
    return shapely.union_all(parts)


def field_outline(ugrid: UtmGrid) -> BaseGeometry:
    """The field's pixels as (multi)polygons in UTM metres."""
    return _polygons(ugrid.valid, ugrid)


def _zone_mean(polygon: Polygon, mean: np.ndarray, ugrid: UtmGrid) -> float:
    from rasterio.features import geometry_mask

    inside = ~geometry_mask([polygon], out_shape=ugrid.shape, transform=ugrid.transform) & ugrid.valid
    if not inside.any():  # a sliver narrower than a pixel: the pixel under its centre
        point = polygon.representative_point()
        col, row = ~ugrid.transform @ (point.x, point.y)
        r = min(max(int(row), 0), ugrid.shape[0] - 1)
        c = min(max(int(col), 0), ugrid.shape[1] - 1)
        inside = np.zeros(ugrid.shape, dtype=bool)
        inside[r, c] = bool(ugrid.valid[r, c])
        if not inside.any():
            return float("nan")
    return float(mean[inside].mean())


def treatment_zones(
    mean: np.ndarray, ugrid: UtmGrid, *, treat_above: float, buffer_m: float = 0.0, min_area_m2: float = 0.0
) -> list[Zone]:
    """The zones of the raster ``mean`` (weed fraction, ``ugrid``'s shape), largest first."""
    if mean.shape != ugrid.shape:
        raise ValueError(f"expected a raster of shape {ugrid.shape}, got {mean.shape}")
    if not 0.0 <= treat_above < 1.0 or buffer_m < 0.0 or min_area_m2 < 0.0:
        raise ValueError(
            f"expected treat_above in [0, 1), buffer_m >= 0, min_area_m2 >= 0, got {treat_above}, {buffer_m}, "
            f"{min_area_m2}"
        )
    above = ugrid.valid & (mean > treat_above)
    weedy = _polygons(above, ugrid)
    if weedy.is_empty:
        return []
    if buffer_m > 0.0:
        weedy = weedy.buffer(buffer_m, join_style="mitre").intersection(field_outline(ugrid))
    parts = [g for g in getattr(weedy, "geoms", [weedy]) if isinstance(g, Polygon) and not g.is_empty]
    zones = [Zone(p, _zone_mean(p, mean, ugrid), float(p.area)) for p in parts if p.area >= max(min_area_m2, 1e-9)]
    return sorted(zones, key=lambda z: -z.area_m2)
