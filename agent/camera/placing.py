"""A real camera's frames placed on the field: the pose at exposure from the telemetry, the
footprint from the pose and the camera's intrinsics, tilted frames refused.

Shared by the ``opencv``, ``folder`` and ``mavlink`` cameras: each samples the autopilot's
telemetry around a capture (``sample``) and hands over the image, its exposure time on the wall
clock, and a GPS fix of its own where it has one (``place``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from agent.autopilot.base import Autopilot
from agent.camera.frame import Frame, FrameError
from agent.camera.georef import Intrinsics, georeferenced_footprint
from agent.camera.pose import PoseHistory
from agent.config import CameraConfig
from agent.geo import GeoFrame


class FramePlacer:
    """``intrinsics``: the camera's (scaled to each image's size), or None: square pixels and
    ``fov_deg`` across the width. ``geo`` gives the field's place on Earth (None until known) for
    images that carry their own GPS fix."""

    def __init__(
        self,
        autopilot: Autopilot,
        *,
        fov_deg: float,
        intrinsics: Intrinsics | None = None,
        max_tilt_deg: float = 15.0,
        geo: Callable[[], GeoFrame | None] | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.autopilot = autopilot
        self.fov_deg = fov_deg
        self.intrinsics = intrinsics
        self.max_tilt_deg = max_tilt_deg
        self.geo = geo if geo is not None else (lambda: autopilot.geo)
        self.clock = clock
        self.history = PoseHistory()

    @classmethod
    def from_config(cls, autopilot: Autopilot, camera: CameraConfig, **kwargs: object) -> FramePlacer:
        k = camera.intrinsics
        intrinsics = None if k is None else Intrinsics(k.fx_px, k.fy_px, k.cx_px, k.cy_px, k.width_px, k.height_px)
        return cls(
            autopilot,
            fov_deg=camera.fov_deg,
            intrinsics=intrinsics,
            max_tilt_deg=camera.max_tilt_deg,
            **kwargs,  # type: ignore[arg-type]
        )

    async def sample(self) -> float:
        """One telemetry sample into the history; returns its wall-clock time."""
        state = await self.autopilot.state()
        now = self.clock()
        self.history.add(now, state)
        return now

    def place(
        self,
        image: np.ndarray,
        exposure_wall_s: float,
        *,
        lat_deg: float | None = None,
        lon_deg: float | None = None,
        attitude_deg: tuple[float, float, float] | None = None,
    ) -> Frame:
        """The frame of ``image`` exposed at ``exposure_wall_s``: posed by the telemetry (its own
        GPS fix, where given and the field is placed, for the position; its own ``attitude_deg``,
        roll, pitch and compass yaw, where given, for the attitude). ``FrameError`` without
        telemetry, ``TiltedFrame`` beyond ``max_tilt_deg``."""
        pose = self.history.at(exposure_wall_s)
        if pose is None:
            raise FrameError("no telemetry from the autopilot around the exposure: the frame cannot be placed")
        geo = self.geo()
        if lat_deg is not None and lon_deg is not None and geo is not None:
            x, y = geo.wgs84_to_field(lat_deg, lon_deg)
            pose = replace(pose, x_m=float(x), y_m=float(y))
        if attitude_deg is not None:
            roll, pitch, compass_yaw = attitude_deg
            heading = geo.heading_deg if geo is not None else 0.0  # the field's +y on the compass
            pose = replace(pose, roll_deg=roll, pitch_deg=pitch, yaw_deg=(compass_yaw - heading) % 360.0)
        h, w = image.shape[:2]
        k = self.intrinsics.scaled_to(w, h) if self.intrinsics is not None else Intrinsics.from_fov(self.fov_deg, w, h)
        footprint = georeferenced_footprint(pose, k, max_tilt_deg=self.max_tilt_deg)
        return Frame(image=image, footprint=footprint, time_s=pose.time_s)
