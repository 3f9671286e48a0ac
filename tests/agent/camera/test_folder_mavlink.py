"""The folder camera over the built-in MAVLink simulator: a writer renders each image from the
field at the telemetry's pose and writes it late, with EXIF GPS; each frame's samples are the
simulated camera's from its georeferenced footprint, and so is the map."""

import asyncio
import copy
import time

import numpy as np
import pytest
from image_files import write_png
from mavlink_harness import fly_over_mavlink

from agent.camera.folder import FolderCamera
from agent.camera.placing import FramePlacer
from agent.camera.segmentation import observations
from agent.mission.resume import rebuild_map
from agent.mission.settings import FlightSettings
from sim.camera import SimulatedCamera

MISSION = {
    "name": "folder-mavlink",
    "seed": 2,
    "budget_s": 150.0,
    "field": {"synthetic": {"seed": 5, "size_m": [24.0, 24.0], "n_patches": 6, "patch_radius_m": 2.5}},
    "gp": {"grid_cells": 32},
}


@pytest.mark.udp
def test_a_folder_camera_over_mavlink_makes_the_simulated_cameras_map(tmp_path):
    folder = tmp_path / "images"
    folder.mkdir()

    async def writer(server, flight, steps, events) -> None:
        """An interval camera on the vehicle: every 20 ms an image of the ground under the
        telemetry's pose, written 10 ms later with its exposure time and GPS fix."""
        autopilot = flight.autopilot
        n = 0
        while True:
            s = await autopilot.state()
            geo = autopilot.geo
            if s.in_air and s.alt_m > 1.0 and geo is not None:
                pose = (s.x_m, s.y_m, s.alt_m, s.time_s)
                exposed = time.time()
                frame = await SimulatedCamera(flight.world.field, lambda: pose,
                                              fov_deg=33.0).capture()  # fmt: skip
                lat, lon = geo.field_to_wgs84(s.x_m, s.y_m)
                await asyncio.sleep(0.01)
                write_png(folder / f"IMG_{n:05d}.png", frame.image, lat_deg=float(lat), lon_deg=float(lon),
                          exposure_wall_s=exposed)  # fmt: skip
                n += 1
            await asyncio.sleep(0.02)

    def folder_camera(flight):
        return FolderCamera(folder, FramePlacer(flight.autopilot, fov_deg=33.0), timeout_s=3.0, slack_s=0.0)

    # The writer renders level, north-up frames (a camera on a gimbal that holds north): the
    # simulator reports no attitude, so the agent places each frame level and north-up too.
    flown = asyncio.run(
        fly_over_mavlink(MISSION, tmp_path / "folder", during=writer, camera=folder_camera, attitude=False)
    )
    field, area, mission = flown.world.field, flown.world.area, flown.mission
    steps = [r for r in flown.records if r.get("kind") == "step"]
    frames = [r for r in steps if r.get("observations")]
    skipped = [(r.get("step"), r.get("note"), r.get("frame_skipped")) for r in steps if r.get("frame_skipped")]
    assert len(frames) >= 10 and not skipped, skipped
    # what the simulated camera sees from each frame's georeferenced footprint: the same samples
    as_simulated = []
    for r in steps:
        r = copy.deepcopy(r)
        if r.get("observations"):
            fp = r["footprint"]
            truth = SimulatedCamera(field, lambda fp=fp: (fp["x_m"], fp["y_m"], fp["alt_m"], 0.0), fov_deg=33.0)
            k = round(len(r["observations"]["weed_fraction"]) ** 0.5)
            xy, weed = observations(asyncio.run(truth.capture()), k)
            np.testing.assert_allclose(r["observations"]["xy_m"], xy, atol=0.01)
            assert np.abs(np.asarray(r["observations"]["weed_fraction"]) - weed).max() < 0.02
            r["observations"] = {"xy_m": xy.tolist(), "weed_fraction": weed.tolist()}
        as_simulated.append(r)
    # so the map the folder camera made is the one the simulated camera's frames make
    folder_map = flown.result.state.mean_map(area)[area.field_mask]
    simulated_map = rebuild_map(as_simulated, area, FlightSettings.from_mission(mission, area))[0].mean_map(area)[
        area.field_mask
    ]
    diff = np.abs(folder_map - simulated_map)
    print(
        f"\nfolder camera over MAVLink: {len(frames)} frames, map |diff| mean {diff.mean():.5f}, max {diff.max():.5f}"
    )
    assert diff.max() < 0.02


@pytest.mark.udp
def test_a_folder_that_stalls_over_mavlink_leaves_gaps_and_the_mission_ends(tmp_path):
    folder = tmp_path / "images"
    folder.mkdir()

    async def two_images(server, flight, steps, events) -> None:
        """The camera writes two images once airborne, then stalls."""
        n = 0
        while n < 2:
            s = await flight.autopilot.state()
            if s.in_air and s.alt_m > 1.0:
                pose = (s.x_m, s.y_m, s.alt_m, s.time_s)
                frame = await SimulatedCamera(flight.world.field, lambda: pose, fov_deg=33.0).capture()
                write_png(folder / f"IMG_{n:05d}.png", frame.image)
                n += 1
            await asyncio.sleep(0.02)

    def folder_camera(flight):
        return FolderCamera(folder, FramePlacer(flight.autopilot, fov_deg=33.0), timeout_s=0.3, slack_s=0.0)

    data = {**MISSION, "budget_s": 60.0}
    flown = asyncio.run(fly_over_mavlink(data, tmp_path / "run", during=two_images, camera=folder_camera))
    steps = [r for r in flown.records if r.get("kind") == "step"]
    gaps = [r for r in steps if r.get("frame_skipped")]
    assert len(gaps) >= 2 and all("no new image" in r["note"] for r in gaps)
    assert len([r for r in steps if r.get("observations")]) <= 2
    assert flown.result.stop_reason in ("budget", "return reserve", "map complete")
    x, y, z = flown.server.sim.vehicle.position_m
    assert not flown.server.sim.armed and z == 0.0  # home and landed, not hanging in the air
