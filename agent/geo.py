"""The field frame on Earth: field metres <-> WGS84, and the geofence every waypoint must pass.

The field frame is a local tangent plane (east-north-up on the WGS84 ellipsoid) at an anchor
point, turned by the field's heading and shifted so that the anchor sits at ``anchor_xy_m``:

    field (x, y)  --shift-->  (x - ax, y - ay)  --rotate by heading-->  ENU (e, n)  --> ECEF --> lat/lon

``heading_deg`` is the compass bearing (degrees clockwise from true north) of the field's +y
axis; 0 means x east, y north. The conversion is exact up to floating point (a rigid rotation of
ECEF plus the closed-form geodetic <-> ECEF maps), so it stays well under a millimetre over tens
of kilometres; what limits accuracy is the tangent plane itself, which sits above the ellipsoid
by d²/2R (8 cm at 1 km, 2 m at 5 km). Horizontal positions are therefore converted on the plane
(``up = 0``), and altitudes stay "above the anchor" (relative altitude, as MAVLink's
``GLOBAL_RELATIVE_ALT`` frame has it), never mixed into the horizontal maps.

Functions take floats or numpy arrays of any (matching) shape and return the same shape.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

WGS84_A_M = 6378137.0  # [m] semi-major axis
WGS84_F = 1.0 / 298.257223563  # flattening
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)  # [m] semi-minor axis
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared
WGS84_EP2 = WGS84_E2 / (1.0 - WGS84_E2)  # second eccentricity squared

Array = NDArray[np.float64]


def geodetic_to_ecef(lat_deg: ArrayLike, lon_deg: ArrayLike, h_m: ArrayLike) -> tuple[Array, Array, Array]:
    """WGS84 geodetic (degrees, metres above the ellipsoid) -> ECEF (metres)."""
    lat = np.radians(np.asarray(lat_deg, dtype=np.float64))
    lon = np.radians(np.asarray(lon_deg, dtype=np.float64))
    h = np.asarray(h_m, dtype=np.float64)
    sin_lat, cos_lat = np.sin(lat), np.cos(lat)
    n_m = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sin_lat**2)  # prime vertical radius of curvature
    x = (n_m + h) * cos_lat * np.cos(lon)
    y = (n_m + h) * cos_lat * np.sin(lon)
    z = (n_m * (1.0 - WGS84_E2) + h) * sin_lat
    return x, y, z


def ecef_to_geodetic(x_m: ArrayLike, y_m: ArrayLike, z_m: ArrayLike) -> tuple[Array, Array, Array]:
    """ECEF (metres) -> WGS84 geodetic (degrees, degrees, metres above the ellipsoid).

    Bowring's parametric-latitude start, then two Newton-like refinements of the same
    formula; sub-millimetre for any point near the Earth's surface.
    """
    x = np.asarray(x_m, dtype=np.float64)
    y = np.asarray(y_m, dtype=np.float64)
    z = np.asarray(z_m, dtype=np.float64)
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    beta = np.arctan2(z * WGS84_A_M, p * WGS84_B_M)  # parametric latitude, first guess
    lat = beta
    for _ in range(3):
        lat = np.arctan2(
            z + WGS84_EP2 * WGS84_B_M * np.sin(beta) ** 3,
            p - WGS84_E2 * WGS84_A_M * np.cos(beta) ** 3,
        )
        beta = np.arctan2((1.0 - WGS84_F) * np.sin(lat), np.cos(lat))
    sin_lat, cos_lat = np.sin(lat), np.cos(lat)
    n_m = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sin_lat**2)
    # Height along the normal: stable both near the equator and near the poles.
    h = p * cos_lat + z * sin_lat - WGS84_A_M**2 / n_m
    return np.degrees(lat), np.degrees(lon), h


@dataclass(frozen=True)
class GeoFrame:
    """Places the field on Earth.

    ``lat_deg``/``lon_deg``/``alt_m`` are the anchor's geodetic position (``alt_m`` is whatever
    altitude reference the caller keeps, e.g. AMSL home altitude; it is carried, not used in
    the horizontal maps). The anchor is the field point ``anchor_xy_m`` (the field origin by
    default, or the mission's start point when the field is placed "at the vehicle's home").
    """

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0
    heading_deg: float = 0.0
    anchor_xy_m: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if not -90.0 < self.lat_deg < 90.0:
            raise ValueError(f"expected latitude in (-90, 90) degrees, got {self.lat_deg}")
        if not -180.0 <= self.lon_deg <= 180.0:
            raise ValueError(f"expected longitude in [-180, 180] degrees, got {self.lon_deg}")
        if not all(math.isfinite(v) for v in (self.alt_m, self.heading_deg, *self.anchor_xy_m)):
            raise ValueError(f"expected finite alt_m, heading_deg, anchor_xy_m, got {self}")

    @classmethod
    def at_home(
        cls,
        home_lat_deg: float,
        home_lon_deg: float,
        home_alt_m: float,
        *,
        start_xy_m: tuple[float, float],
        heading_deg: float = 0.0,
    ) -> GeoFrame:
        """The field placed so that the vehicle's home is the mission's start point."""
        return cls(home_lat_deg, home_lon_deg, home_alt_m, heading_deg, (float(start_xy_m[0]), float(start_xy_m[1])))

    # ---- field <-> ENU at the anchor ------------------------------------------------------
    def field_to_enu(self, x_m: ArrayLike, y_m: ArrayLike) -> tuple[Array, Array]:
        """Field metres -> east/north metres on the anchor's tangent plane."""
        dx = np.asarray(x_m, dtype=np.float64) - self.anchor_xy_m[0]
        dy = np.asarray(y_m, dtype=np.float64) - self.anchor_xy_m[1]
        h = math.radians(self.heading_deg)
        east = dx * math.cos(h) + dy * math.sin(h)
        north = -dx * math.sin(h) + dy * math.cos(h)
        return east, north

    def enu_to_field(self, east_m: ArrayLike, north_m: ArrayLike) -> tuple[Array, Array]:
        """East/north metres on the anchor's tangent plane -> field metres."""
        e = np.asarray(east_m, dtype=np.float64)
        n = np.asarray(north_m, dtype=np.float64)
        h = math.radians(self.heading_deg)
        x = e * math.cos(h) - n * math.sin(h) + self.anchor_xy_m[0]
        y = e * math.sin(h) + n * math.cos(h) + self.anchor_xy_m[1]
        return x, y

    # ---- ENU <-> geodetic ---------------------------------------------------------------
    def _rotation(self) -> Array:
        """Rows: the east, north and up unit vectors at the anchor, in ECEF."""
        lat, lon = math.radians(self.lat_deg), math.radians(self.lon_deg)
        sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
        return np.array([[-so, co, 0.0], [-sl * co, -sl * so, cl], [cl * co, cl * so, sl]])

    def enu_to_geodetic(
        self, east_m: ArrayLike, north_m: ArrayLike, up_m: ArrayLike = 0.0
    ) -> tuple[Array, Array, Array]:
        """ENU metres at the anchor (on the ellipsoid, h = 0) -> lat, lon (deg), height above ellipsoid (m)."""
        e, n, u = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (east_m, north_m, up_m)))
        x0, y0, z0 = geodetic_to_ecef(self.lat_deg, self.lon_deg, 0.0)
        r = self._rotation()
        x = x0 + r[0, 0] * e + r[1, 0] * n + r[2, 0] * u
        y = y0 + r[0, 1] * e + r[1, 1] * n + r[2, 1] * u
        z = z0 + r[0, 2] * e + r[1, 2] * n + r[2, 2] * u
        return ecef_to_geodetic(x, y, z)

    def geodetic_to_enu(
        self, lat_deg: ArrayLike, lon_deg: ArrayLike, h_m: ArrayLike = 0.0
    ) -> tuple[Array, Array, Array]:
        """lat, lon (deg), height above ellipsoid (m) -> ENU metres at the anchor."""
        x, y, z = geodetic_to_ecef(lat_deg, lon_deg, h_m)
        x0, y0, z0 = geodetic_to_ecef(self.lat_deg, self.lon_deg, 0.0)
        dx, dy, dz = x - x0, y - y0, z - z0
        r = self._rotation()
        east = r[0, 0] * dx + r[0, 1] * dy + r[0, 2] * dz
        north = r[1, 0] * dx + r[1, 1] * dy + r[1, 2] * dz
        up = r[2, 0] * dx + r[2, 1] * dy + r[2, 2] * dz
        return east, north, up

    # ---- what the autopilot edge uses ---------------------------------------------------
    def field_to_wgs84(self, x_m: ArrayLike, y_m: ArrayLike) -> tuple[Array, Array]:
        """Field metres -> (lat_deg, lon_deg) of the point on the tangent plane."""
        e, n = self.field_to_enu(x_m, y_m)
        lat, lon, _ = self.enu_to_geodetic(e, n, 0.0)
        return lat, lon

    def wgs84_to_field(self, lat_deg: ArrayLike, lon_deg: ArrayLike) -> tuple[Array, Array]:
        """(lat_deg, lon_deg) -> field metres (the plane point on that point's normal).

        The point is taken at the height of the plane above the ellipsoid there (d²/2R),
        so that this is the exact inverse of ``field_to_wgs84``.
        """
        e0, n0, _ = self.geodetic_to_enu(lat_deg, lon_deg, 0.0)
        # One refinement: lift the point by the plane's height above the ellipsoid at (e0, n0).
        _, _, h_plane = self.enu_to_geodetic(e0, n0, 0.0)
        e, n, _ = self.geodetic_to_enu(lat_deg, lon_deg, h_plane)
        return self.enu_to_field(e, n)


