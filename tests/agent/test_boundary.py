"""Field boundaries from GIS files and QGC plans, refused with one line each, placed in field metres."""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyogrio.raw
import pytest
import shapely
from boundary_files import (
    FIELD,
    POND,
    PYLON,
    PYLON_RADIUS_M,
    kmz_from_kml,
    reprojected,
    write_plan,
    write_vector,
    zip_shapefile,
)
from pyproj import Geod
from shapely.geometry import LineString, MultiPolygon, Point, Polygon

from agent.boundary import (
    BoundaryError,
    Circle,
    NamedPolygon,
    PlacedArea,
    check_near,
    distance_to_km,
    place,
    polygon_from_field_m,
    polygon_from_lonlat,
    read_area,
    read_no_fly,
    read_plan,
    read_polygons,
)
from agent.geo import GeoFrame

UTM32N = "EPSG:32632"
GEOD = Geod(ellps="WGS84")


def vertices_m(placed: PlacedArea) -> np.ndarray:
    return np.asarray(placed.outline_m.exterior.coords)


def one_line(e: pytest.ExceptionInfo[BoundaryError]) -> str:
    message = str(e.value)
    assert "\n" not in message
    return message


def offset(lonlat: tuple[float, float], east_m: float, north_m: float) -> tuple[float, float]:
    """A point ``east_m``/``north_m`` from ``lonlat`` on the tangent plane there."""
    lat, lon, _ = GeoFrame(lonlat[1], lonlat[0]).enu_to_geodetic(east_m, north_m)
    return float(lon), float(lat)


def rectangle_lonlat(
    width_m: float, height_m: float, angle_deg: float, at: tuple[float, float]
) -> list[tuple[float, float]]:
    """A width × height rectangle centred at ``at`` whose ``width`` side runs ``angle_deg`` counter-clockwise
    from east (on the tangent plane at its centre: north elsewhere turns by the meridians' convergence)."""
    a = math.radians(angle_deg)
    u, v = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
    corner = -(width_m * u + height_m * v) / 2
    corners = [corner, corner + width_m * u, corner + width_m * u + height_m * v, corner + height_m * v]
    return [offset(at, float(c[0]), float(c[1])) for c in corners]


# ---- files written by the libraries' writers --------------------------------------------------------


def geojson(d: Path) -> Path:
    return write_vector(d / "field.geojson", [Polygon(FIELD)], driver="GeoJSON", names=["Hinterfeld"], ids=["F-12"])


def kml(d: Path) -> Path:
    return write_vector(d / "field.kml", [Polygon(FIELD)], driver="LIBKML", names=["Hinterfeld"], ids=["F-12"])


def kmz(d: Path) -> Path:
    plain = write_vector(d / "plain.kml", [Polygon(FIELD)], driver="KML", names=["Hinterfeld"], name_field="Name")
    return kmz_from_kml(plain, d / "field.kmz")


def plan(d: Path) -> Path:
    return write_plan(d / "field.plan", surveys=[FIELD], fence_polygons=[(POND, False)])


def shapefile(d: Path) -> Path:
    return write_vector(d / "field.shp", [Polygon(FIELD)], driver="ESRI Shapefile", names=["Hinterfeld"])


def utm_shapefile(d: Path) -> Path:
    return write_vector(d / "utm.shp", [reprojected(Polygon(FIELD), UTM32N)], driver="ESRI Shapefile", crs=UTM32N)


def zipped_utm_shapefile(d: Path) -> Path:
    (d / "zipped").mkdir()
    shp = write_vector(
        d / "zipped" / "field.shp", [reprojected(Polygon(FIELD), UTM32N)], driver="ESRI Shapefile", crs=UTM32N
    )
    return zip_shapefile(shp, d / "field.zip", folder="export/")


WRITERS: dict[str, Callable[[Path], Path]] = {
    "kml": kml,
    "kmz": kmz,
    "plan": plan,
    "shp": shapefile,
    "shp-utm-prj": utm_shapefile,
    "zip-shp-utm": zipped_utm_shapefile,
}


