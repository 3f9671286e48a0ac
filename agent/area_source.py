"""The mission's ``area:`` resolved: the boundary and no-fly zones read, placed in the field frame.

A boundary in WGS84 (a file, or inline ``vertices_latlon_deg``) fixes its own field frame: a
tangent plane at its centroid, +x along its dominant edge (or +y at ``heading_deg``), shifted so
the bounding box starts at (0, 0) (``agent.boundary.place``). Inline ``vertices_m`` are in the
mission's own field frame, placed on Earth by the ``autopilot`` section as a ``field:`` is. Each
no-fly zone is grown by its margin; what is left of the boundary is the mapped area. Every
refusal is a ``ConfigError`` naming the key.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from agent.area import AreaGeometry
from agent.config import MIN_FIELD_SIDE_M, AreaConfig, ConfigError, MissionConfig
from agent.extras import require
from agent.geo import GeoFrame

MIN_MAPPED_M2 = 1.0


@dataclass(frozen=True)
class ResolvedArea:
    """The area in the field frame (what a user should know of it in ``geometry.warnings``), its
    place on Earth (None: the ``autopilot`` section places it) and the take-off point it names
    (None: ``vehicle.start_m`` or the area's centre)."""

    geometry: AreaGeometry
    geo: GeoFrame | None
    start_m: tuple[float, float] | None


def _grown(poly: Any, margin_m: float) -> Any:
    return poly if margin_m == 0 else poly.buffer(margin_m, join_style="mitre")


def _field_m_polygon(vertices: list[tuple[float, float]], key: str) -> Any:
    import shapely
    from shapely.validation import explain_validity

    poly = shapely.Polygon(vertices)
    if not poly.is_valid:
        raise ConfigError([f"{key}: the polygon is not valid ({explain_validity(poly)})"])
    if poly.area < MIN_MAPPED_M2:
        raise ConfigError([f"{key}: the polygon encloses {poly.area:.3g} m², expected at least {MIN_MAPPED_M2:g} m²"])
    return poly


def _vertices_m_area(mission: MissionConfig, a: AreaConfig) -> ResolvedArea:
    assert a.vertices_m is not None
    outline = _field_m_polygon([(float(x), float(y)) for x, y in a.vertices_m], "area.vertices_m")
    x0, y0, x1, y1 = outline.bounds
    if x0 < 0 or y0 < 0:
        raise ConfigError(
            [f"area.vertices_m: the field frame holds the area at x, y >= 0, got a vertex at ({x0:g}, {y0:g}) m"]
        )
    zones = []
    for k, e in enumerate(a.exclusions):
        margin = a.exclusion_margin_m if e.margin_m is None else e.margin_m
        if e.vertices_m is not None:
            zone = _field_m_polygon([(float(x), float(y)) for x, y in e.vertices_m], f"area.exclusions.{k}.vertices_m")
        else:
            raise ConfigError(
                [
                    f"area.exclusions.{k}: with the area in field metres (vertices_m) its no-fly zones are too "
                    "(vertices_m); give the area in WGS84 (file or vertices_latlon_deg) to use files, "
                    "WGS84 vertices or circles"
                ]
            )
        zones.append(_grown(zone, margin))
    return _checked(
        mission, AreaGeometry(outline, tuple(zones), "x, y: the mission's field frame (autopilot section)"), None, None
    )


def _geo_area(mission: MissionConfig, a: AreaConfig) -> ResolvedArea:
    from agent.boundary import (
        BoundaryError,
        Circle,
        NamedPolygon,
        place,
        polygon_from_lonlat,
        read_area,
        read_no_fly,
        read_plan,
        read_polygons,
    )

    warnings: list[str] = []
    plan_home: tuple[float, float] | None = None
    zones: list[tuple[str, Any, float]] = []  # (key, WGS84 polygon or circle, margin)
    try:
        if a.file is not None:
            outline: Any = read_area(a.file, feature=a.feature, make_valid=a.make_valid)
            if a.file.suffix.lower() == ".plan":
                plan = read_plan(a.file, make_valid=a.make_valid)
                plan_home = plan.planned_home
                zones += [(f"area.file ({a.file.name})", z, a.exclusion_margin_m) for z in plan.no_fly_zones()]
        else:
            assert a.vertices_latlon_deg is not None
            lonlat = [(lon, lat) for lat, lon in a.vertices_latlon_deg]
            outline = polygon_from_lonlat(lonlat, where="area.vertices_latlon_deg", make_valid=a.make_valid)
    except BoundaryError as exc:
        raise ConfigError([f"area: {exc}"]) from None
    if isinstance(outline, NamedPolygon):
        warnings += list(outline.warnings)
    for k, e in enumerate(a.exclusions):
        key = f"area.exclusions.{k}"
        margin = a.exclusion_margin_m if e.margin_m is None else e.margin_m
        if e.vertices_m is not None:
            raise ConfigError(
                [f"{key}: vertices_m need a field frame; with the area in WGS84 give vertices_latlon_deg"]
            )
        try:
            found: list[Any]
            if e.file is not None and e.feature is not None:
                found = read_polygons(e.file, feature=e.feature)
            elif e.file is not None:
                found = read_no_fly(e.file)
            elif e.circle is not None:
                found = [Circle(lon_deg=e.circle.lon_deg, lat_deg=e.circle.lat_deg, radius_m=e.circle.radius_m)]
            else:
                assert e.vertices_latlon_deg is not None
                found = [polygon_from_lonlat([(lon, lat) for lat, lon in e.vertices_latlon_deg], where=key)]
        except BoundaryError as exc:
            raise ConfigError([f"{key}: {exc}"]) from None
        zones += [(key, z, margin) for z in found]
    try:
        placed = place(outline, [], heading_deg=a.heading_deg)
        grown = [
            place(outline, [z], heading_deg=a.heading_deg, exclusion_margin_m=m).exclusions_m[0] for _, z, m in zones
        ]
    except BoundaryError as exc:
        raise ConfigError([f"area: {exc}"]) from None
    warnings += list(placed.warnings)
    frame = placed.frame
    start = None
    takeoff = a.takeoff_latlon_deg
    if takeoff is None and mission.vehicle.start_m is None and plan_home is not None:
        takeoff = (plan_home[1], plan_home[0])
    if takeoff is not None:
        x, y = frame.wgs84_to_field(takeoff[0], takeoff[1])
        start = (float(x), float(y))
    geometry = AreaGeometry(placed.outline_m, tuple(grown), placed.x_axis, warnings=tuple(warnings))
    return _checked(mission, geometry, frame, start)


def _checked(
    mission: MissionConfig, geometry: AreaGeometry, geo: GeoFrame | None, start: tuple[float, float] | None
) -> ResolvedArea:
    """Refuse what cannot be flown: a no-fly zone that covers the area, a field too small."""
    warnings = list(geometry.warnings)
    if geometry.mapped_m.is_empty or geometry.mapped_m.area < MIN_MAPPED_M2:
        raise ConfigError(["area: its no-fly zones (grown by their margins) cover the whole area: nothing to map"])
    for k, zone in enumerate(geometry.exclusions_m):
        if not zone.intersects(geometry.outline_m):
            warnings.append(f"area: no-fly zone {k} lies wholly outside the boundary")
    width, height = geometry.size_m
    if max(width, height) < MIN_FIELD_SIDE_M:
        raise ConfigError(
            [f"area: the boundary spans {width:.1f} x {height:.1f} m, expected at least {MIN_FIELD_SIDE_M:g} m a side"]
        )
    if start is None and mission.vehicle.start_m is not None:
        start = (float(mission.vehicle.start_m[0]), float(mission.vehicle.start_m[1]))
    if start is not None:
        import shapely

        if not geometry.outline_m.buffer(mission.failsafe.geofence_margin_m).covers(shapely.Point(start)):
            raise ConfigError(
                [
                    f"area: the take-off point ({start[0]:.1f}, {start[1]:.1f}) m lies outside the boundary grown "
                    f"by failsafe.geofence_margin_m {mission.failsafe.geofence_margin_m} m"
                ]
            )
        for k, zone in enumerate(geometry.exclusions_m):
            if zone.covers(shapely.Point(start)):
                raise ConfigError(
                    [f"area: the take-off point ({start[0]:.1f}, {start[1]:.1f}) m is in no-fly zone {k}"]
                )
    return ResolvedArea(replace(geometry, warnings=tuple(warnings)), geo, start)


def resolve_area(mission: MissionConfig) -> ResolvedArea:
    """The mission's ``area:`` in the field frame; ``ConfigError`` for what cannot be flown."""
    a = mission.area
    if a is None:
        raise ValueError("the mission has no 'area:' (its field is its area)")
    require("rasterio", "a mission area (area:)")
    if a.vertices_m is not None:
        return _vertices_m_area(mission, a)
    return _geo_area(mission, a)