class GeofenceError(ValueError):
    """A commanded point outside the field polygon plus margin, or outside the altitude limits."""


Ring = tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class Geofence:
    """The field polygon (field metres, vertices in order, either winding) grown by ``margin_m``,
    less the no-fly zones ``exclusions_xy_m`` (polygons already grown by their own margin), and
    the altitude band ``[min_alt_m, max_alt_m]`` above home that waypoints may use. A waypoint is
    checked as a point; a leg, as the segment between its ends (``segment_violation``)."""

    polygon_xy_m: Ring
    margin_m: float = 5.0
    min_alt_m: float = 2.0
    max_alt_m: float = 30.0
    exclusions_xy_m: tuple[Ring, ...] = ()

    def __post_init__(self) -> None:
        if len(self.polygon_xy_m) < 3:
            raise ValueError(f"expected a polygon of at least 3 vertices, got {len(self.polygon_xy_m)}")
        # a NaN or infinite number would make every comparison below false: the fence would admit all
        if not all(math.isfinite(v) for vertex in self.polygon_xy_m for v in vertex):
            raise ValueError(f"expected finite polygon vertices, got {self.polygon_xy_m}")
        if not all(math.isfinite(v) for v in (self.margin_m, self.min_alt_m, self.max_alt_m)):
            raise ValueError(
                f"expected finite margin_m, min_alt_m and max_alt_m, got {self.margin_m}, {self.min_alt_m}, "
                f"{self.max_alt_m}"
            )
        if self.margin_m < 0:
            raise ValueError(f"expected margin_m >= 0, got {self.margin_m}")
        if not self.min_alt_m <= self.max_alt_m:
            raise ValueError(f"expected min_alt_m <= max_alt_m, got {self.min_alt_m} > {self.max_alt_m}")
        for k, ring in enumerate(self.exclusions_xy_m):
            if len(ring) < 3 or not all(math.isfinite(v) for vertex in ring for v in vertex):
                raise ValueError(f"expected no-fly zone {k} to have at least 3 finite vertices, got {ring}")

    @classmethod
    def rectangle(cls, width_m: float, height_m: float, **kwargs: Any) -> Geofence:
        """The field rectangle [0, width] x [0, height]."""
        return cls(((0.0, 0.0), (width_m, 0.0), (width_m, height_m), (0.0, height_m)), **kwargs)

    def distance_outside_m(self, x_m: float, y_m: float) -> float:
        """0 inside the polygon, else the distance to its boundary (metres)."""
        return float(self.distances_outside_m(np.asarray([[x_m, y_m]], dtype=np.float64))[0])

    def distances_outside_m(self, xy_m: np.ndarray) -> np.ndarray:
        """``distance_outside_m`` of each of the points ``xy_m`` (N x 2, field metres), in
        chunks so that points times edges stays bounded."""
        pts = np.asarray(self.polygon_xy_m, dtype=np.float64)
        a, b = pts, np.roll(pts, -1, axis=0)
        ab = b - a
        xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
        out = np.empty(len(xy))
        chunk = max(1, 2_000_000 // len(pts))
        for i in range(0, len(xy), chunk):
            x, y = xy[i : i + chunk, 0:1], xy[i : i + chunk, 1:2]
            # Even-odd ray casting towards +x.
            crosses = (a[:, 1] > y) != (b[:, 1] > y)
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # horizontal edges never cross
                x_at = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
            inside = np.count_nonzero(crosses & (x < x_at), axis=1) % 2 == 1
            t = np.clip(
                ((x - a[:, 0]) * ab[:, 0] + (y - a[:, 1]) * ab[:, 1]) / np.maximum((ab**2).sum(1), 1e-300), 0, 1
            )
            d = np.hypot(a[:, 0] + t * ab[:, 0] - x, a[:, 1] + t * ab[:, 1] - y).min(axis=1)
            out[i : i + chunk] = np.where(inside, 0.0, d)
        return out

    @cached_property
    def _zones(self) -> tuple[Any, ...]:
        """The no-fly zones as shapely polygons (made valid), built once."""
        import shapely

        return tuple(shapely.Polygon(r).buffer(0) for r in self.exclusions_xy_m)

    @cached_property
    def _flyable(self) -> Any:
        """``flyable_region`` grown by a micrometre (a leg along an edge is inside), prepared."""
        import shapely

        region = self.flyable_region().buffer(1e-6)
        shapely.prepare(region)
        return region

    def flyable_region(self) -> Any:
        """The shapely region the fence admits: the polygon grown by the margin, less the no-fly zones."""
        import shapely

        region = shapely.Polygon(self.polygon_xy_m).buffer(0).buffer(self.margin_m)
        if self._zones:
            region = region.difference(shapely.union_all(list(self._zones)))
        return region

    def inclusion_polygon_m(self) -> Ring:
        """The polygon grown by the margin with mitred corners (it holds every point the fence
        admits, in few vertices): what an autopilot's own fence is given, counter-clockwise."""
        import shapely

        grown = shapely.Polygon(self.polygon_xy_m).buffer(0).buffer(self.margin_m, join_style="mitre")
        grown = shapely.geometry.polygon.orient(grown, 1.0)
        return tuple((float(x), float(y)) for x, y in list(grown.exterior.coords)[:-1])

    def exclusion_containing(self, x_m: float, y_m: float) -> int | None:
        """The index of the no-fly zone holding the point (its boundary counts as inside), or None."""
        if not self.exclusions_xy_m:
            return None
        import shapely

        point = shapely.Point(x_m, y_m)
        return next((k for k, zone in enumerate(self._zones) if zone.intersects(point)), None)

    def contains(self, x_m: float, y_m: float, alt_m: float) -> bool:
        return self.violation(x_m, y_m, alt_m) is None

    def segment_violation(self, a_xy_m: tuple[float, float], b_xy_m: tuple[float, float], alt_m: float) -> str | None:
        """Why the straight leg from ``a_xy_m`` to ``b_xy_m`` at ``alt_m`` leaves the fence or
        crosses a no-fly zone (None when every point of it is inside). The start may lie outside
        (a vehicle blown out of the fence flies back in); the end is checked as a waypoint."""
        why = self.violation(b_xy_m[0], b_xy_m[1], alt_m)
        if why is not None or tuple(a_xy_m) == tuple(b_xy_m):
            return why
        import shapely

        if self.violation(a_xy_m[0], a_xy_m[1], alt_m) is not None:
            return None
        leg = shapely.LineString([a_xy_m, b_xy_m])
        if self._flyable.covers(leg):
            return None
        for k, zone in enumerate(self._zones):
            if zone.buffer(-1e-6).intersects(leg):
                return (
                    f"the leg ({a_xy_m[0]:.2f}, {a_xy_m[1]:.2f}) -> ({b_xy_m[0]:.2f}, {b_xy_m[1]:.2f}) m crosses "
                    f"no-fly zone {k}"
                )
        return (
            f"the leg ({a_xy_m[0]:.2f}, {a_xy_m[1]:.2f}) -> ({b_xy_m[0]:.2f}, {b_xy_m[1]:.2f}) m leaves the field "
            f"by more than the margin of {self.margin_m} m"
        )

    def violation(self, x_m: float, y_m: float, alt_m: float) -> str | None:
        """Why the point is outside the fence, or None when it is inside."""
        if not all(math.isfinite(v) for v in (x_m, y_m, alt_m)):
            return f"waypoint ({x_m}, {y_m}, {alt_m}) is not finite"
        if not self.min_alt_m <= alt_m <= self.max_alt_m:
            return f"altitude {alt_m:.2f} m outside the allowed [{self.min_alt_m}, {self.max_alt_m}] m"
        out_m = self.distance_outside_m(x_m, y_m)
        if out_m > self.margin_m:
            return f"waypoint ({x_m:.2f}, {y_m:.2f}) m is {out_m:.2f} m outside the field, margin is {self.margin_m} m"
        k = self.exclusion_containing(x_m, y_m)
        if k is not None:
            return f"waypoint ({x_m:.2f}, {y_m:.2f}) m is inside no-fly zone {k}"
        return None

    def check(self, x_m: float, y_m: float, alt_m: float) -> None:
        """Raise ``GeofenceError`` (saying why) unless the waypoint is inside the fence."""
        why = self.violation(x_m, y_m, alt_m)
        if why is not None:
            raise GeofenceError(why)


@dataclass(frozen=True)
class AtHome:
    """A field placed "at the vehicle's home position": the mission's start point is home.

    Resolved into a ``GeoFrame`` once the autopilot has reported its home."""

    start_xy_m: tuple[float, float] = (0.0, 0.0)
    heading_deg: float = 0.0

    def resolve(self, home_lat_deg: float, home_lon_deg: float, home_alt_m: float) -> GeoFrame:
        return GeoFrame.at_home(
            home_lat_deg, home_lon_deg, home_alt_m, start_xy_m=self.start_xy_m, heading_deg=self.heading_deg
        )


Placement = GeoFrame | AtHome
