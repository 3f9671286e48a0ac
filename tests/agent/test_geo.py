"""Field metres <-> WGS84 against independent references, and the geofence."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import Point, Polygon

from agent.geo import (
    WGS84_A_M,
    WGS84_B_M,
    WGS84_F,
    Geofence,
    GeofenceError,
    GeoFrame,
    ecef_to_geodetic,
    geodetic_to_ecef,
)


def vincenty_inverse_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Geodesic distance on WGS84 (Vincenty 1975), an independent reference for the tests."""
    a, b, f = WGS84_A_M, WGS84_B_M, WGS84_F
    u1 = math.atan((1 - f) * math.tan(math.radians(lat1)))
    u2 = math.atan((1 - f) * math.tan(math.radians(lat2)))
    big_l = math.radians(lon2 - lon1)
    lam = big_l
    for _ in range(200):
        sin_lam, cos_lam = math.sin(lam), math.cos(lam)
        sin_sigma = math.hypot(
            math.cos(u2) * sin_lam, math.cos(u1) * math.sin(u2) - math.sin(u1) * math.cos(u2) * cos_lam
        )
        if sin_sigma == 0:
            return 0.0
        cos_sigma = math.sin(u1) * math.sin(u2) + math.cos(u1) * math.cos(u2) * cos_lam
        sigma = math.atan2(sin_sigma, cos_sigma)
        sin_alpha = math.cos(u1) * math.cos(u2) * sin_lam / sin_sigma
        cos2_alpha = 1 - sin_alpha**2
        cos_2sm = cos_sigma - 2 * math.sin(u1) * math.sin(u2) / cos2_alpha if cos2_alpha else 0.0
        c = f / 16 * cos2_alpha * (4 + f * (4 - 3 * cos2_alpha))
        lam_prev = lam
        lam = big_l + (1 - c) * f * sin_alpha * (
            sigma + c * sin_sigma * (cos_2sm + c * cos_sigma * (-1 + 2 * cos_2sm**2))
        )
        if abs(lam - lam_prev) < 1e-13:
            break
    u_sq = cos2_alpha * (a**2 - b**2) / b**2
    big_a = 1 + u_sq / 16384 * (4096 + u_sq * (-768 + u_sq * (320 - 175 * u_sq)))
    big_b = u_sq / 1024 * (256 + u_sq * (-128 + u_sq * (74 - 47 * u_sq)))
    d_sigma = (
        big_b
        * sin_sigma
        * (
            cos_2sm
            + big_b
            / 4
            * (
                cos_sigma * (-1 + 2 * cos_2sm**2)
                - big_b / 6 * cos_2sm * (-3 + 4 * sin_sigma**2) * (-3 + 4 * cos_2sm**2)
            )
        )
    )
    return b * big_a * (sigma - d_sigma)


def test_ecef_known_points() -> None:
    x, y, z = geodetic_to_ecef(0.0, 0.0, 0.0)
    assert (float(x), float(y), float(z)) == pytest.approx((WGS84_A_M, 0.0, 0.0), abs=1e-9)
    x, y, z = geodetic_to_ecef(0.0, 90.0, 100.0)
    assert (float(x), float(y), float(z)) == pytest.approx((0.0, WGS84_A_M + 100.0, 0.0), abs=1e-6)
    x, y, z = geodetic_to_ecef(90.0, 0.0, 0.0)
    assert float(z) == pytest.approx(WGS84_B_M, abs=1e-6)
    assert float(np.hypot(x, y)) == pytest.approx(0.0, abs=1e-6)


def test_ecef_round_trip() -> None:
    rng = np.random.default_rng(4)
    lat = rng.uniform(-89.0, 89.0, 500)
    lon = rng.uniform(-180.0, 180.0, 500)
    h = rng.uniform(-500.0, 9000.0, 500)
    lat2, lon2, h2 = ecef_to_geodetic(*geodetic_to_ecef(lat, lon, h))
    assert np.max(np.abs(lat2 - lat)) < 1e-10  # ~10 µm
    assert np.max(np.abs(lon2 - lon)) < 1e-10
    assert np.max(np.abs(h2 - h)) < 1e-5


