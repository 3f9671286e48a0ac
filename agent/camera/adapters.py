"""The real camera ``camera.kind`` names, built over the autopilot whose telemetry poses it."""

from __future__ import annotations

from agent.autopilot.base import Autopilot
from agent.camera.frame import Camera
from agent.camera.placing import FramePlacer
from agent.config import CameraConfig


def real_camera(camera: CameraConfig, autopilot: Autopilot) -> Camera:
    """The ``opencv``, ``folder`` or ``mavlink`` camera of ``camera``, posed by ``autopilot``'s telemetry."""
    placer = FramePlacer.from_config(autopilot, camera)
    if camera.kind == "folder":
        from agent.camera.folder import FolderCamera

        assert camera.folder is not None
        return FolderCamera(camera.folder, placer, timeout_s=camera.capture_timeout_s)
    if camera.kind == "opencv":
        from agent.camera.opencv import OpenCVCamera

        assert camera.device is not None
        return OpenCVCamera(camera.device, placer, timeout_s=camera.capture_timeout_s)
    if camera.kind == "mavlink":
        from agent.camera.mavlink_camera import MavlinkCamera

        m = camera.mavlink
        assert m is not None
        return MavlinkCamera(
            m.connect,
            placer,
            target_system=m.target_system,
            target_component=m.target_component,
            image_root=m.image_root,
            timeout_s=camera.capture_timeout_s,
        )
    raise ValueError(f"camera.kind {camera.kind!r} is not a real camera")
