"""The camera's pose at exposure: telemetry sampled around a capture, interpolated to the moment
the image was taken.

Real cameras say when they exposed in wall-clock time (a file's EXIF time or modification time,
a grab's timestamp); telemetry says where the vehicle was in mission time. ``PoseHistory`` keeps
both for each telemetry sample it is given, so a wall-clock exposure time finds its pose by
linear interpolation between the samples either side (the nearest end outside them).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

from agent.autopilot.base import VehicleState
from agent.camera.georef import Pose


def pose_of(state: VehicleState) -> Pose:
    """A telemetry sample as a camera pose (attitude not reported: level, nose along +y)."""
    return Pose(
        state.x_m,
        state.y_m,
        state.alt_m,
        0.0 if state.roll_deg is None else state.roll_deg,
        0.0 if state.pitch_deg is None else state.pitch_deg,
        0.0 if state.yaw_deg is None else state.yaw_deg,
        state.time_s,
    )


def _lerp(a: float, b: float, w: float) -> float:
    return a + (b - a) * w


def _lerp_deg(a: float, b: float, w: float) -> float:
    d = (b - a + 180.0) % 360.0 - 180.0  # the short way round
    return a + d * w


@dataclass
class PoseHistory:
    """Telemetry samples by wall-clock time, the last ``keep`` of them."""

    keep: int = 512

    def __post_init__(self) -> None:
        self._wall_s: list[float] = []
        self._poses: list[Pose] = []

    def __len__(self) -> int:
        return len(self._poses)

    def add(self, wall_s: float, state: VehicleState) -> None:
        if not (math.isfinite(state.x_m) and math.isfinite(state.y_m) and state.link_ok):
            return  # no position: nothing to place a frame by
        i = bisect.bisect_right(self._wall_s, wall_s)
        self._wall_s.insert(i, wall_s)
        self._poses.insert(i, pose_of(state))
        if len(self._poses) > self.keep:
            del self._wall_s[0], self._poses[0]

    def at(self, wall_s: float) -> Pose | None:
        """The pose at wall-clock ``wall_s``; None before any sample."""
        if not self._poses:
            return None
        i = bisect.bisect_left(self._wall_s, wall_s)
        if i == 0:
            return self._poses[0]
        if i == len(self._poses):
            return self._poses[-1]
        t0, t1 = self._wall_s[i - 1], self._wall_s[i]
        a, b = self._poses[i - 1], self._poses[i]
        w = 0.0 if t1 == t0 else (wall_s - t0) / (t1 - t0)
        return Pose(
            _lerp(a.x_m, b.x_m, w),
            _lerp(a.y_m, b.y_m, w),
            _lerp(a.alt_m, b.alt_m, w),
            _lerp(a.roll_deg, b.roll_deg, w),
            _lerp(a.pitch_deg, b.pitch_deg, w),
            _lerp_deg(a.yaw_deg, b.yaw_deg, w) % 360.0,
            _lerp(a.time_s, b.time_s, w),
        )