@pytest.mark.parametrize("kind", list(WRITERS))
def test_the_same_field_in_any_file_lands_on_the_same_field_metres(tmp_path: Path, kind: str) -> None:
    """GeoJSON, KML, KMZ, a QGC plan, Shapefiles (WGS84; UTM with .prj; zipped UTM) -> the same
    outline_m vertices, to 1 cm, though some writers turn the ring (GeoJSON and KML counter-clockwise,
    Shapefile clockwise) and the UTM ones go through a projection and back."""
    reference = place(read_area(geojson(tmp_path)))
    other = place(read_area(WRITERS[kind](tmp_path)))
    a, b = vertices_m(reference), vertices_m(other)
    assert a.shape == b.shape == (len(FIELD) + 1, 2)
    assert np.abs(a - b).max() < 0.01
    assert abs(reference.frame.heading_deg - other.frame.heading_deg) < 1e-6
    assert reference.size_m == pytest.approx(other.size_m, abs=0.01)


def test_placed_field_starts_at_the_origin_and_keeps_its_area(tmp_path: Path) -> None:
    placed = place(read_area(geojson(tmp_path)))
    minx, miny, maxx, maxy = placed.outline_m.bounds
    assert (minx, miny) == (pytest.approx(0.0, abs=1e-9), pytest.approx(0.0, abs=1e-9))
    assert placed.size_m == pytest.approx((maxx, maxy))
    geodesic_m2 = abs(GEOD.geometry_area_perimeter(Polygon(FIELD))[0])
    assert placed.area_ha == pytest.approx(geodesic_m2 / 1e4, rel=1e-5)
    assert 1.0 < placed.area_ha < 2.0
    # counter-clockwise, starting at the vertex nearest the bounding box's origin
    assert placed.outline_m.exterior.is_ccw
    start = vertices_m(placed)[0]
    assert np.hypot(*start) == pytest.approx(min(np.hypot(x, y) for x, y in vertices_m(placed)))
    # the anchor is the outline's centroid
    c = placed.outline_m.centroid
    assert (c.x, c.y) == (
        pytest.approx(placed.frame.anchor_xy_m[0], abs=1e-6),
        pytest.approx(placed.frame.anchor_xy_m[1], abs=1e-6),
    )


def test_field_metres_and_wgs84_round_trip_under_a_millimetre(tmp_path: Path) -> None:
    placed = place(read_area(kml(tmp_path)))
    frame = placed.frame
    lonlat = np.asarray(FIELD)
    x, y = frame.wgs84_to_field(lonlat[:, 1], lonlat[:, 0])
    lat, lon = frame.field_to_wgs84(x, y)
    back_x, back_y = frame.wgs84_to_field(lat, lon)
    _, _, d_m = GEOD.inv(lon, lat, lonlat[:, 0], lonlat[:, 1])
    assert np.max(d_m) < 1e-3
    assert np.max(np.hypot(back_x - x, back_y - y)) < 1e-3
    # each vertex of outline_m goes back onto one of the file's vertices
    ring = vertices_m(placed)[:-1]
    lat, lon = frame.field_to_wgs84(ring[:, 0], ring[:, 1])
    for la, lo in zip(lat, lon):
        _, _, d_m = GEOD.inv(np.full(len(FIELD), lo), np.full(len(FIELD), la), lonlat[:, 0], lonlat[:, 1])
        assert np.min(d_m) < 1e-3


# ---- the frame's axes ---------------------------------------------------------------------------


@pytest.mark.parametrize("angle_deg", [30.0, -25.0, 0.0, 89.0, 120.0])
def test_x_axis_runs_along_the_dominant_edge_of_a_turned_rectangle(angle_deg: float) -> None:
    """A 200 m × 80 m rectangle whose long side runs ``angle_deg`` counter-clockwise from east: the
    +x axis lies along the long side, pointing into the eastern half, so its compass bearing is
    90° - angle (mod 180°, in [0°, 180°)) and GeoFrame's heading (the bearing of +y) is that minus 90°."""
    placed = place(Polygon(rectangle_lonlat(200.0, 80.0, angle_deg, (8.68, 47.45))))
    bearing = (90.0 - angle_deg) % 180.0
    assert placed.x_axis == f"x along the dominant edge, bearing {bearing:.1f}°"
    turn = (placed.frame.heading_deg - (bearing - 90.0)) % 360.0
    assert min(turn, 360.0 - turn) < 1e-6
    assert placed.size_m == pytest.approx((200.0, 80.0), abs=1e-3)
    np.testing.assert_allclose(
        vertices_m(placed)[:-1], [[0.0, 0.0], [200.0, 0.0], [200.0, 80.0], [0.0, 80.0]], atol=1e-3
    )


