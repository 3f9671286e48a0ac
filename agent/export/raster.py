"""The map on a north-up grid in the field's UTM zone, and the Cloud-Optimised GeoTIFFs of it.

The planner's grid is square in field metres, turned by the field's heading and laid on the
tangent plane at the field's anchor; a GIS wants a north-up grid in a projected CRS. Each pixel
centre of a UTM grid of the same cell size is taken back to field metres (UTM → WGS84 → field)
and given the value of the field cell under it (nearest neighbour: the map's cells are kept, not
smoothed); pixels whose centre falls outside the field mask are nodata.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from affine import Affine
from pyproj import CRS, Transformer

from agent.geo import GeoFrame
from agent.mapping.grid import Grid

NODATA = -9999.0


def utm_crs(lat_deg: float, lon_deg: float) -> CRS:
    """The WGS84 UTM zone of a point (the regular 6° zones; north 326xx, south 327xx)."""
    zone = min(60, max(1, int(math.floor((lon_deg + 180.0) / 6.0)) + 1))
    return CRS.from_epsg((32600 if lat_deg >= 0 else 32700) + zone)


@dataclass(frozen=True)
class UtmGrid:
    """A north-up raster: ``shape`` (rows, cols), the affine ``transform`` of pixel → UTM metres
    (row 0 is the north edge), its ``crs``, and ``valid``: pixels inside the field."""

    crs: CRS
    transform: Affine
    shape: tuple[int, int]
    valid: np.ndarray
    field_index: tuple[np.ndarray, np.ndarray]  # (iy, ix) of the field cell under each valid pixel

    @property
    def pixel_m(self) -> float:
        return float(self.transform.a)

    @property
    def bounds_m(self) -> tuple[float, float, float, float]:
        """``(west, south, east, north)`` in UTM metres."""
        rows, cols = self.shape
        west, north = self.transform @ (0, 0)
        east, south = self.transform @ (cols, rows)
        return (west, south, east, north)

    def sample(self, values: np.ndarray) -> np.ndarray:
        """``values`` on the field grid (``[iy, ix]``) → float32 raster, ``NODATA`` outside the field."""
        out = np.full(self.shape, NODATA, dtype=np.float32)
        out[self.valid] = values[self.field_index].astype(np.float32)
        return out


def field_corners_m(grid: Grid, field_mask: np.ndarray) -> np.ndarray:
    """``(4, 2)`` field-metre corners of the field mask's bounding box on the grid."""
    rows, cols = np.nonzero(field_mask)
    x0, y0 = grid.origin_m
    c = grid.cell_m
    xs = (x0 + cols.min() * c, x0 + (cols.max() + 1) * c)
    ys = (y0 + rows.min() * c, y0 + (rows.max() + 1) * c)
    return np.array([[xs[0], ys[0]], [xs[1], ys[0]], [xs[1], ys[1]], [xs[0], ys[1]]], dtype=float)


def field_to_crs(geo: GeoFrame, crs: CRS, xy_m: np.ndarray) -> np.ndarray:
    """``(n, 2)`` field metres → ``(n, 2)`` coordinates in ``crs`` (x, y order: easting, northing
    or lon, lat)."""
    xy = np.atleast_2d(np.asarray(xy_m, dtype=float))
    lat, lon = geo.field_to_wgs84(xy[:, 0], xy[:, 1])
    to = Transformer.from_crs(CRS.from_epsg(4326), crs, always_xy=True)
    x, y = to.transform(lon, lat)
    return np.stack([np.asarray(x, dtype=float), np.asarray(y, dtype=float)], axis=1)


def utm_grid(geo: GeoFrame, grid: Grid, field_mask: np.ndarray, *, pixel_m: float | None = None) -> UtmGrid:
    """The north-up UTM raster over the field mask (``pixel_m``: the grid's cell side by default),
    its edges on whole multiples of the pixel so that runs of one field line up."""
    if field_mask.shape != grid.shape or not field_mask.any():
        raise ValueError(f"expected a field mask of shape {grid.shape} holding a cell, got {field_mask.shape}")
    px = float(grid.cell_m if pixel_m is None else pixel_m)
    if not (math.isfinite(px) and px > 0):
        raise ValueError(f"expected pixel_m > 0, got {pixel_m}")
    corners = field_corners_m(grid, field_mask)
    lat, lon = geo.field_to_wgs84(float(corners[:, 0].mean()), float(corners[:, 1].mean()))
    crs = utm_crs(float(lat), float(lon))
    utm = field_to_crs(geo, crs, corners)
    west = math.floor(utm[:, 0].min() / px) * px
    east = math.ceil(utm[:, 0].max() / px) * px
    south = math.floor(utm[:, 1].min() / px) * px
    north = math.ceil(utm[:, 1].max() / px) * px
    cols, rows = round((east - west) / px), round((north - south) / px)
    transform = Affine(px, 0.0, west, 0.0, -px, north)
    # pixel centres → WGS84 → field metres
    cc, rr = np.meshgrid(np.arange(cols) + 0.5, np.arange(rows) + 0.5)
    e = west + cc * px
    n = north - rr * px
    back = Transformer.from_crs(crs, CRS.from_epsg(4326), always_xy=True)
    lon_px, lat_px = back.transform(e.ravel(), n.ravel())
    fx, fy = geo.wgs84_to_field(np.asarray(lat_px), np.asarray(lon_px))
    x0, x1, y0, y1 = grid.extent_m
    on_grid = (fx >= x0) & (fx < x1) & (fy >= y0) & (fy < y1)
    iy, ix = grid.cell_of(np.stack([fx, fy], axis=1))
    valid = (on_grid & field_mask[iy, ix]).reshape(rows, cols)
    keep = valid.ravel()
    return UtmGrid(crs, transform, (rows, cols), valid, (iy[keep], ix[keep]))


def write_cog(path: Path, raster: np.ndarray, ugrid: UtmGrid, *, description: str) -> Path:
    """One band of float32 ``raster`` as a Cloud-Optimised GeoTIFF (deflate, tiled, overviews as
    GDAL's COG driver makes them), ``NODATA`` outside the field."""
    import rasterio

    rows, cols = ugrid.shape
    profile = {
        "driver": "COG",
        "width": cols,
        "height": rows,
        "count": 1,
        "dtype": "float32",
        "crs": ugrid.crs,
        "transform": ugrid.transform,
        "nodata": NODATA,
        "compress": "DEFLATE",
        "blocksize": 256,
    }
    with rasterio.open(path, "w", **profile) as dst:
        dst.write(raster.astype(np.float32), 1)
        dst.set_band_description(1, description)
    return path
