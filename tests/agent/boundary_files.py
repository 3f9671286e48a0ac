"""Field boundary files for the tests, written with GDAL's own writers (pyogrio) and QGC's plan layout (json)."""

from __future__ import annotations

import json
import warnings
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyogrio.raw
import shapely
from pyproj import CRS, Transformer
from shapely.geometry.base import BaseGeometry

LonLat = tuple[float, float]

# A field near Effretikon (Zurich), about 1.16 ha, ten vertices (lon, lat), with a pond inside it and a pylon.
FIELD: list[LonLat] = [
    (8.68, 47.45),
    (8.6807956, 47.4501979),
    (8.6817901, 47.4504407),
    (8.681989, 47.4506296),
    (8.6818564, 47.4509444),
    (8.6812597, 47.4510344),
    (8.6805304, 47.4508994),
    (8.6801326, 47.4507645),
    (8.6798409, 47.4504497),
    (8.6798939, 47.4501799),
]
POND: list[LonLat] = [
    (8.6805304, 47.4504047),
    (8.6806895, 47.4503778),
    (8.6807956, 47.4504497),
    (8.6807558, 47.4505487),
    (8.6805967, 47.4505666),
    (8.6804906, 47.4504947),
]
PYLON: LonLat = (8.6814586, 47.4507195)
PYLON_RADIUS_M = 6.0


def write_vector(
    path: Path,
    geometries: Sequence[BaseGeometry],
    *,
    driver: str,
    names: Sequence[str] | None = None,
    ids: Sequence[str] | None = None,
    crs: str | None = "EPSG:4326",
    name_field: str = "name",
    extra: dict[str, Sequence[Any]] | None = None,
    rfc7946: bool = True,
) -> Path:
    """One layer of ``geometries`` (in ``crs``; None: no CRS written, a Shapefile without .prj) with
    optional name and id attributes; GeoJSON in WGS84 is written as RFC 7946 unless ``rfc7946`` is False
    (GDAL's RFC 7946 writer cuts what lies outside lon/lat ranges)."""
    fields: list[str] = []
    data: list[np.ndarray] = []
    if names is not None:
        fields.append(name_field)
        data.append(np.array(list(names), dtype=object))
    if ids is not None:
        fields.append("id")
        data.append(np.array(list(ids), dtype=object))
    for key, values in (extra or {}).items():
        fields.append(key)
        data.append(np.asarray(list(values)))
    kinds = {g.geom_type for g in geometries}
    options = {"RFC7946": "YES"} if driver == "GeoJSON" and crs == "EPSG:4326" and rfc7946 else {}
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "'crs' was not provided", UserWarning)  # meant: a Shapefile without .prj
        pyogrio.raw.write(
            str(path),
            geometry=np.array([shapely.to_wkb(g) for g in geometries], dtype=object),
            field_data=data,
            fields=fields,
            driver=driver,
            geometry_type=kinds.pop() if len(kinds) == 1 else "Unknown",
            crs=crs,
            layer_options=options,
        )
    return path


def reprojected(geometry: BaseGeometry, crs: str) -> BaseGeometry:
    """A lon/lat geometry in ``crs``."""
    t = Transformer.from_crs(CRS.from_epsg(4326), CRS.from_user_input(crs), always_xy=True)
    return shapely.transform(geometry, lambda xy: np.stack(t.transform(xy[:, 0], xy[:, 1]), axis=1))


def zip_shapefile(shp: Path, zip_path: Path, *, folder: str = "") -> Path:
    """The Shapefile's sidecars (.shp, .shx, .dbf, .prj, .cpg) into a zip, under ``folder``."""
    with zipfile.ZipFile(zip_path, "w", zipfile.ZIP_DEFLATED) as z:
        for sidecar in sorted(shp.parent.glob(shp.stem + ".*")):
            if sidecar.suffix.lower() in (".shp", ".shx", ".dbf", ".prj", ".cpg"):
                z.write(sidecar, folder + sidecar.name)
    return zip_path


def kmz_from_kml(kml: Path, kmz: Path) -> Path:
    """A KMZ: a zip whose root holds the KML as doc.kml."""
    with zipfile.ZipFile(kmz, "w", zipfile.ZIP_DEFLATED) as z:
        z.write(kml, "doc.kml")
    return kmz


def _latlon(vertices: Sequence[LonLat]) -> list[list[float]]:
    return [[lat, lon] for lon, lat in vertices]


def survey_item(vertices: Sequence[LonLat], *, altitude_m: float = 20.0) -> dict[str, Any]:
    """A QGC survey complex item over ``vertices`` (its transects left empty: they are QGC's to build)."""
    return {
        "TransectStyleComplexItem": {
            "CameraCalc": {"CameraName": "Manual (no camera specs)", "DistanceToSurface": altitude_m, "version": 1},
            "CameraShots": 0,
            "Items": [],
            "TurnAroundDistance": 10,
            "VisualTransectPoints": [],
            "version": 1,
        },
        "angle": 0,
        "complexItemType": "survey",
        "entryLocation": 0,
        "flyAlternateTransects": False,
        "polygon": _latlon(vertices),
        "splitConcavePolygons": False,
        "type": "ComplexItem",
        "version": 5,
    }


def write_plan(
    path: Path,
    *,
    surveys: Sequence[Sequence[LonLat]] = (),
    fence_polygons: Sequence[tuple[Sequence[LonLat], bool]] = (),
    fence_circles: Sequence[tuple[LonLat, float, bool]] = (),
    home: LonLat | None = None,
) -> Path:
    """A QGroundControl .plan: a take-off item, one survey item per polygon, the geofence's polygons
    ((vertices, inclusion)) and circles ((centre, radius m, inclusion)), the planned home."""
    home_ll = home if home is not None else (surveys[0][0] if surveys else (0.0, 0.0))
    items: list[dict[str, Any]] = [
        {
            "AMSLAltAboveTerrain": None,
            "Altitude": 20,
            "AltitudeMode": 1,
            "autoContinue": True,
            "command": 22,
            "doJumpId": 1,
            "frame": 3,
            "params": [0, 0, 0, None, home_ll[1], home_ll[0], 20],
            "type": "SimpleItem",
        },
        *(survey_item(s) for s in surveys),
    ]
    doc = {
        "fileType": "Plan",
        "geoFence": {
            "circles": [
                {"circle": {"center": [c[1], c[0]], "radius": r}, "inclusion": inc, "version": 1}
                for c, r, inc in fence_circles
            ],
            "polygons": [{"inclusion": inc, "polygon": _latlon(v), "version": 1} for v, inc in fence_polygons],
            "version": 2,
        },
        "groundStation": "QGroundControl",
        "mission": {
            "cruiseSpeed": 15,
            "firmwareType": 3,
            "globalPlanAltitudeMode": 1,
            "hoverSpeed": 5,
            "items": items,
            "plannedHomePosition": [home_ll[1], home_ll[0], 450.0],
            "vehicleType": 2,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }
    with path.open("w", encoding="utf-8") as f:
        json.dump(doc, f, indent=4)
    return path
