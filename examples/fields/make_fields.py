"""Writes the example farm field three ways, with GDAL's writers (through pyogrio) and as a
QGroundControl plan: ``farm.geojson`` and ``farm.kml`` (the field and its pond, two named
features) and ``farm.plan`` (the field as a survey polygon, the pond and the pylon in its
geofence). Run from this folder: ``python make_fields.py``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyogrio.raw
import shapely

HERE = Path(__file__).parent
# An irregular field of 0.47 ha near Effretikon (lon, lat), a pond in it and a pylon by its east edge.
FIELD = [
    (8.6841, 47.4512),
    (8.6849221, 47.451119),
    (8.6851741, 47.451254),
    (8.6852404, 47.4514968),
    (8.6850282, 47.4516677),
    (8.6846039, 47.4517217),
    (8.6842591, 47.4516407),
    (8.6840204, 47.4514698),
    (8.684047, 47.4513079),
]
POND = [
    (8.6844978, 47.4513619),
    (8.6846039, 47.4513439),
    (8.6846835, 47.4513889),
    (8.6846569, 47.4514608),
    (8.6845376, 47.4514788),
    (8.6844713, 47.4514249),
]
PYLON = (8.6849487, 47.4515238)
PYLON_RADIUS_M = 4.0


def write_vector(path: Path, driver: str) -> None:
    path.unlink(missing_ok=True)
    polygons = [shapely.Polygon(FIELD), shapely.Polygon(POND)]
    pyogrio.raw.write(
        str(path),
        geometry=np.array([shapely.to_wkb(p) for p in polygons], dtype=object),
        field_data=[np.array(["field", "pond"], dtype=object)],
        fields=["name"],
        driver=driver,
        geometry_type="Polygon",
        crs="EPSG:4326",
        layer_options={"RFC7946": "YES"} if driver == "GeoJSON" else {},
    )


def latlon(vertices: list[tuple[float, float]]) -> list[list[float]]:
    return [[lat, lon] for lon, lat in vertices]


def write_plan(path: Path) -> None:
    home = FIELD[0]
    survey = {
        "TransectStyleComplexItem": {
            "CameraCalc": {"CameraName": "Manual (no camera specs)", "DistanceToSurface": 7, "version": 1},
            "CameraShots": 0,
            "Items": [],
            "TurnAroundDistance": 5,
            "VisualTransectPoints": [],
            "version": 1,
        },
        "angle": 0,
        "complexItemType": "survey",
        "entryLocation": 0,
        "flyAlternateTransects": False,
        "polygon": latlon(FIELD),
        "splitConcavePolygons": False,
        "type": "ComplexItem",
        "version": 5,
    }
    plan = {
        "fileType": "Plan",
        "geoFence": {
            "circles": [
                {"circle": {"center": [PYLON[1], PYLON[0]], "radius": PYLON_RADIUS_M}, "inclusion": False, "version": 1}
            ],
            "polygons": [{"inclusion": False, "polygon": latlon(POND), "version": 1}],
            "version": 2,
        },
        "groundStation": "QGroundControl",
        "mission": {
            "cruiseSpeed": 15,
            "firmwareType": 3,
            "globalPlanAltitudeMode": 1,
            "hoverSpeed": 2,
            "items": [survey],
            "plannedHomePosition": [home[1], home[0], 450.0],
            "vehicleType": 2,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }
    path.write_text(json.dumps(plan, indent=4) + "\n", encoding="utf-8")


if __name__ == "__main__":
    write_vector(HERE / "farm.geojson", "GeoJSON")
    write_vector(HERE / "farm.kml", "KML")
    write_plan(HERE / "farm.plan")
