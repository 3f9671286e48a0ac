"""The MAVLink camera against a small camera peer over loopback UDP: it answers
MAV_CMD_IMAGE_START_CAPTURE, writes the image and sends CAMERA_IMAGE_CAPTURED with its URL."""

import asyncio
import functools
import http.server
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from image_files import write_png
from mavlink_harness import free_udp_port
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from agent.autopilot.inprocess import InProcessAutopilot
from agent.autopilot.link import MavlinkLink
from agent.camera.frame import FrameError, footprint_side_m
from agent.camera.mavlink_camera import MavlinkCamera, image_path
from agent.camera.placing import FramePlacer
from agent.cli import main
from agent.geo import GeoFrame
from sim.vehicle import KinematicVehicle

GEO = GeoFrame(47.4, 8.5, 400.0, 0.0)


def _image(n: int) -> np.ndarray:
    return np.random.default_rng(n).integers(0, 256, size=(40, 40, 3), dtype=np.uint8)


class CameraPeer:
    """A MAVLink camera (component 100): ``mode`` is how it answers a capture command."""

    def __init__(self, port: int, storage: Path, *, mode: str = "file", url_base: str = "") -> None:
        self.port, self.storage, self.mode, self.url_base = port, storage, mode, url_base
        self.commands: list[tuple[float, float]] = []  # (total images, sequence number) of each command
        self.link: MavlinkLink | None = None
        self._tasks: set[asyncio.Task[None]] = set()

    async def __aenter__(self) -> "CameraPeer":
        self.link = await MavlinkLink.open(f"udpin:127.0.0.1:{self.port}", system_id=1, component_id=100)
        self.link.add_listener(self._on_message)
        return self

    async def __aexit__(self, *exc: object) -> None:
        for t in self._tasks:
            t.cancel()
        assert self.link is not None
        await self.link.close()

    def _on_message(self, msg) -> None:
        if msg.get_type() != "COMMAND_LONG" or msg.command != mavlink2.MAV_CMD_IMAGE_START_CAPTURE:
            return
        if msg.target_component != 100 or self.mode == "silent":
            return
        self.commands.append((msg.param3, msg.param4))
        assert self.link is not None
        result = mavlink2.MAV_RESULT_DENIED if self.mode == "refuse" else mavlink2.MAV_RESULT_ACCEPTED
        self.link.send(self.link.mav.command_ack_encode(mavlink2.MAV_CMD_IMAGE_START_CAPTURE, result))
        if self.mode != "refuse":
            task = asyncio.get_running_loop().create_task(self._shoot(len(self.commands)))
            self._tasks.add(task)

    async def _shoot(self, n: int) -> None:
        exposed = time.time()
        await asyncio.sleep(0.05)  # the camera writes its file
        name = f"IMG_{n:04d}.png"
        write_png(self.storage / name, _image(n))
        lat, lon = GEO.field_to_wgs84(4.0 + n, 6.0)
        url = {
            "file": f"file://{self.storage / name}",
            "mounted": f"/DCIM/100CAMERA/{name}",
            "http": f"{self.url_base}/{name}",
            "fail": "",
        }[self.mode]
        assert self.link is not None
        self.link.send(
            self.link.mav.camera_image_captured_encode(
                int(1000 * n), int(exposed * 1e6), 0, int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)),
                400_000, 7000, [1.0, 0.0, 0.0, 0.0], n - 1, 0 if self.mode == "fail" else 1, url.encode(),
            )
        )  # fmt: skip


async def _placer() -> FramePlacer:
    autopilot = InProcessAutopilot(KinematicVehicle(start_xy_m=(2.0, 3.0), speed_m_s=2.0, climb_m_s=1.0))
    await autopilot.connect()
    await autopilot.takeoff(7.0)
    return FramePlacer(autopilot, fov_deg=33.0, geo=lambda: GEO)


def _camera(port: int, placer: FramePlacer, **kwargs) -> MavlinkCamera:
    return MavlinkCamera(f"udpout:127.0.0.1:{port}", placer, **kwargs)


