"""The mission's ``area:`` resolved: the boundary and no-fly zones read, placed in the field frame.

A boundary in WGS84 (a file, or inline ``vertices_latlon_deg``) fixes its own field frame: a
tangent plane at its centroid, +x along its dominant edge (or +y at ``heading_deg``), shifted so
the bounding box starts at (0, 0) (``agent.boundary.place``). Inline ``vertices_m`` are in the
mission's own field frame, placed on Earth by the ``autopilot`` section as a ``field:`` is. Each
no-fly zone is grown by its margin; what is left of the boundary is the mapped area. Every
refusal is a ``ConfigError`` naming the key.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agent.area import AreaGeometry
from agent.config import MIN_FIELD_SIDE_M, AreaConfig, ConfigError, ExclusionConfig, MissionConfig
from agent.geo import GeoFrame

CIRCLE_SEGMENTS = 32  # a round zone's polygon: circumscribed, so it holds the whole circle
MIN_MAPPED_M2 = 1.0


@dataclass(frozen=True)
class ResolvedArea:
    """The area in the field frame, its place on Earth (None: the ``autopilot`` section places
    it), the take-off point it names (None: ``vehicle.start_m`` or the area's centre) and what
    a user should know about it."""

    geometry: AreaGeometry
    geo: GeoFrame | None
    start_m: tuple[float, float] | None
    warnings: tuple[str, ...] = ()


def circle_polygon_m(x_m: float, y_m: float, radius_m: float) -> Any:
    """A regular polygon around the circle (its edges touch it), so it holds every point of it."""
    import math

    import shapely

    r = radius_m / math.cos(math.pi / CIRCLE_SEGMENTS)
    return shapely.Polygon(
        [
            (
                x_m + r * math.cos(2 * math.pi * (k + 0.5) / CIRCLE_SEGMENTS),
                y_m + r * math.sin(2 * math.pi * (k + 0.5) / CIRCLE_SEGMENTS),
            )
            for k in range(CIRCLE_SEGMENTS)
        ]
    )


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


def _exclusion_lonlat(e: ExclusionConfig, key: str, read: Any) -> list[Any]:
    """The zone as WGS84 polygons (lon, lat) or circles ``(lon, lat, radius_m)``."""
    from agent.boundary import BoundaryError, polygon_from_lonlat

    try:
        if e.file is not None:
            return read(e.file, e.feature)
        if e.circle is not None:
            return [(e.circle.lon_deg, e.circle.lat_deg, e.circle.radius_m)]
        assert e.vertices_latlon_deg is not None
        return [polygon_from_lonlat([(lon, lat) for lat, lon in e.vertices_latlon_deg])]
    except BoundaryError as exc:
        raise ConfigError([f"{key}: {exc}"]) from None


def _geo_area(mission: MissionConfig, a: AreaConfig) -> ResolvedArea:
    import shapely

    from agent.boundary import BoundaryError, place, polygon_from_lonlat, read_plan, read_polygons

    warnings: list[str] = []
    plan_home: tuple[float, float] | None = None
    plan_zones: list[Any] = []

    def read_file(path: Path, feature: str | int | None, *, make_valid: bool = False) -> list[Any]:
        if path.suffix.lower() == ".plan":
            plan = read_plan(path)
            return [plan.area(feature)]
        found = read_polygons(path, feature=feature, make_valid=make_valid)
        return [f.polygon for f in found]

    try:
        if a.file is not None:
            if a.file.suffix.lower() == ".plan":
                plan = read_plan(a.file, make_valid=a.make_valid)
                outline = plan.area(a.feature)
                plan_home = plan.planned_home
                plan_zones = [*plan.exclusions, *[(c.lon_deg, c.lat_deg, c.radius_m) for c in plan.exclusion_circles]]
                warnings += plan.warnings
            else:
                (outline,) = read_file(a.file, a.feature, make_valid=a.make_valid)
        else:
            assert a.vertices_latlon_deg is not None
            outline = polygon_from_lonlat([(lon, lat) for lat, lon in a.vertices_latlon_deg], make_valid=a.make_valid)
    except BoundaryError as exc:
        raise ConfigError([f"area: {exc}"]) from None
    zones: list[tuple[Any, float]] = [(z, a.exclusion_margin_m) for z in plan_zones]
    for k, e in enumerate(a.exclusions):
        margin = a.exclusion_margin_m if e.margin_m is None else e.margin_m
        if e.vertices_m is not None:
            raise ConfigError(
                [f"area.exclusions.{k}: vertices_m need a field frame the area fixes; give vertices_latlon_deg"]
            )
        zones += [(z, margin) for z in _exclusion_lonlat(e, f"area.exclusions.{k}", lambda p, f: read_file(p, f))]
    try:
        placed = place(outline, [], heading_deg=a.heading_deg)
    except BoundaryError as exc:
        raise ConfigError([f"area: {exc}"]) from None
    frame = placed.frame
    grown = []
    for zone, margin in zones:
        if isinstance(zone, tuple):
            lon, lat, radius = zone
            x, y = frame.wgs84_to_field(lat, lon)
            poly = circle_polygon_m(float(x), float(y), radius)
        else:
            lon_lat = list(zone.exterior.coords)[:-1]
            xs, ys = frame.wgs84_to_field([p[1] for p in lon_lat], [p[0] for p in lon_lat])
            poly = shapely.Polygon(list(zip(xs.tolist(), ys.tolist())))
        grown.append(_grown(poly, margin))
    warnings += list(placed.warnings)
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
    return ResolvedArea(
        geometry=AreaGeometry(geometry.outline_m, geometry.exclusions_m, geometry.x_axis, tuple(warnings)),
        geo=geo,
        start_m=start,
        warnings=tuple(warnings),
    )


def resolve_area(mission: MissionConfig) -> ResolvedArea:
    """The mission's ``area:`` in the field frame; ``ConfigError`` for what cannot be flown."""
    a = mission.area
    if a is None:
        raise ValueError("the mission has no 'area:' (its field is its area)")
    if a.vertices_m is not None:
        return _vertices_m_area(mission, a)
    return _geo_area(mission, a)