@pytest.mark.parametrize("lat0", [0.0, 47.3977, -35.3632, 70.0])
def test_distances_match_geodesic(lat0: float) -> None:
    frame = GeoFrame(lat0, 8.5456, 488.0)
    rng = np.random.default_rng(7)
    for _ in range(40):
        r_m = rng.uniform(10.0, 5000.0)
        bearing = rng.uniform(0.0, 2 * math.pi)
        e, n = r_m * math.sin(bearing), r_m * math.cos(bearing)
        lat, lon = frame.field_to_wgs84(e, n)
        d_ref = vincenty_inverse_m(lat0, 8.5456, float(lat), float(lon))
        # A straight line on the plane projects to a curve on the ellipsoid: r³/(3R²) shorter is
        # the most it can differ (1 mm at 5 km); the conversion must be far better than a cm.
        assert abs(d_ref - r_m) < 0.01, (r_m, d_ref)


def test_small_offsets_match_radii_of_curvature() -> None:
    lat0 = 47.3977
    frame = GeoFrame(lat0, 8.5456)
    e2 = WGS84_F * (2 - WGS84_F)
    s = math.sin(math.radians(lat0))
    meridian_m = WGS84_A_M * (1 - e2) / (1 - e2 * s**2) ** 1.5
    prime_m = WGS84_A_M / math.sqrt(1 - e2 * s**2)
    lat, lon = frame.field_to_wgs84(0.0, 10.0)
    assert math.radians(float(lat) - lat0) * meridian_m == pytest.approx(10.0, abs=1e-4)
    lat, lon = frame.field_to_wgs84(10.0, 0.0)
    assert math.radians(float(lon) - 8.5456) * prime_m * math.cos(math.radians(lat0)) == pytest.approx(10.0, abs=1e-4)


@pytest.mark.parametrize("heading_deg", [0.0, 42.0, -120.0])
def test_field_round_trip_both_ways(heading_deg: float) -> None:
    frame = GeoFrame(47.3977, 8.5456, 488.0, heading_deg, anchor_xy_m=(12.0, -3.0))
    rng = np.random.default_rng(11)
    x = rng.uniform(-3000.0, 3000.0, 300)
    y = rng.uniform(-3000.0, 3000.0, 300)
    lat, lon = frame.field_to_wgs84(x, y)
    x2, y2 = frame.wgs84_to_field(lat, lon)
    assert np.max(np.hypot(x2 - x, y2 - y)) < 1e-3
    # And from WGS84 first.
    lat_in = 47.3977 + rng.uniform(-0.02, 0.02, 300)
    lon_in = 8.5456 + rng.uniform(-0.03, 0.03, 300)
    lat_out, lon_out = frame.field_to_wgs84(*frame.wgs84_to_field(lat_in, lon_in))
    assert np.max(np.abs(lat_out - lat_in)) < 1e-9  # 0.1 mm
    assert np.max(np.abs(lon_out - lon_in)) < 1e-9


def test_heading_turns_the_field_axes() -> None:
    frame = GeoFrame(47.0, 8.0, heading_deg=90.0)
    # +y points east, +x points south.
    e, n = frame.field_to_enu(0.0, 100.0)
    assert (float(e), float(n)) == pytest.approx((100.0, 0.0), abs=1e-9)
    e, n = frame.field_to_enu(100.0, 0.0)
    assert (float(e), float(n)) == pytest.approx((0.0, -100.0), abs=1e-9)
    lat, lon = frame.field_to_wgs84(0.0, 100.0)
    assert float(lat) == pytest.approx(47.0, abs=1e-5) and float(lon) > 8.0


