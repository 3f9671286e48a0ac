"""The OpenCV camera against a video file the test writes (played at its frame rate, as a
camera delivers), a device that blocks, and one that is not there."""

import asyncio
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from agent.autopilot.inprocess import InProcessAutopilot
from agent.camera.frame import FrameError, footprint_side_m
from agent.camera.opencv import OpenCVCamera
from agent.camera.placing import FramePlacer
from agent.cli import main
from sim.vehicle import KinematicVehicle

FPS = 20.0
SIDE_PX = 64


def _video(path, frames: int) -> str:
    """Frame i is a uniform grey of level 3·i (its index, read back from the pixels)."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), FPS, (SIDE_PX, SIDE_PX))
    assert writer.isOpened()
    for i in range(frames):
        writer.write(np.full((SIDE_PX, SIDE_PX, 3), 3 * i, dtype=np.uint8))
    writer.release()
    return str(path)


def _index(image: np.ndarray) -> int:
    return round(float(image.mean()) / 3.0)


async def _placer() -> FramePlacer:
    autopilot = InProcessAutopilot(KinematicVehicle(start_xy_m=(6.0, 9.0), speed_m_s=2.0, climb_m_s=1.0))
    await autopilot.connect()
    await autopilot.takeoff(7.0)
    return FramePlacer(autopilot, fov_deg=33.0)


def test_each_capture_gets_a_frame_newer_than_the_last_and_drops_the_ones_between(tmp_path):
    video = _video(tmp_path / "flight.avi", 80)

    async def run():
        camera = OpenCVCamera(video, await _placer(), timeout_s=3.0)
        try:
            first = await camera.capture()
            dropped_before = camera.frames_dropped
            await asyncio.sleep(0.3)  # the vehicle flies on to the next waypoint; the stream goes on
            second = await camera.capture()
            return first, second, dropped_before, camera
        finally:
            camera.close()

    first, second, dropped_before, camera = asyncio.run(run())
    i1, i2 = _index(first.image), _index(second.image)
    assert i2 > i1
    # every frame between the two captures was read and dropped: the second is the latest one
    assert camera.frames_dropped - dropped_before == i2 - i1 - 1
    assert first.image.shape == (SIDE_PX, SIDE_PX, 3) and first.image.dtype == np.uint8
    assert first.footprint.center_m == pytest.approx((6.0, 9.0))
    assert first.footprint.side_m == pytest.approx(footprint_side_m(7.0, 33.0))


def test_a_stream_that_ends_is_a_frame_error(tmp_path):
    video = _video(tmp_path / "short.avi", 2)

    async def run():
        camera = OpenCVCamera(video, await _placer(), timeout_s=3.0)
        try:
            with pytest.raises(FrameError, match="delivered no more frames"):
                for _ in range(5):
                    await camera.capture()
        finally:
            camera.close()

    asyncio.run(run())


class BlockingDevice:
    """A camera that opens and then never delivers a frame (a stalled USB camera)."""

    def __init__(self, release: threading.Event) -> None:
        self.release_event = release

    def isOpened(self) -> bool:  # noqa: N802
        return True

    def read(self):
        self.release_event.wait()
        return False, None

    def get(self, prop_id: int) -> float:
        return 0.0

    def release(self) -> None:
        pass


def test_a_device_that_blocks_is_a_frame_error_within_the_timeout():
    release = threading.Event()

    async def run():
        camera = OpenCVCamera(0, await _placer(), timeout_s=0.2, open_source=lambda _: BlockingDevice(release))
        try:
            with pytest.raises(FrameError, match=r"gave no frame within 0.2 s: the camera stalled"):
                await camera.capture()
        finally:
            camera.close()
            release.set()

    asyncio.run(run())


def test_a_device_that_is_not_there_is_named(tmp_path):
    async def run():
        camera = OpenCVCamera(str(tmp_path / "no-such.avi"), await _placer(), timeout_s=2.0)
        with pytest.raises(FrameError, match="cannot be opened"):
            await camera.capture()

    asyncio.run(run())


def test_mission_file_needs_the_device_and_the_folder(tmp_path, capsys):
    base = {"budget_s": 30.0, "field": {"synthetic": {"size_m": [20.0, 20.0]}}, "gp": {"grid_cells": 32}}
    cases = [
        ({"kind": "opencv"}, "kind 'opencv' needs 'device'"),
        ({"kind": "folder"}, "kind 'folder' needs 'folder'"),
        ({"kind": "folder", "folder": "not-there"}, "is not a directory"),
        ({"kind": "opencv", "device": 0, "max_tilt_deg": 80}, "camera.max_tilt_deg"),
        ({"kind": "opencv", "device": 0, "capture_timeout_s": 30}, "camera.capture_timeout_s"),
        ({"kind": "webcam"}, "camera.kind"),
    ]
    for camera, needle in cases:
        path = tmp_path / "mission.yaml"
        path.write_text(yaml.safe_dump({**base, "camera": camera}))
        assert main(["validate", str(path)]) == 2
        err = " ".join(capsys.readouterr().err.split())
        assert needle in err and "Traceback" not in err, err


def test_the_real_field_example_validates(capsys):

    example = Path(__file__).resolve().parents[3] / "examples" / "missions" / "real_field.yaml"
    assert main(["validate", str(example)]) == 0
    assert "autopilot serial:/dev/ttyAMA0:921600" in " ".join(capsys.readouterr().err.split())


def _camera_mission(tmp_path, device) -> tuple[dict, Path]:
    """A small mission flown with the OpenCV camera ``device``, and its file."""
    mission = {
        "budget_s": 30.0,
        "field": {"synthetic": {"size_m": [20.0, 20.0]}},
        "gp": {"grid_cells": 32},
        "camera": {"kind": "opencv", "device": str(device), "capture_timeout_s": 1.0},
    }
    path = tmp_path / "mission.yaml"
    path.write_text(yaml.safe_dump(mission))
    return mission, path


def test_a_missing_camera_stops_the_run_before_anything_flies(tmp_path, capsys):
    _, path = _camera_mission(tmp_path, tmp_path / "no-camera.avi")
    assert main(["run", str(path), "--output-dir", str(tmp_path / "runs"), "--quiet"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "camera: camera.device" in err and "cannot be opened" in err and "Traceback" not in err
    assert not (tmp_path / "runs").exists()


def test_ready_waits_for_the_first_frame(tmp_path):
    video = _video(tmp_path / "v.avi", 10)

    async def run():
        camera = OpenCVCamera(video, await _placer(), timeout_s=3.0)
        try:
            await camera.ready()
            assert camera.frames_read >= 1
        finally:
            camera.close()

    asyncio.run(run())


def test_validate_probes_the_camera_and_says_when_it_does_not_answer(tmp_path, capsys):
    mission, path = _camera_mission(tmp_path, tmp_path / "no-camera.avi")
    assert main(["validate", str(path)]) == 0
    err = " ".join(capsys.readouterr().err.split())
    assert "warning camera: camera.device" in err and "run refuses to fly until the camera answers" in err, err
    video = _video(tmp_path / "v.avi", 10)  # a camera that answers: no warning
    path.write_text(yaml.safe_dump({**mission, "camera": {**mission["camera"], "device": str(video)}}))
    assert main(["validate", str(path)]) == 0
    assert "warning camera" not in " ".join(capsys.readouterr().err.split())