def test_thirty_degree_rectangle_has_its_x_axis_at_bearing_sixty() -> None:
    """The convention spelled out once: a long side turned 30° counter-clockwise from east has the compass
    bearing 60°; the frame's heading_deg (bearing of +y) is then 330°."""
    placed = place(Polygon(rectangle_lonlat(150.0, 60.0, 30.0, (8.68, 47.45))))
    assert placed.x_axis == "x along the dominant edge, bearing 60.0°"
    assert placed.frame.heading_deg == pytest.approx(330.0)
    # the field's +x unit vector, seen in east/north metres, points 30° above east
    e, n = placed.frame.field_to_enu(placed.frame.anchor_xy_m[0] + 1.0, placed.frame.anchor_xy_m[1])
    assert math.degrees(math.atan2(float(n), float(e))) == pytest.approx(30.0)


def test_dominant_direction_is_the_one_carrying_most_boundary_length() -> None:
    """A staircase: its single longest edge (120 m, north-east) loses to the direction of four shorter edges
    (4 × 50 m, due east, with their near-parallel neighbours within 5°): most boundary length wins."""
    at = (8.68, 47.45)
    pts_m = [(0, 0), (50, 0), (50, 10), (100, 10), (100, 20), (150, 21), (150, 30), (200, 30), (115.1, 114.9), (0, 60)]
    placed = place(Polygon([offset(at, x, y) for x, y in pts_m]))
    bearing = float(re.fullmatch(r"x along the dominant edge, bearing (\S+)°", placed.x_axis).group(1))  # type: ignore[union-attr]
    assert 88.0 < bearing < 90.0  # east, pulled a little north by the 1.1° edge


@pytest.mark.parametrize("angle_deg", [0.0, 20.0, 45.0])
def test_a_square_gives_the_same_axis_whatever_its_ring_start_and_winding(angle_deg: float) -> None:
    """Two directions of equal length: the tie goes to the one nearer east (then the one north of east),
    not to whichever edge the file happens to list first."""
    corners = rectangle_lonlat(100.0, 100.0, angle_deg, (8.68, 47.45))
    axes = set()
    for k in range(4):
        ring = corners[k:] + corners[:k]
        for vertices in (ring, ring[::-1]):
            placed = place(Polygon(vertices))
            axes.add(placed.x_axis)
            assert placed.size_m == pytest.approx((100.0, 100.0), abs=1e-3)
    assert axes == {f"x along the dominant edge, bearing {90.0 - angle_deg:.1f}°"}


def test_a_given_heading_is_geoframes_and_the_box_still_starts_at_zero(tmp_path: Path) -> None:
    placed = place(read_area(geojson(tmp_path)), heading_deg=15.0)
    assert placed.frame.heading_deg == pytest.approx(15.0)
    assert placed.x_axis == "x along bearing 105.0° (heading_deg 15 given)"
    assert placed.outline_m.bounds[:2] == (pytest.approx(0.0, abs=1e-9), pytest.approx(0.0, abs=1e-9))


# ---- picking a feature ------------------------------------------------------------------------------


def three_fields(d: Path) -> Path:
    south = Polygon(rectangle_lonlat(100.0, 50.0, 10.0, (8.69, 47.44)))
    east = Polygon(rectangle_lonlat(80.0, 60.0, 0.0, (8.70, 47.45)))
    return write_vector(
        d / "farm.geojson",
        [Polygon(FIELD), south, east],
        driver="GeoJSON",
        names=["Hinterfeld", "Suedacker", "Ostwiese"],
        ids=["F-12", "F-13", "F-14"],
    )


