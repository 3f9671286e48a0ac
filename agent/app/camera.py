"""The camera a mission names: the simulator's (``camera.kind: simulated``) or a real one posed by
the autopilot's telemetry, with the mission's segmentation applied at capture."""

from __future__ import annotations

import asyncio

from agent.autopilot.base import Autopilot
from agent.autopilot.endpoint import EndpointError, parse_endpoint
from agent.camera.adapters import real_camera
from agent.camera.frame import Camera, FrameError
from agent.camera.onnx_seg import SegmentationModelError
from agent.camera.segmenters import SegmentedCamera, make_segmenter
from agent.config import ConfigError, MissionConfig
from agent.preflight import check_segmentation
from sim.world import no_world_error


def mission_camera(mission: MissionConfig, camera: Camera | None, autopilot: Autopilot) -> Camera:
    """The camera ``camera.kind`` names (``simulated``: ``camera``, the simulator's; a real one
    posed by ``autopilot``'s telemetry), with the mission's segmentation applied at capture
    (``labels``: none, the frames are folded by their colours). A camera folder that is not
    there or a model that cannot be loaded is a ``ConfigError``."""
    c = mission.camera
    if c.kind == "folder" and c.folder is not None and not c.folder.is_dir():
        raise ConfigError([f"camera.folder: {c.folder} is not a directory (the camera writes its images there)"])
    if c.kind == "mavlink" and c.mavlink is not None:
        try:
            parse_endpoint(c.mavlink.connect)
        except EndpointError as exc:
            raise ConfigError([f"camera.mavlink.connect: {exc}"]) from None
    if c.kind != "simulated":
        camera = real_camera(c, autopilot)
    if camera is None:
        raise no_world_error("camera.kind 'simulated'")
    if mission.camera.segmentation == "labels":
        return camera
    try:
        segmenter = make_segmenter(mission.camera)
    except SegmentationModelError as exc:
        raise ConfigError([f"camera.onnx: {exc}"]) from None
    check_segmentation(mission, segmenter)  # the one model the flight runs, on a frame of the camera's size
    return SegmentedCamera(camera, segmenter)


def camera_ready(camera: Camera) -> None:
    """A real camera is there before anything flies (opened, a first frame, a heartbeat);
    ``ConfigError`` saying why not."""
    try:
        asyncio.run(camera.ready())
    except FrameError as exc:
        raise ConfigError([f"camera: {exc}"], source="run") from None