def test_at_home_puts_start_point_at_home() -> None:
    frame = GeoFrame.at_home(-35.3632, 149.1652, 584.0, start_xy_m=(10.0, 20.0), heading_deg=30.0)
    lat, lon = frame.field_to_wgs84(10.0, 20.0)
    assert (float(lat), float(lon)) == pytest.approx((-35.3632, 149.1652), abs=1e-12)
    x, y = frame.wgs84_to_field(-35.3632, 149.1652)
    assert (float(x), float(y)) == pytest.approx((10.0, 20.0), abs=1e-6)


def test_bad_frames_are_refused() -> None:
    with pytest.raises(ValueError, match="latitude"):
        GeoFrame(91.0, 0.0)
    with pytest.raises(ValueError, match="longitude"):
        GeoFrame(0.0, 200.0)


def test_geofence_polygon_and_margin() -> None:
    # An L-shaped field: the notch at (15, 15) is outside.
    fence = Geofence(
        ((0, 0), (20, 0), (20, 10), (10, 10), (10, 20), (0, 20)), margin_m=2.0, min_alt_m=3.0, max_alt_m=10.0
    )
    assert fence.contains(5.0, 5.0, 7.0)
    assert fence.contains(5.0, 19.9, 7.0)
    assert fence.distance_outside_m(15.0, 15.0) == pytest.approx(5.0)
    assert not fence.contains(15.0, 15.0, 7.0)
    assert fence.contains(21.5, 5.0, 7.0)  # within the margin
    assert fence.distance_outside_m(23.0, 14.0) == pytest.approx(5.0)
    with pytest.raises(GeofenceError, match="outside the field"):
        fence.check(23.0, 14.0, 7.0)
    with pytest.raises(GeofenceError, match="altitude"):
        fence.check(5.0, 5.0, 12.0)
    with pytest.raises(GeofenceError, match="not finite"):
        fence.check(float("nan"), 5.0, 7.0)
    # Winding does not matter.
    reversed_fence = Geofence(tuple(reversed(fence.polygon_xy_m)), margin_m=2.0, min_alt_m=3.0, max_alt_m=10.0)
    assert reversed_fence.distance_outside_m(15.0, 15.0) == pytest.approx(5.0)
    assert reversed_fence.contains(5.0, 5.0, 7.0)


def test_geofence_rectangle() -> None:
    fence = Geofence.rectangle(30.0, 40.0, margin_m=0.0)
    assert fence.contains(30.0, 40.0, 7.0)  # the boundary belongs to the field
    assert not fence.contains(30.1, 20.0, 7.0)
    assert fence.distance_outside_m(-3.0, -4.0) == pytest.approx(5.0)
    with pytest.raises(ValueError, match="at least 3"):
        Geofence(((0.0, 0.0), (1.0, 1.0)))


def test_at_home_placement_resolves() -> None:
    from agent.geo import AtHome

    frame = AtHome(start_xy_m=(5.0, 6.0), heading_deg=12.0).resolve(47.0, 8.0, 400.0)
    assert frame == GeoFrame(47.0, 8.0, 400.0, 12.0, (5.0, 6.0))


@pytest.mark.parametrize(
    "polygon, margin",
    [
        (((0.0, 0.0), (math.nan, 0.0), (20.0, 20.0)), 5.0),
        (((0.0, 0.0), (math.inf, 0.0), (20.0, 20.0)), 5.0),
        (((0.0, 0.0), (10.0, 0.0), (10.0, 10.0)), math.inf),
        (((0.0, 0.0), (10.0, 0.0), (10.0, 10.0)), math.nan),
    ],
)
def test_a_fence_with_a_non_finite_number_is_refused(polygon, margin):
    # Such a fence would admit (1000, 1000): every comparison with NaN is false.
    with pytest.raises(ValueError, match="finite"):
        Geofence(polygon, margin_m=margin)


