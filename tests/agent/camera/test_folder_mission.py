"""A mission flown with the folder camera, fed by a writer that renders each image from the
field at the vehicle's pose and writes it late, with EXIF GPS: the same map as the simulated
camera's; and a folder that stops: gaps in the log, a mission that ends."""

import asyncio
import json
import time

import flights
import numpy as np
import yaml
from image_files import write_png

from agent.camera.folder import FolderCamera
from agent.camera.placing import FramePlacer
from agent.cli import main
from agent.geo import GeoFrame
from agent.journal import Journal, read_journal
from sim.camera import SimulatedCamera

GEO = GeoFrame(48.1, 11.5, 520.0, 0.0)
MISSION = {
    "name": "folder",
    "seed": 1,
    "budget_s": 40.0,
    "field": {"synthetic": {"seed": 4, "size_m": [20.0, 20.0], "n_patches": 3, "patch_radius_m": 2.0}},
    "gp": {"grid_cells": 32},
}


async def _writer(folder, field, vehicle, *, frames: int | None, period_s: float = 0.03, delay_s: float = 0.02):
    """An interval camera: every ``period_s`` an image of the ground under the vehicle, written
    ``delay_s`` later with the exposure time and the GPS fix of that moment."""
    render = SimulatedCamera(field, lambda: (vehicle.x_m, vehicle.y_m, vehicle.alt_m, vehicle.time_s), fov_deg=33.0)
    n = 0
    while frames is None or n < frames:
        if vehicle.alt_m > 0.5:
            exposed = time.time()
            frame = await render.capture()
            lat, lon = GEO.field_to_wgs84(frame.footprint.center_x_m, frame.footprint.center_y_m)
            await asyncio.sleep(delay_s)
            write_png(folder / f"IMG_{n:05d}.png", frame.image, lat_deg=float(lat), lon_deg=float(lon),
                      exposure_wall_s=exposed)  # fmt: skip
            n += 1
        await asyncio.sleep(period_s)


def _fly(tmp_path, *, folder_frames: int | None | str, timeout_s: float = 2.0, mission=MISSION):
    flight = flights.flight(mission)
    world = flight.world
    journal = Journal.create(tmp_path / "run", name="folder")
    folder = tmp_path / "images"
    folder.mkdir()
    if folder_frames != "simulated":
        placer = FramePlacer(flight.autopilot, fov_deg=33.0, geo=lambda: GEO)
        flight.camera = FolderCamera(folder, placer, timeout_s=timeout_s, slack_s=0.0)

    async def main():
        writer = None
        if folder_frames != "simulated":
            frames = folder_frames if isinstance(folder_frames, int) else None
            writer = asyncio.create_task(_writer(folder, world.field, flight.vehicle, frames=frames))
        try:
            return await flights.fly_async(flight, journal=journal)
        finally:
            if writer is not None:
                writer.cancel()

    result = asyncio.run(main())
    journal.close()
    return result, world, read_journal(journal.path)


def test_the_folder_camera_makes_the_simulated_cameras_map(tmp_path):
    sim, world, _ = _fly(tmp_path / "sim", folder_frames="simulated")
    fold, _, log = _fly(tmp_path / "folder", folder_frames=None)
    mask = world.area.field_mask
    a, b = sim.state.mean_map(world.area)[mask], fold.state.mean_map(world.area)[mask]
    assert np.abs(a - b).max() < 0.02
    assert fold.steps[-1].n_observations == sim.steps[-1].n_observations
    assert not any(r.get("frame_skipped") for r in log.steps)
    # the footprints are the georeferenced ones, journaled with their corners
    assert all("corners_m" in r["footprint"] for r in log.steps if "footprint" in r)


def test_a_stalled_folder_leaves_journaled_gaps_not_a_hang(tmp_path):
    # gaps without end: how many fit in the budget depends on the machine, so the camera is never
    # given up here (a run of camera.max_failed_frames gaps ends the mission: test_onnx_seg)
    patient = {**MISSION, "camera": {"max_failed_frames": 1000}}
    result, _, log = _fly(tmp_path, folder_frames=4, timeout_s=0.2, mission=patient)
    skipped = [r for r in log.steps if r.get("frame_skipped")]
    seen = [r for r in log.steps if r.get("observations")]
    assert 1 <= len(seen) <= 4 and len(skipped) >= 1
    assert all("no new image" in r["note"] and "stalled" in r["note"] for r in skipped)
    assert result.stop_reason in ("budget", "return reserve", "map complete")
    json.dumps(log.steps)  # every line as written


def test_the_cli_flies_on_when_the_folder_camera_never_delivers(tmp_path):
    (tmp_path / "images").mkdir()
    mission = {
        **MISSION,
        "budget_s": 20.0,
        "camera": {"kind": "folder", "folder": "images", "capture_timeout_s": 0.2},
    }
    path = tmp_path / "mission.yaml"
    path.write_text(yaml.safe_dump(mission))
    assert main(["run", str(path), "--output-dir", str(tmp_path / "runs"), "--quiet"]) == 0
    (run,) = (tmp_path / "runs").iterdir()
    steps = read_journal(run).steps
    assert steps and all(r.get("frame_skipped") and "no new image" in r["note"] for r in steps)
    assert (run / "flight.geojson").is_file() and (run / "weed_mean.tif").is_file()