def test_feature_by_name_by_id_and_by_index(tmp_path: Path) -> None:
    path = three_fields(tmp_path)
    (by_name,) = read_polygons(path, feature="Suedacker")
    (by_id,) = read_polygons(path, feature="F-13")
    (by_index,) = read_polygons(path, feature=1)
    assert by_name.polygon.equals(by_id.polygon) and by_name.polygon.equals(by_index.polygon)
    assert (by_name.name, by_name.id, by_name.index) == ("Suedacker", "F-13", 1)
    (field,) = read_polygons(kml(tmp_path), feature="F-12")  # KML: the Placemark's id
    assert field.name == "Hinterfeld"


def test_feature_by_fid_where_there_is_no_id_attribute(tmp_path: Path) -> None:
    path = write_vector(
        tmp_path / "fields.shp", [Polygon(FIELD), Polygon(POND)], driver="ESRI Shapefile", names=["a", "b"]
    )
    (p,) = read_polygons(path, feature="1")
    assert p.name == "b" and p.id == "1"


def test_several_features_without_a_choice_are_listed(tmp_path: Path) -> None:
    with pytest.raises(BoundaryError) as e:
        read_polygons(three_fields(tmp_path))
    assert one_line(e) == (
        f"{tmp_path / 'farm.geojson'}: 3 polygon features, feature= needed (a name, id or index): "
        "feature #0 'Hinterfeld' (id 'F-12'), feature #1 'Suedacker' (id 'F-13'), feature #2 'Ostwiese' (id 'F-14')"
    )
    assert len(read_polygons(three_fields(tmp_path), all_features=True)) == 3


def test_a_name_not_there_lists_those_that_are(tmp_path: Path) -> None:
    with pytest.raises(BoundaryError) as e:
        read_polygons(three_fields(tmp_path), feature="Nordhang")
    assert one_line(e) == (
        f"{tmp_path / 'farm.geojson'}: no feature named 'Nordhang' (by name, id or FID); it holds "
        "feature #0 'Hinterfeld' (id 'F-12'), feature #1 'Suedacker' (id 'F-13'), feature #2 'Ostwiese' (id 'F-14')"
    )


def test_an_index_out_of_range_says_the_range(tmp_path: Path) -> None:
    with pytest.raises(BoundaryError) as e:
        read_polygons(three_fields(tmp_path), feature=3)
    assert one_line(e).endswith("feature index 3 out of range; the layer holds 3 features (0..2)")


def test_multipolygon_of_one_part_is_taken_of_two_parts_refused_unless_asked(tmp_path: Path) -> None:
    one = write_vector(tmp_path / "one.geojson", [MultiPolygon([Polygon(FIELD)])], driver="GeoJSON", names=["m"])
    (p,) = read_polygons(one)
    assert p.polygon.equals(Polygon(FIELD)) and p.part is None
    far = Polygon(rectangle_lonlat(50.0, 50.0, 0.0, (8.69, 47.45)))
    two = write_vector(tmp_path / "two.geojson", [MultiPolygon([Polygon(FIELD), far])], driver="GeoJSON", names=["m"])
    with pytest.raises(BoundaryError) as e:
        read_polygons(two)
    assert one_line(e) == (
        f"{two}: feature #0 'm': a MultiPolygon of 2 polygons; one polygon is needed (split the feature, or pass "
        "all_parts=True to take each part)"
    )
    assert [q.part for q in read_polygons(two, all_parts=True)] == [0, 1]


def test_points_or_lines_only_are_refused(tmp_path: Path) -> None:
    lines = write_vector(tmp_path / "track.geojson", [LineString(FIELD)], driver="GeoJSON", names=["track"])
    with pytest.raises(BoundaryError) as e:
        read_polygons(lines)
    assert one_line(e) == f"{lines}: no polygon features (it holds LineString); polygon features are needed"
    points = write_vector(tmp_path / "pts.geojson", [Point(PYLON)], driver="GeoJSON", names=["pylon"])
    with pytest.raises(BoundaryError) as e:
        read_polygons(points)
    assert one_line(e) == f"{points}: no polygon features (it holds Point); polygon features are needed"


