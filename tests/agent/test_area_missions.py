"""Missions over an area (a boundary less its no-fly zones) with a world placed under it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import flights
import numpy as np
import pytest
import shapely
from area_fields import CMAC, OUTLINE_M, POND_M, latlon_area
from boundary_files import FIELD, POND, PYLON, PYLON_RADIUS_M, write_plan, write_vector

from agent.area_source import resolve_area
from agent.config import ConfigError, parse_mission
from agent.mission.driver import MissionResult
from sim.world import build_world, mission_ground


def mission_data(**planner: Any) -> dict[str, Any]:
    return {
        "budget_s": 900.0,
        "area": {"vertices_m": OUTLINE_M, "exclusions": [{"vertices_m": POND_M, "margin_m": 1.0}]},
        "world": {"synthetic": {"seed": 2, "n_patches": 5, "patch_radius_m": 2.5}},
        "vehicle": {"start_m": [4.0, 4.0]},
        "gp": {"grid_cells": 32},
        "planner": planner,
    }


def fly(data: dict[str, Any]) -> tuple[Any, MissionResult, list[tuple[float, float]]]:
    """The mission on the in-process vehicle, and every point it was sent to, in order."""
    flight = flights.flight(data)
    vehicle = flight.vehicle
    assert vehicle is not None
    sent: list[tuple[float, float]] = [flight.area.start_m]
    fly_to = vehicle.fly_to

    def recorded(x_m: float, y_m: float, alt_m: float) -> float:
        sent.append((x_m, y_m))
        return fly_to(x_m, y_m, alt_m)

    vehicle.fly_to = recorded  # type: ignore[method-assign]
    flown = flights.fly(flight)
    return flown.world, flown.result, sent


def _assert_stays_out(world: Any, result: MissionResult, sent: list[tuple[float, float]]) -> None:
    geometry = world.area.geometry
    zone = geometry.exclusions_m[0].buffer(-0.01)
    fence = geometry.outline_m.buffer(5.0 + 0.01)
    centres = np.array([(s.x_m, s.y_m) for s in result.steps if s.alt_m is not None])
    assert len(centres) > 10
    assert not shapely.contains_xy(geometry.exclusions_m[0], centres[:, 0], centres[:, 1]).any()
    for a, b in zip(sent, sent[1:]):
        if a != b:
            leg = shapely.LineString([a, b])
            assert not leg.intersects(zone), f"the leg {a} -> {b} crosses the no-fly zone"
            assert fence.covers(leg), f"the leg {a} -> {b} leaves the fence"


@pytest.mark.slow
def test_the_weed_objective_maps_the_area_around_its_no_fly_zone() -> None:
    world, result, sent = fly(mission_data())
    _assert_stays_out(world, result, sent)
    assert result.stop_reason == "map complete"
    assert result.steps[-1].weed_coverage_pct == pytest.approx(100.0)


@pytest.mark.slow
def test_the_lawnmower_sees_every_pixel_of_the_area_and_flies_around_the_zone() -> None:
    world, result, sent = fly(mission_data(kind="lawnmower"))
    _assert_stays_out(world, result, sent)
    assert result.stop_reason == "lawnmower complete"
    assert result.steps[-1].weed_coverage_pct == pytest.approx(100.0)
    assert result.steps[-1].map_coverage_pct == pytest.approx(100.0)


def test_a_leg_across_the_zone_is_flown_around_it() -> None:
    world, result, sent = fly({**mission_data(kind="lawnmower"), "budget_s": 400.0})
    _assert_stays_out(world, result, sent)
    # the lawnmower's cells on either side of the pond are joined by legs that turn at its corners
    corners = set(map(tuple, np.round(np.asarray(world.area.geometry.exclusions_m[0].exterior.coords), 1)))
    near_corner = [p for p in sent if any(np.hypot(p[0] - c[0], p[1] - c[1]) < 0.1 for c in corners)]
    assert near_corner


def test_the_world_lies_under_the_area_and_counts_only_the_mapped_ground() -> None:
    world = build_world(parse_mission(mission_data()))
    field, geometry = world.field, world.area.geometry
    assert field is not None and geometry is not None and world.truth is not None
    rows, cols = field.field_mask.shape
    assert (cols * field.gsd_m, rows * field.gsd_m) >= geometry.size_m
    # the truth's ground is the boundary less the grown pond, to within a pixel's area on its edges
    assert field.field_area_m2 == pytest.approx(geometry.mapped_m.area, rel=0.01)

    def at(x_m: float, y_m: float) -> bool:
        return bool(field.field_mask[int(y_m / field.gsd_m), int(x_m / field.gsd_m)])

    assert not at(20.5, 12.5)  # in the pond
    assert not at(16.5, 12.5)  # within its 1 m margin
    assert at(4.0, 4.0) and not at(45.0, 29.0)  # in the field; beyond its boundary


def test_a_rotated_image_world_is_placed_by_its_centre(tmp_path: Path) -> None:
    import cv2

    from sim.world import world_field

    # a 200 x 100 px label image at 1 m a pixel: crop everywhere, one weed pixel at (150.5, 10.5) m
    # (image row 0 is north), 50.5 m east and 39.5 m south of the image's centre
    bgr = np.zeros((100, 200, 3), dtype=np.uint8)
    bgr[..., 1] = 255
    bgr[100 - 1 - 10, 150] = (0, 0, 255)
    cv2.imwrite(str(tmp_path / "probe.png"), bgr)
    mission = parse_mission(
        {
            "area": {"vertices_m": [[0, 0], [200, 0], [200, 200], [0, 200]]},
            "world": {
                "image": str(tmp_path / "probe.png"),
                "gsd_m": 1.0,
                "centre_m": [100.0, 100.0],
                "rotation_deg": 90,
            },
        }
    )
    placed = world_field(mission, resolve_area(mission).geometry)
    (row,), (col,) = np.nonzero(placed.labels == 2)
    # turned 90° counter-clockwise about the centre: (50.5, -39.5) -> (39.5, 50.5)
    assert (col + 0.5, row + 0.5) == pytest.approx((100.0 + 39.5, 100.0 + 50.5), abs=1.0)
    assert placed.labels[0, 0] == 0 and placed.labels[100, 100] == 1  # bare ground beyond the image


def test_the_same_field_as_geojson_kml_and_a_plan_is_one_area(tmp_path: Path) -> None:
    field, pond = shapely.Polygon(FIELD), shapely.Polygon(POND)
    geojson = write_vector(tmp_path / "field.geojson", [field, pond], driver="GeoJSON", names=["field", "pond"])
    kml = write_vector(tmp_path / "field.kml", [field, pond], driver="KML", names=["field", "pond"])
    plan = write_plan(
        tmp_path / "field.plan",
        surveys=[FIELD],
        fence_polygons=[(POND, False)],
        fence_circles=[(PYLON, PYLON_RADIUS_M, False)],
    )
    pylon = {"circle": {"lat_deg": PYLON[1], "lon_deg": PYLON[0], "radius_m": PYLON_RADIUS_M}}
    areas = []
    for path in (geojson, kml):
        exclusions = [{"file": str(path), "feature": "pond"}, pylon]
        areas.append(
            resolve_area(parse_mission({"area": {"file": str(path), "feature": "field", "exclusions": exclusions}}))
        )
    areas.append(resolve_area(parse_mission({"area": {"file": str(plan)}})))
    first = areas[0]
    for other in areas[1:]:
        a = np.asarray(first.geometry.outline_m.exterior.coords)
        b = np.asarray(other.geometry.outline_m.exterior.coords)
        assert a.shape == b.shape and np.abs(a - b).max() < 0.01
        assert len(other.geometry.exclusions_m) == 2
        for za, zb in zip(first.geometry.exclusions_m, other.geometry.exclusions_m):
            assert za.symmetric_difference(zb).area < 0.05
        assert other.geo is not None and first.geo is not None
        assert other.geo.lat_deg == pytest.approx(first.geo.lat_deg, abs=1e-9)
    assert 1.0 < first.geometry.area_ha < 1.2
    assert first.geometry.x_axis.startswith("x along the dominant edge")


def test_a_mission_over_a_real_boundary_has_no_world_and_no_truth() -> None:
    lonlat = [[lat, lon] for lon, lat in FIELD]
    mission = parse_mission({"area": {"vertices_latlon_deg": lonlat}})
    area, world = mission_ground(mission)
    assert world is None and area.geo is not None and area.geometry is not None
    assert not mission.has_world
    with pytest.raises(ConfigError, match="give the area a 'world:'"):
        build_world(mission)


@pytest.mark.parametrize(
    ("area", "message"),
    [
        (
            {
                "vertices_m": [[0, 0], [30, 0], [30, 30], [0, 30]],
                "exclusions": [{"vertices_m": [[-5, -5], [40, -5], [40, 40], [-5, 40]]}],
            },
            "cover the whole area",
        ),
        ({"vertices_m": [[0, 0], [30, 30], [30, 0], [0, 30]]}, "not valid"),
        ({"vertices_m": [[-3, 0], [30, 0], [30, 30]]}, "x, y >= 0"),
        (
            {
                "vertices_m": [[0, 0], [30, 0], [30, 30]],
                "exclusions": [{"circle": {"lat_deg": 1, "lon_deg": 2, "radius_m": 3}}],
            },
            "vertices_m",
        ),
        (
            {"vertices_latlon_deg": [[47.45, 8.68], [47.4509, 8.6813], [47.45, 8.6813], [47.4509, 8.68]]},
            "self-intersection",
        ),
    ],
)
def test_an_area_that_cannot_be_flown_is_refused_in_one_line(area: dict[str, Any], message: str) -> None:
    with pytest.raises(ConfigError, match=message) as e:
        mission_ground(parse_mission({"area": area}))
    assert len(e.value.problems) == 1 and "\n" not in e.value.problems[0]


def test_a_takeoff_in_wgs84_over_an_area_in_field_metres_is_refused() -> None:
    with pytest.raises(ConfigError, match="'takeoff_latlon_deg' needs the area in WGS84"):
        parse_mission({"area": {"vertices_m": OUTLINE_M, "takeoff_latlon_deg": [47.45, 8.68]}})


def test_an_area_beside_a_field_is_refused_with_how_to_write_it() -> None:
    with pytest.raises(ConfigError, match="world:"):
        parse_mission({"area": {"vertices_m": OUTLINE_M}, "field": {"synthetic": {"seed": 1}}})


def test_a_run_over_an_area_journals_its_detours_and_exports_within_the_area(tmp_path: Path) -> None:
    import json

    import pyogrio.raw
    import yaml

    from agent.cli import main
    from agent.export.placement import read_georef

    data = {**mission_data(), "output_dir": str(tmp_path / "runs")}
    path = tmp_path / "m.yaml"
    path.write_text(yaml.safe_dump(data))
    assert main(["run", str(path), "--quiet"]) == 0
    (run,) = (tmp_path / "runs").iterdir()
    area = json.loads((run / "area.json").read_text())
    zone = shapely.Polygon(area["exclusions_m"][0])
    outline = shapely.Polygon(area["outline_m"])
    lines = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    steps = [line for line in lines if line.get("kind") == "step"]
    flown = [p for s in steps for p in [*s.get("via_m", []), [s["x_m"], s["y_m"]]]]
    assert any("via_m" in s for s in steps)  # some leg went around the pond
    for a, b in zip(flown, flown[1:]):
        if a != b:
            assert not shapely.LineString([a, b]).intersects(zone.buffer(-0.01)), f"{a} -> {b} crosses the pond"
    placed = read_georef(run)
    assert placed is not None
    geo, _ = placed
    _, _, geometry, _ = pyogrio.raw.read(run / "treatment_zones.geojson")
    assert len(geometry) > 0
    for wkb in geometry:
        ring = np.asarray(shapely.from_wkb(wkb).exterior.coords)
        xs, ys = geo.wgs84_to_field(ring[:, 1], ring[:, 0])
        poly = shapely.Polygon(np.stack([xs, ys], axis=1))
        # within a centimetre of the mapped area (the zones are clipped in UTM, the area lies on a tangent plane)
        assert poly.intersection(zone.buffer(-0.01)).area < 1e-6
        assert poly.difference(outline.buffer(0.01)).area < 1e-6
    kml = (run / "flight.kml").read_text()
    assert "<name>boundary</name>" in kml and "<name>no-fly zone 0</name>" in kml


# ------------------------------------------------------------------ over MAVLink (the simulator, in memory)


def latlon_mission(**extra: Any) -> dict[str, Any]:
    """``mission_data``'s field and pond placed on Earth (WGS84 vertices) beside CMAC."""
    return {
        "budget_s": 600.0,
        "area": latlon_area(),
        "world": {"synthetic": {"seed": 2, "n_patches": 5, "patch_radius_m": 2.5}},
        "gp": {"grid_cells": 32},
        **extra,
    }


