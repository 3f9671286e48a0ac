"""The folder camera over the built-in MAVLink simulator: a writer renders each image from the
field at the telemetry's pose and writes it late, with EXIF GPS; the map matches the one the
telemetry-posed simulated camera makes over the same simulator."""

import asyncio
import time

import numpy as np
import pytest
from image_files import write_png
from mavlink_harness import fly_over_mavlink

from agent.camera.folder import FolderCamera
from agent.camera.placing import FramePlacer
from sim.camera import SimulatedCamera

MISSION = {
    "name": "folder-mavlink",
    "seed": 2,
    "budget_s": 60.0,
    "field": {"synthetic": {"seed": 5, "size_m": [24.0, 24.0], "n_patches": 4, "patch_radius_m": 2.0}},
    "gp": {"grid_cells": 32},
}


@pytest.mark.udp
def test_a_folder_camera_over_mavlink_makes_the_simulated_cameras_map(tmp_path):
    folder = tmp_path / "images"
    folder.mkdir()

    async def writer(server, flight, steps, events) -> None:
        """An interval camera on the vehicle: every 40 ms an image of the ground under the
        telemetry's pose, written 30 ms later with its exposure time and GPS fix."""
        autopilot = flight.autopilot
        n = 0
        while True:
            s = await autopilot.state()
            geo = getattr(autopilot, "geo", None)
            if s.in_air and s.alt_m > 1.0 and geo is not None:
                pose = (s.x_m, s.y_m, s.alt_m, s.time_s)
                exposed = time.time()
                frame = await SimulatedCamera(flight.world.field, lambda: pose,
                                              fov_deg=33.0).capture()  # fmt: skip
                lat, lon = geo.field_to_wgs84(s.x_m, s.y_m)
                await asyncio.sleep(0.03)
                write_png(folder / f"IMG_{n:05d}.png", frame.image, lat_deg=float(lat), lon_deg=float(lon),
                          exposure_wall_s=exposed)  # fmt: skip
                n += 1
            await asyncio.sleep(0.04)

    def folder_camera(flight):
        return FolderCamera(folder, FramePlacer(flight.autopilot, fov_deg=33.0), timeout_s=3.0, slack_s=0.0)

    reference = asyncio.run(fly_over_mavlink(MISSION, tmp_path / "telemetry"))
    field = reference.world.field
    flown = asyncio.run(fly_over_mavlink(MISSION, tmp_path / "folder", during=writer, camera=folder_camera))
    frames = [r for r in flown.records if r.get("kind") == "step" and r.get("observations")]
    assert frames and not any(r.get("frame_skipped") for r in flown.records if r.get("kind") == "step")
    # each frame's weed fraction is what the field holds under its georeferenced footprint
    for r in frames:
        fp = r["footprint"]
        truth = SimulatedCamera(field, lambda fp=fp: (fp["x_m"], fp["y_m"], fp["alt_m"], 0.0), fov_deg=33.0)
        image = asyncio.run(truth.capture()).image
        weed = (image[..., 0] >= 128) & (image[..., 1] < 128) & (image[..., 2] < 128)
        assert abs(float(np.mean(r["observations"]["weed_fraction"])) - float(weed.mean())) < 0.02
    # and the map is the simulated camera's, within what two MAVLink flights differ by
    mask = reference.world.area.field_mask
    a = reference.result.state.mean_map(reference.world.area)[mask]
    b = flown.result.state.mean_map(flown.world.area)[mask]
    assert np.abs(a - b).mean() < 0.02
    w_ref, w = reference.result.steps[-1].weed_coverage_pct, flown.result.steps[-1].weed_coverage_pct
    assert abs(w_ref - w) <= 15.0