def test_picking_a_point_feature_by_name_says_a_polygon_is_needed(tmp_path: Path) -> None:
    path = write_vector(
        tmp_path / "mixed.kml", [Polygon(FIELD), Point(PYLON)], driver="LIBKML", names=["field", "pylon"]
    )
    with pytest.raises(BoundaryError) as e:
        read_polygons(path, feature="pylon")
    assert one_line(e) == (
        f"{path}: feature #1 'pylon' (id 'mixed.2'): is a Point; a Polygon (or a one-part MultiPolygon) is needed"
    )
    (field,) = read_polygons(path)  # the one polygon feature, the point beside it left alone
    assert field.name == "field"


# ---- CRS -----------------------------------------------------------------------------------------


def test_shapefile_without_prj_in_lonlat_is_taken_as_wgs84_with_a_warning(tmp_path: Path) -> None:
    path = write_vector(tmp_path / "noprj.shp", [Polygon(FIELD)], driver="ESRI Shapefile", crs=None)
    assert not (tmp_path / "noprj.prj").exists()
    (p,) = read_polygons(path)
    assert p.warnings == (f"{path}: no CRS declared (no .prj); its coordinates fit longitude/latitude, taken as WGS84",)
    assert place(p).warnings == list(p.warnings)
    assert np.abs(vertices_m(place(p)) - vertices_m(place(read_area(geojson(tmp_path))))).max() < 0.01


def test_shapefile_without_prj_in_utm_is_refused(tmp_path: Path) -> None:
    utm = reprojected(Polygon(FIELD), UTM32N)
    path = write_vector(tmp_path / "noprj_utm.shp", [utm], driver="ESRI Shapefile", crs=None)
    with pytest.raises(BoundaryError) as e:
        read_polygons(path)
    assert re.fullmatch(
        re.escape(f"{path}: a CRS that is not geographic and not declared (no .prj; coordinates reach ")
        + r"\S+, \S+"
        + re.escape("); WGS84 lon/lat or a declared CRS (a .prj beside the .shp) is needed"),
        one_line(e),
    )


def test_utm_shapefile_with_prj_matches_its_wgs84_twin(tmp_path: Path) -> None:
    (utm,) = read_polygons(utm_shapefile(tmp_path))
    (wgs,) = read_polygons(shapefile(tmp_path))
    assert utm.warnings == ()
    a, b = place(utm), place(wgs)
    assert np.abs(vertices_m(a) - vertices_m(b)).max() < 0.01
    # and the other way round: the same points in field metres through either frame
    xy_a = np.stack(a.frame.wgs84_to_field(np.asarray(FIELD)[:, 1], np.asarray(FIELD)[:, 0]), axis=1)
    xy_b = np.stack(b.frame.wgs84_to_field(np.asarray(FIELD)[:, 1], np.asarray(FIELD)[:, 0]), axis=1)
    assert np.abs(xy_a - xy_b).max() < 0.01


# ---- validity ------------------------------------------------------------------------------------


BOWTIE = [(8.68, 47.45), (8.6813, 47.4509), (8.6813, 47.45), (8.68, 47.4509)]


def test_self_intersection_is_refused_at_the_crossing(tmp_path: Path) -> None:
    path = write_vector(tmp_path / "bowtie.geojson", [Polygon(BOWTIE)], driver="GeoJSON", names=["bow"])
    with pytest.raises(BoundaryError) as e:
        read_polygons(path)
    assert one_line(e) == (
        f"{path}: feature #0 'bow': self-intersection at 8.6806500, 47.4504500 (lon, lat); a simple polygon is "
        "needed (or pass make_valid=True to keep the largest part of its repair)"
    )


