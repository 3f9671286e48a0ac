"""Writes ``weedmap000.geojson``, WeedMap field 000's outline as a grower's boundary (its field
mask, vectorised and simplified to 30 cm, placed at ETH's Eschikon research station), and
``../missions/weedmap000_area.yaml``, a mission over that boundary with the label image placed
under it as the world (its centre and rotation in the boundary's own field frame). Run from
this folder with the shared data beside the checkout: ``python make_weedmap000.py``."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pyogrio.raw
import shapely
from rasterio.features import shapes

from agent.boundary import place, polygon_from_lonlat
from agent.geo import GeoFrame
from sim.field import Field

HERE = Path(__file__).parent
IMAGE = HERE / "../../../shared/data/weedmap/000_gt.png"
GSD_M = 0.0104
SIMPLIFY_M = 0.3  # the outline kept within 30 cm of the field mask's edge
AT = GeoFrame(47.4497, 8.6823)  # the image's south-west corner on Earth (image x east, y north)


def main() -> None:
    field = Field.from_label_image(IMAGE, GSD_M)
    from affine import Affine

    parts = [shapely.geometry.shape(g) for g, v in shapes(field.field_mask.view(np.uint8),
             transform=Affine(GSD_M, 0, 0, 0, GSD_M, 0)) if v == 1]  # fmt: skip
    outline = max(parts, key=lambda p: p.area)
    outline = shapely.Polygon(outline.exterior).simplify(SIMPLIFY_M)
    lat, lon = AT.field_to_wgs84(*np.asarray(outline.exterior.coords)[:-1].T)
    lonlat = [(round(float(o), 9), round(float(a), 9)) for a, o in zip(lat, lon)]
    path = HERE / "weedmap000.geojson"
    path.unlink(missing_ok=True)
    polygon = shapely.Polygon(lonlat)
    pyogrio.raw.write(
        str(path),
        geometry=np.array([shapely.to_wkb(polygon)], dtype=object),
        field_data=[np.array(["weedmap-000"], dtype=object)],
        fields=["name"],
        driver="GeoJSON",
        geometry_type="Polygon",
        crs="EPSG:4326",
        layer_options={"RFC7946": "YES"},
    )
    north_up = placement(lonlat, field, 0.0)
    along_edge = placement(lonlat, field, None)
    cx, cy, rotation = along_edge
    mission = f"""# WeedMap field 000 as a grower would give it: its boundary from a GeoJSON
# (../fields/weedmap000.geojson, the field mask's outline), the label image placed under it as the
# simulator's world. The field frame is the boundary's own (x along its dominant edge), so the
# image lies turned in it; make_weedmap000.py wrote both files. The same field as weedmap000.yaml.
name: weedmap000-area
seed: 0
budget_s: 2400.0
area:
  file: ../fields/weedmap000.geojson
world:
  image: ../../../shared/data/weedmap/000_gt.png
  gsd_m: {GSD_M}
  centre_m: [{cx:.4f}, {cy:.4f}]
  rotation_deg: {rotation:.4f}
planner:
  kind: ipp
"""
    (HERE / "../missions/weedmap000_area.yaml").write_text(mission, encoding="utf-8")
    sweep = f"""# planners_000_2400s.yaml over WeedMap 000 given as a grower's boundary with the label image
# under it: the field frame north-up as the image's (area.heading_deg 0) and along the boundary's
# dominant edge (null), the world placed under each; make_weedmap000.py wrote it.
name: planners_000_area_2400s
base: ../missions/weedmap000_area.yaml
axes:
  planner.kind: [ipp, lawnmower, oracle, random]
  planner.objective: [paper, weed]
zip:
  - area.heading_deg: [0.0, null]
    world.centre_m: [[{north_up[0]:.4f}, {north_up[1]:.4f}], [{cx:.4f}, {cy:.4f}]]
    world.rotation_deg: [{north_up[2]:.4f}, {rotation:.4f}]
starts: {{random: 10, seed: 0}}
run_timeout_s: 3600
"""
    (HERE / "../sweeps/planners_000_area_2400s.yaml").write_text(sweep, encoding="utf-8")
    print(f"{len(lonlat)} vertices, {outline.area:.1f} m²; image centre ({cx:.2f}, {cy:.2f}) m, turned {rotation:.3f}°")


def placement(lonlat: list[tuple[float, float]], field: Field, heading_deg: float | None) -> tuple[float, float, float]:
    """Where the image lies in the boundary's frame (``heading_deg`` as ``area.heading_deg``): its
    centre (m) and the turn of its +x axis (degrees counter-clockwise)."""
    frame = place(polygon_from_lonlat(lonlat), heading_deg=heading_deg).frame
    w, h = field.width_m, field.height_m
    centre_lat, centre_lon = AT.field_to_wgs84(w / 2, h / 2)
    east_lat, east_lon = AT.field_to_wgs84(w / 2 + 10.0, h / 2)
    cx, cy = (float(v) for v in frame.wgs84_to_field(centre_lat, centre_lon))
    ex, ey = (float(v) for v in frame.wgs84_to_field(east_lat, east_lon))
    return cx, cy, math.degrees(math.atan2(ey - cy, ex - cx))


if __name__ == "__main__":
    main()
