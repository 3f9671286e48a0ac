"""The folder camera over a grower's boundary with no world under it (a real flight's shape): the
CLI's ``run`` against the MAVLink simulator over UDP, and a summary that holds no truth's figure."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pytest

from agent.config import parse_mission
from agent.report import TRUTH_KEYS
from sim.world import mission_ground

EXAMPLES = Path(__file__).resolve().parents[3] / "examples"


@pytest.mark.udp
def test_a_real_camera_over_a_boundary_flies_with_no_truth_in_its_summary(tmp_path: Path) -> None:
    """The CLI's own path: ``run`` over the example farm's boundary (no world) with the folder
    camera, against the MAVLink simulator over UDP; a camera on the vehicle renders each image
    from a stand-in ground at the simulator's own pose and writes it with its GPS fix."""
    import json
    import threading
    import time

    import yaml
    from image_files import write_png
    from mavlink_harness import free_udp_port

    from agent.cli import main
    from sim.camera import SimulatedCamera
    from sim.mavlink_vehicle import INSTANT_BOOT, MavlinkVehicleServer
    from sim.world import world_field

    port = free_udp_port()
    images = tmp_path / "images"
    images.mkdir()
    data: dict[str, Any] = {
        "name": "farm-real",
        "budget_s": 90.0,
        "area": {
            "file": str(EXAMPLES / "fields" / "farm.geojson"),
            "feature": "field",
            "exclusions": [{"file": str(EXAMPLES / "fields" / "farm.geojson"), "feature": "pond"}],
            "takeoff_latlon_deg": [47.45126, 8.6842],
        },
        "camera": {"kind": "folder", "folder": str(images), "capture_timeout_s": 3.0},
        "gp": {"grid_cells": 32},
        "autopilot": {"connect": f"udpin:127.0.0.1:{port}"},
        "output_dir": str(tmp_path / "runs"),
    }
    path = tmp_path / "farm-real.yaml"
    path.write_text(yaml.safe_dump(data))
    mission = parse_mission(data)
    area, world = mission_ground(mission)
    geo, geometry = area.geo, area.geometry
    assert world is None and geo is not None and geometry is not None
    ground = world_field(parse_mission({**data, "world": {"synthetic": {"seed": 4}}}), geometry)
    assert main(["validate", str(path)]) == 0

    async def fly() -> int:
        home = (47.45126, 8.6842)
        async with MavlinkVehicleServer(
            [f"udpout:127.0.0.1:{port}"],
            speedup=10.0,
            **{**INSTANT_BOOT, "home_lat_deg": home[0], "home_lon_deg": home[1]},
        ) as server:
            sim = server.sim
            stop = threading.Event()

            async def camera_on_the_vehicle() -> None:
                n = 0
                while not stop.is_set():
                    x, y, z = sim.vehicle.position_m
                    if sim.armed and z > 1.0:
                        lat, lon = sim.geo.field_to_wgs84(x, y)
                        fx, fy = geo.wgs84_to_field(lat, lon)
                        pose = (float(fx), float(fy), float(z), 0.0)
                        frame = await SimulatedCamera(ground, lambda: pose, fov_deg=33.0).capture()
                        write_png(images / f"IMG_{n:05d}.png", frame.image, lat_deg=float(lat), lon_deg=float(lon),
                                  exposure_wall_s=time.time())  # fmt: skip
                        n += 1
                    await asyncio.sleep(0.05)

            writer = asyncio.create_task(camera_on_the_vehicle())
            try:
                return await asyncio.to_thread(main, ["run", str(path), "--quiet"])
            finally:
                stop.set()
                await writer

    assert asyncio.run(fly()) == 0
    (run,) = (tmp_path / "runs").iterdir()
    summary = json.loads((run / "summary.json").read_text())
    for key in TRUTH_KEYS + ("oracle_zone_recall_pct", "oracle_sprayed_pct"):
        assert key not in summary
    assert summary["area_seen_pct"] > 0 and summary["expected_weed_m2"] >= 0
    assert summary["observations"] > 8
    assert json.loads((run / "georef.json").read_text())["source"] == "the area's boundary"