def test_make_valid_keeps_the_largest_part_with_a_warning(tmp_path: Path) -> None:
    lopsided = [(8.68, 47.45), (8.6813, 47.4509), (8.6813, 47.4503), (8.68, 47.4509)]  # one lobe bigger
    path = write_vector(tmp_path / "lop.geojson", [Polygon(lopsided)], driver="GeoJSON", names=["lop"])
    (p,) = read_polygons(path, make_valid=True)
    assert p.polygon.is_valid
    assert len(p.warnings) == 1 and re.fullmatch(
        re.escape(f"{path}: feature #0 'lop': self-intersection at ")
        + r"\S+, \S+ \(lon, lat\): made valid, kept the largest of 2 part\(s\) \(\S+ m² of \S+ m²\)",
        p.warnings[0],
    )
    assert p.polygon.area > Polygon(lopsided).buffer(0).area / 2


def test_zero_and_tiny_areas_are_refused(tmp_path: Path) -> None:
    line = [(8.68, 47.45), (8.681, 47.45), (8.682, 47.45)]
    with pytest.raises(BoundaryError) as e:
        polygon_from_lonlat(line)
    assert one_line(e) == (
        "inline polygon: area 0 m²; a polygon of at least 1 m² is needed (all its vertices lie on one line)"
    )
    tiny = Polygon(rectangle_lonlat(0.5, 0.5, 0.0, (8.68, 47.45)))
    path = write_vector(tmp_path / "tiny.geojson", [tiny], driver="GeoJSON", names=["speck"])
    with pytest.raises(BoundaryError) as e:
        read_polygons(path)
    assert re.fullmatch(
        re.escape(f"{path}: feature #0 'speck': area ") + r"0\.2\d* m²; a polygon of at least 1 m² is needed",
        one_line(e),
    )


def test_coordinates_out_of_range_or_not_finite_are_refused(tmp_path: Path) -> None:
    with pytest.raises(BoundaryError) as e:
        polygon_from_lonlat([(8.68, 47.45), (8.69, 47.45), (8.69, 97.45)])
    assert one_line(e) == (
        "inline polygon: vertex 2 at lon 8.69, lat 97.45 is outside the ranges lon [-180, 180], lat (-90, 90); "
        "WGS84 longitude/latitude in degrees is needed"
    )
    with pytest.raises(BoundaryError) as e:
        polygon_from_lonlat([(8.68, 47.45), (math.nan, 47.45), (8.69, 47.46)])
    assert one_line(e) == "inline polygon: vertex 1 is not finite (nan, 47.45); finite coordinates are needed"
    # a GeoJSON written in metres by mistake (GDAL still calls it WGS84): out of range, refused
    utm = reprojected(Polygon(FIELD), UTM32N)
    metres = write_vector(tmp_path / "metres.geojson", [utm], driver="GeoJSON", rfc7946=False)
    with pytest.raises(BoundaryError) as e:
        read_polygons(metres)
    assert "is outside the ranges lon [-180, 180], lat (-90, 90)" in one_line(e)


def test_inline_field_metres_polygon_has_the_same_checks() -> None:
    square = polygon_from_field_m([(0, 0), (100, 0), (100, 50), (0, 50)])
    assert square.area == pytest.approx(5000.0) and square.exterior.is_ccw
    with pytest.raises(BoundaryError) as e:
        polygon_from_field_m([(0, 0), (10, 10), (10, 0), (0, 10)], where="mission.area.vertices_m")
    assert one_line(e) == (
        "mission.area.vertices_m: self-intersection at 5.000, 5.000 (x, y m); a simple polygon is needed (or pass "
        "make_valid=True to keep the largest part of its repair)"
    )
    with pytest.raises(BoundaryError) as e:
        polygon_from_field_m([(0, 0), (1, 2)])
    assert one_line(e) == "inline polygon: 2 vertices; at least 3 are needed"


# ---- QGC plans -------------------------------------------------------------------------------------