def test_over_mavlink_the_fence_goes_up_and_the_flight_keeps_out_of_the_zone(tmp_path: Path) -> None:
    from mavlink_harness import fly_in_memory
    from virtual_clock import run_virtual

    from agent.geo import GeoFrame

    data = latlon_mission(failsafe={"upload_fence": True, "require_autopilot_failsafes": True})
    takeoff = data["area"]["takeoff_latlon_deg"]
    # the vehicle boots at the take-off point: home is there
    start = GeoFrame(CMAC[0], CMAC[1]).geodetic_to_enu(takeoff[0], takeoff[1])[:2]
    flown = run_virtual(fly_in_memory(data, tmp_path, start_xy_m=(float(start[0]), float(start[1]))))
    fence = flown.journal_events("autopilot fence")
    assert fence and fence[0]["fence_ok"] is True
    sent = flown.server.sim.fence
    assert sent is not None and len(sent) >= 4 + 4  # the grown boundary's vertices and the pond's
    geometry = flown.world.area.geometry
    assert geometry is not None
    zone = geometry.exclusions_m[0]
    steps = [r for r in flown.records if r["kind"] == "step"]
    path = [p for s in steps for p in [*s.get("via_m", []), [s["x_m"], s["y_m"]]]]
    assert len(path) > 10
    frames = np.array([[s["x_m"], s["y_m"]] for s in steps if "footprint" in s])
    assert not shapely.contains_xy(zone, frames[:, 0], frames[:, 1]).any()
    for a, b in zip(path, path[1:]):
        if a != b:
            assert not shapely.LineString([a, b]).intersects(zone.buffer(-0.05)), f"{a} -> {b} crosses the pond"


