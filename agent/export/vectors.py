"""Vector files through GDAL (pyogrio): one layer of polygons or lines with plain attributes."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import shapely
from pyproj import CRS, Transformer
from shapely.geometry.base import BaseGeometry

WGS84 = CRS.from_epsg(4326)


def to_wgs84(geometries: Sequence[BaseGeometry], crs: CRS) -> list[BaseGeometry]:
    """``geometries`` in ``crs`` → lon/lat (x = longitude, as GeoJSON and KML have it)."""
    t = Transformer.from_crs(crs, WGS84, always_xy=True)
    return [shapely.transform(g, lambda xy: np.stack(t.transform(xy[:, 0], xy[:, 1]), axis=1)) for g in geometries]


def write_layer(
    path: Path,
    geometries: Sequence[BaseGeometry],
    attributes: dict[str, np.ndarray],
    *,
    crs: CRS,
    driver: str,
    layer: str,
    geometry_type: str | None = None,
) -> Path:
    """One layer of ``geometries`` (in ``crs``) and their ``attributes`` (one array per column) to
    ``path`` with the GDAL ``driver`` ("GeoJSON", "ESRI Shapefile"); an existing file is replaced.
    ``geometry_type`` (None: the kind the geometries have) is the layer's, even when empty."""
    import pyogrio.raw

    if path.exists():
        if driver == "ESRI Shapefile":
            for sidecar in path.parent.glob(path.stem + ".*"):
                if sidecar.suffix.lower() in (".shp", ".shx", ".dbf", ".prj", ".cpg"):
                    sidecar.unlink()
        else:
            path.unlink()
    if geometry_type is None:  # the one kind the layer holds, else any
        kinds = {g.geom_type for g in geometries}
        geometry_type = "Unknown" if len(kinds) != 1 else kinds.pop()
    options = {"RFC7946": "YES", "WRITE_NAME": "NO"} if driver == "GeoJSON" else {}
    pyogrio.raw.write(
        str(path),
        geometry=np.array([shapely.to_wkb(g) for g in geometries], dtype=object),
        field_data=list(attributes.values()),
        fields=list(attributes),
        driver=driver,
        layer=layer,
        geometry_type=geometry_type,
        crs=crs.to_wkt(),
        layer_options=options,
    )
    return path