def test_plan_survey_fence_circles_and_home(tmp_path: Path) -> None:
    fence = [
        offset(FIELD[0], -30, -30),
        offset(FIELD[0], 200, -30),
        offset(FIELD[0], 200, 150),
        offset(FIELD[0], -30, 150),
    ]
    path = write_plan(
        tmp_path / "mission.plan",
        surveys=[FIELD],
        fence_polygons=[(fence, True), (POND, False)],
        fence_circles=[(PYLON, PYLON_RADIUS_M, False), (FIELD[0], 500.0, True)],
        home=(8.6799, 47.4499),
    )
    p = read_plan(path)
    assert len(p.survey) == 1 and len(p.inclusions) == 1 and len(p.exclusions) == 1 and len(p.circles) == 2
    assert p.planned_home == (8.6799, 47.4499)
    assert p.area().polygon.equals(Polygon(FIELD))  # the survey polygon, not the fence
    zones = p.no_fly_zones()
    assert zones[0] == p.exclusions[0]
    assert zones[1] == Circle(PYLON[0], PYLON[1], PYLON_RADIUS_M, False, "geofence circle 0 (exclusion)", str(path))
    assert len(zones) == 2


def test_plan_without_survey_takes_its_single_inclusion_fence(tmp_path: Path) -> None:
    path = write_plan(tmp_path / "fence.plan", fence_polygons=[(FIELD, True), (POND, False)], home=FIELD[0])
    placed = place(read_area(path), read_no_fly(path))
    reference = place(read_area(geojson(tmp_path)))
    assert np.abs(vertices_m(placed) - vertices_m(reference)).max() < 0.01
    assert len(placed.exclusions_m) == 1


def test_plan_with_several_candidates_asks_for_feature(tmp_path: Path) -> None:
    other = rectangle_lonlat(60.0, 40.0, 0.0, (8.69, 47.45))
    path = write_plan(tmp_path / "two.plan", fence_polygons=[(FIELD, True), (other, True)], home=FIELD[0])
    with pytest.raises(BoundaryError) as e:
        read_area(path)
    assert one_line(e) == f"{path}: 2 inclusion fence polygons, pass feature= (their index, 0..1) to pick one"
    assert read_area(path, feature=1).polygon.equals(polygon_from_lonlat(other))
    surveys = write_plan(tmp_path / "surveys.plan", surveys=[FIELD, other])
    with pytest.raises(BoundaryError) as e:
        read_area(surveys)
    assert one_line(e) == f"{surveys}: 2 survey polygons, pass feature= (their index, 0..1) to pick one"


def test_a_file_that_is_not_a_plan_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "fence.plan"
    path.write_text('{"fileType": "GeoFence", "version": 1}')
    with pytest.raises(BoundaryError) as e:
        read_plan(path)
    assert one_line(e) == f"{path}: fileType 'GeoFence'; a QGroundControl plan has fileType 'Plan'"


# ---- no-fly zones ----------------------------------------------------------------------------------


def test_pond_and_pylon_grown_by_the_margin_hold_all_that_is_within_it(tmp_path: Path) -> None:
    zones = write_vector(
        tmp_path / "nofly.kml",
        [Polygon(POND), Point(PYLON)],
        driver="LIBKML",
        names=["pond", "pylon"],
    )
    read = read_no_fly(zones, point_radius_m=PYLON_RADIUS_M)
    assert isinstance(read[0], NamedPolygon) and isinstance(read[1], Circle)
    margin_m = 3.0
    placed = place(read_area(geojson(tmp_path)), read, exclusion_margin_m=margin_m)
    pond_m, pylon_m = placed.exclusions_m
    raw_pond = place(read_area(geojson(tmp_path)), read[:1]).exclusions_m[0]
    assert pond_m.covers(raw_pond.buffer(margin_m, quad_segs=64).buffer(-1e-6))  # the true offset, inside
    cx, cy = (float(v) for v in placed.frame.wgs84_to_field(PYLON[1], PYLON[0]))
    true_circle = Point(cx, cy).buffer(PYLON_RADIUS_M + margin_m - 1e-9, quad_segs=256)  # touches at tangents
    assert pylon_m.covers(true_circle)
    assert pylon_m.area < true_circle.area * 1.01
    assert placed.warnings == []