def test_over_mavlink_a_boundary_far_from_the_vehicle_is_refused_before_take_off(tmp_path: Path) -> None:
    from mavlink_harness import fly_in_memory
    from virtual_clock import run_virtual

    from agent.autopilot.base import FieldElsewhereError

    data = latlon_mission()
    with pytest.raises(FieldElsewhereError, match="km from the field") as e:
        run_virtual(fly_in_memory(data, tmp_path, home_lat_deg=47.45, home_lon_deg=8.68))
    assert "\n" not in str(e.value)


# ------------------------------------------------------------------ the example farm field

FARM = Path(__file__).resolve().parents[2] / "examples" / "missions"


def _unseen_m2(world: Any, result: MissionResult) -> float:
    """The mapped ground no frame covered, m² (every frame's north-up footprint)."""
    side = 2 * 7.0 * np.tan(np.radians(33.0 / 2))
    frames = [(s.x_m, s.y_m) for s in result.steps if s.alt_m is not None]
    covered = shapely.union_all(
        [shapely.box(x - side / 2, y - side / 2, x + side / 2, y + side / 2) for x, y in frames]
    )
    return float(world.area.geometry.mapped_m.difference(covered).area)


@pytest.mark.slow
@pytest.mark.parametrize(("example", "planner"), [("farm_geojson", "ipp"), ("farm_plan", "lawnmower")])
def test_the_example_farm_is_mapped_whole_around_its_pond_and_pylon(example: str, planner: str) -> None:
    import yaml

    from agent.config import load_mission

    data = yaml.safe_load(load_mission(FARM / f"{example}.yaml").to_yaml())
    data["planner"]["kind"] = planner
    world, result, sent = fly(data)
    _assert_stays_out(world, result, sent)
    for zone in world.area.geometry.exclusions_m[1:]:  # the pylon too
        frames = np.array([(s.x_m, s.y_m) for s in result.steps if s.alt_m is not None])
        assert not shapely.contains_xy(zone, frames[:, 0], frames[:, 1]).any()
    assert result.steps[-1].weed_coverage_pct == pytest.approx(100.0)
    if planner == "lawnmower":
        assert result.stop_reason == "lawnmower complete" and _unseen_m2(world, result) == pytest.approx(0.0, abs=1e-6)
    else:  # the weed objective ends by itself; what it leaves unseen is slivers of a few centimetres
        assert result.stop_reason == "map complete" and _unseen_m2(world, result) < 0.5