@pytest.mark.udp
@pytest.mark.parametrize("mode", ["file", "mounted"])
def test_each_capture_is_commanded_and_its_image_read(tmp_path, mode):
    storage = tmp_path / "camera"
    storage.mkdir()

    async def run():
        port = free_udp_port()
        async with CameraPeer(port, storage, mode=mode) as peer:
            camera = _camera(port, await _placer(), timeout_s=3.0, image_root=storage if mode == "mounted" else None)
            try:
                frames = [await camera.capture(), await camera.capture()]
            finally:
                await camera.aclose()
            return frames, peer.commands

    frames, commands = asyncio.run(run())
    assert commands == [(1.0, 1.0), (1.0, 2.0)]  # one image each, numbered
    for n, frame in enumerate(frames, start=1):
        assert (frame.image == _image(n)).all()
        # placed by the camera's own fix, at the telemetry's height
        assert frame.footprint.center_m == pytest.approx((4.0 + n, 6.0), abs=0.02)
        assert frame.footprint.side_m == pytest.approx(footprint_side_m(7.0, 33.0))


@pytest.mark.udp
def test_an_image_fetched_over_http(tmp_path):
    storage = tmp_path / "camera"
    storage.mkdir()
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(storage))
    handler.log_message = lambda *a, **k: None
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()

    async def run():
        port = free_udp_port()
        base = f"http://127.0.0.1:{server.server_address[1]}"
        async with CameraPeer(port, storage, mode="http", url_base=base):
            camera = _camera(port, await _placer(), timeout_s=3.0, download_dir=tmp_path / "frames")
            (tmp_path / "frames").mkdir()
            try:
                return await camera.capture()
            finally:
                await camera.aclose()

    try:
        frame = asyncio.run(run())
    finally:
        server.shutdown()
        server.server_close()
    assert (frame.image == _image(1)).all() and (tmp_path / "frames" / "IMG_0001.png").is_file()


@pytest.mark.udp
@pytest.mark.parametrize(
    ("mode", "needle"),
    [
        ("refuse", "refused the capture (denied)"),
        ("silent", "gave no image within 0.3 s of the capture: the camera is missing or stalled"),
        ("fail", "reports capture 0 failed"),
    ],
)
def test_a_camera_that_refuses_fails_or_is_silent_is_a_frame_error(tmp_path, mode, needle):
    async def run():
        port = free_udp_port()
        async with CameraPeer(port, tmp_path, mode=mode):
            camera = _camera(port, await _placer(), timeout_s=0.3)
            try:
                with pytest.raises(FrameError) as err:
                    await camera.capture()
            finally:
                await camera.aclose()
            return str(err.value)

    assert needle in asyncio.run(run())


def test_image_urls_map_to_paths():
    assert image_path("file:///mnt/sd/IMG%201.jpg", None) == Path("/mnt/sd/IMG 1.jpg")
    assert image_path("/DCIM/IMG_1.jpg", Path("/media/cam")) == Path("/media/cam/IMG_1.jpg")
    assert image_path("http://10.0.0.5/IMG_1.jpg", None) is None
    with pytest.raises(FrameError, match="neither a path"):
        image_path("ftp://10.0.0.5/IMG_1.jpg", None)


def test_mission_file_for_the_mavlink_camera(tmp_path, capsys):
    base = {"budget_s": 30.0, "field": {"synthetic": {"size_m": [20.0, 20.0]}}, "gp": {"grid_cells": 32}}
    for camera, needle in [
        ({"kind": "mavlink"}, "kind 'mavlink' needs 'mavlink: {connect:"),
        ({"kind": "mavlink", "mavlink": {"connect": "carrier-pigeon:1"}}, "camera.mavlink.connect"),
        (
            {"kind": "mavlink", "mavlink": {"connect": "udpin:0.0.0.0:14560", "target_component": 300}},
            "camera.mavlink.target_component",
        ),  # noqa: E501
    ]:
        path = tmp_path / "mission.yaml"
        path.write_text(yaml.safe_dump({**base, "camera": camera}))
        assert main(["validate", str(path)]) == 2
        err = " ".join(capsys.readouterr().err.split())
        assert needle in err and "Traceback" not in err, err
    path.write_text(
        yaml.safe_dump({**base, "camera": {"kind": "mavlink", "mavlink": {"connect": "udpin:0.0.0.0:14560"}}})
    )
    assert main(["validate", str(path)]) == 0


@pytest.mark.udp
def test_the_camera_is_there_before_the_flight(tmp_path):
    async def run():
        port = free_udp_port()
        async with CameraPeer(port, tmp_path):
            await _camera(port, await _placer(), timeout_s=3.0).ready()  # its HEARTBEAT
        with pytest.raises(FrameError, match=r"no HEARTBEAT from the MAVLink camera 1/100 .* within 0.3 s"):
            await _camera(free_udp_port(), await _placer(), timeout_s=0.3).ready()

    asyncio.run(run())