def test_a_point_without_radius_is_refused(tmp_path: Path) -> None:
    zones = write_vector(tmp_path / "pylon.geojson", [Point(PYLON)], driver="GeoJSON", names=["pylon"])
    with pytest.raises(BoundaryError) as e:
        read_no_fly(zones)
    assert one_line(e) == (
        f"{zones}: feature #0 'pylon': a Point with no radius; a radius_m attribute or point_radius_m= is needed"
    )
    with_radius = write_vector(
        tmp_path / "pylon_r.geojson", [Point(PYLON)], driver="GeoJSON", names=["pylon"], extra={"radius_m": [7.5]}
    )
    (c,) = read_no_fly(with_radius)
    assert isinstance(c, Circle) and c.radius_m == 7.5


def test_an_exclusion_covering_the_outline_is_refused(tmp_path: Path) -> None:
    field = read_area(geojson(tmp_path))
    everything = Circle(PYLON[0], PYLON[1], 400.0, name="farmyard")
    with pytest.raises(BoundaryError) as e:
        place(field, [everything])
    assert one_line(e) == (
        f"{tmp_path / 'field.geojson'}: feature #0 'Hinterfeld' (id 'F-12'): no-fly zone 0 (inline circle: farmyard) "
        "(grown by 0 m) covers the whole outline; a no-fly zone must leave some of the field to fly"
    )


def test_an_exclusion_outside_the_outline_is_kept_with_a_warning(tmp_path: Path) -> None:
    field = read_area(geojson(tmp_path))
    away = Circle(*offset(FIELD[0], -100.0, -100.0), radius_m=10.0, name="barn")
    placed = place(field, [Polygon(POND), away])
    assert len(placed.exclusions_m) == 2
    assert placed.exclusion_names == ["no-fly zone 0", "no-fly zone 1 (inline circle: barn)"]
    assert placed.warnings == [
        f"{tmp_path / 'field.geojson'}: feature #0 'Hinterfeld' (id 'F-12'): no-fly zone 1 (inline circle: barn) lies "
        "wholly outside the outline (kept)"
    ]


# ---- distance from a reference point --------------------------------------------------------------


def test_a_boundary_far_from_home_is_refused(tmp_path: Path) -> None:
    placed = place(read_area(geojson(tmp_path)))
    assert distance_to_km(placed, 47.4505, 8.681) == 0.0  # inside
    lon, lat = offset(FIELD[0], -300.0, 0.0)  # 300 m west of the westernmost part, more or less
    assert 0.2 < distance_to_km(placed, lat, lon) < 0.31
    check_near(placed, lat, lon, max_km=1.0)
    with pytest.raises(BoundaryError) as e:
        check_near(placed, -47.45, -171.32, max_km=5.0)  # the antipode of the field
    assert re.fullmatch(
        re.escape(f"{tmp_path / 'field.geojson'}: feature #0 'Hinterfeld' (id 'F-12'): the boundary is ")
        + r"200\d\d\.\d{3} km"
        + re.escape(" from the reference point (lat -47.4500000, lon -171.3200000); at most 5 km is allowed"),
        one_line(e),
    )


def test_a_file_of_several_layers_needs_layer(tmp_path: Path) -> None:
    path = tmp_path / "farm.gpkg"
    for layer, geometry in (("fields", Polygon(FIELD)), ("ponds", Polygon(POND))):
        pyogrio.raw.write(
            str(path),
            geometry=np.array([shapely.to_wkb(geometry)], dtype=object),
            field_data=[np.array([layer], dtype=object)],
            fields=["name"],
            driver="GPKG",
            layer=layer,
            geometry_type="Polygon",
            crs="EPSG:4326",
            append=path.exists(),
        )
    with pytest.raises(BoundaryError) as e:
        read_polygons(path)
    assert one_line(e) == f"{path}: 2 layers hold polygon features ('fields', 'ponds'); pass layer= to pick one"
    (p,) = read_polygons(path, layer="ponds")
    assert p.layer == "ponds" and p.polygon.equals(polygon_from_lonlat(POND))
    with pytest.raises(BoundaryError) as e:
        read_polygons(path, layer="barns")
    assert one_line(e) == f"{path}: no layer 'barns'; it holds 'fields', 'ponds'"