def test_many_points_at_once_agree_with_one_at_a_time():
    fence = Geofence(((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (5.0, 4.0), (0.0, 10.0)), margin_m=1.0)
    rng = np.random.default_rng(0)
    xy = rng.uniform(-5.0, 15.0, (500, 2))
    many = fence.distances_outside_m(xy)
    assert np.array_equal(many, [fence.distance_outside_m(x, y) for x, y in xy])
    assert many[(xy[:, 0] > 0.1) & (xy[:, 0] < 9.9) & (xy[:, 1] > 0.1) & (xy[:, 1] < 0.5)].max() == 0.0
    # (5, 6) is in the notch above the vertex (5, 4): 10/√61 m from the edge (5, 4)-(0, 10)
    assert fence.distance_outside_m(5.0, 6.0) == pytest.approx(10.0 / math.sqrt(61.0))
    assert not fence.contains(5.0, 6.0, 7.0) and fence.contains(5.0, 5.0, 7.0)


# ------------------------------------------------------------------ no-fly zones and legs as segments

POND = ((8.0, 8.0), (12.0, 8.0), (12.0, 12.0), (8.0, 12.0))


def _square_with_pond(margin_m: float = 1.0) -> Geofence:
    return Geofence(((0.0, 0.0), (20.0, 0.0), (20.0, 20.0), (0.0, 20.0)), margin_m=margin_m, exclusions_xy_m=(POND,))


def test_a_waypoint_inside_a_no_fly_zone_is_refused_and_named() -> None:
    fence = _square_with_pond()
    assert fence.violation(10.0, 10.0, 7.0) == "waypoint (10.00, 10.00) m is inside no-fly zone 0"
    assert fence.violation(12.0, 10.0, 7.0) is not None  # its edge counts as inside
    assert fence.violation(13.0, 10.0, 7.0) is None


def test_a_leg_is_checked_along_its_whole_length() -> None:
    fence = _square_with_pond()
    # both ends are fine, the leg between them crosses the pond
    assert fence.violation(2.0, 10.0, 7.0) is None and fence.violation(18.0, 10.0, 7.0) is None
    assert "crosses no-fly zone 0" in str(fence.segment_violation((2.0, 10.0), (18.0, 10.0), 7.0))
    assert fence.segment_violation((2.0, 2.0), (18.0, 2.0), 7.0) is None
    assert fence.segment_violation((2.0, 8.0), (18.0, 8.0), 7.0) is None  # along the pond's edge
    # a concave field: both corners inside, the chord across the notch leaves the fence
    notch = Geofence(((0.0, 0.0), (30.0, 0.0), (30.0, 30.0), (15.0, 5.0), (0.0, 30.0)), margin_m=1.0)
    assert "leaves the field" in str(notch.segment_violation((3.0, 25.0), (27.0, 25.0), 7.0))
    assert notch.segment_violation((3.0, 2.0), (27.0, 2.0), 7.0) is None


def test_a_leg_from_outside_the_fence_back_in_is_allowed() -> None:
    fence = _square_with_pond()
    assert fence.segment_violation((-3.0, 5.0), (2.0, 5.0), 7.0) is None
    assert fence.segment_violation((2.0, 5.0), (-3.0, 5.0), 7.0) is not None


def test_the_uploaded_inclusion_holds_every_point_the_fence_admits() -> None:
    fence = Geofence(((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (5.0, 4.0), (0.0, 10.0)), margin_m=1.0)
    ring = fence.inclusion_polygon_m()
    poly = Polygon(ring)
    assert poly.exterior.is_ccw and len(ring) == 5
    rng = np.random.default_rng(0)
    pts = rng.uniform(-2.0, 12.0, size=(2000, 2))
    admitted = fence.distances_outside_m(pts) <= fence.margin_m
    assert all(poly.buffer(1e-9).contains(Point(p)) for p in pts[admitted])
