"""Where a real frame lies on the ground: the pose at exposure and the camera's intrinsics.

The camera is mounted looking straight down, image top towards the vehicle's nose. A pixel
``(u, v)`` (column, row; the image's top-left corner is (0, 0)) is the ray
``((u − cx)/fx, (v − cy)/fy, 1)`` in the camera frame (x right, y down, z along the optical
axis), which is the body frame's (right, −forward, down) direction; the body turns into the
field's north-east-down frame by yaw, pitch and roll (Z-Y-X), yaw measured from the field's +y
axis clockwise. The ground is flat at ``alt_m`` below the camera. A frame's footprint is its
four corners' rays on the ground: a trapezoid when the vehicle is tilted, turned by its yaw.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agent.camera.frame import Footprint, FrameError


@dataclass(frozen=True)
class Intrinsics:
    """A pinhole camera: focal lengths and principal point in pixels, and the image size."""

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    width_px: int
    height_px: int

    def __post_init__(self) -> None:
        if not (self.fx_px > 0 and self.fy_px > 0 and self.width_px > 0 and self.height_px > 0):
            raise ValueError(f"expected positive focal lengths and image size, got {self}")

    @classmethod
    def from_fov(cls, fov_deg: float, width_px: int, height_px: int) -> Intrinsics:
        """Square pixels, the principal point at the centre, ``fov_deg`` across the image's width."""
        if not 0.0 < fov_deg < 180.0:
            raise ValueError(f"expected fov_deg in (0, 180), got {fov_deg}")
        f = (width_px / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
        return cls(f, f, width_px / 2.0, height_px / 2.0, int(width_px), int(height_px))

    def scaled_to(self, width_px: int, height_px: int) -> Intrinsics:
        """The same camera delivering ``width_px × height_px`` frames (a resized stream)."""
        sx, sy = width_px / self.width_px, height_px / self.height_px
        return Intrinsics(self.fx_px * sx, self.fy_px * sy, self.cx_px * sx, self.cy_px * sy, width_px, height_px)


@dataclass(frozen=True)
class Pose:
    """The camera at exposure, in the field frame: position, height above ground, attitude
    (degrees; yaw from the field's +y axis, clockwise), and the mission time."""

    x_m: float
    y_m: float
    alt_m: float
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    yaw_deg: float = 0.0
    time_s: float = 0.0


def tilt_deg(pose: Pose) -> float:
    """The angle between the optical axis and the vertical."""
    r, p = math.radians(pose.roll_deg), math.radians(pose.pitch_deg)
    return math.degrees(math.acos(max(-1.0, min(1.0, math.cos(r) * math.cos(p)))))


def _body_to_ned(pose: Pose) -> np.ndarray:
    r, p, y = (math.radians(v) for v in (pose.roll_deg, pose.pitch_deg, pose.yaw_deg))
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


def pixels_to_ground_m(pose: Pose, k: Intrinsics, uv_px: np.ndarray) -> np.ndarray:
    """``(n, 2)`` pixel coordinates → ``(n, 2)`` field metres where their rays meet the ground.
    ``FrameError`` for a ray at or above the horizon."""
    uv = np.atleast_2d(np.asarray(uv_px, dtype=float))
    if not (math.isfinite(pose.alt_m) and pose.alt_m > 0):
        raise FrameError(f"cannot place a frame taken at alt_m={pose.alt_m!r}: it needs a height above ground > 0")
    right = (uv[:, 0] - k.cx_px) / k.fx_px
    down_img = (uv[:, 1] - k.cy_px) / k.fy_px
    body = np.stack([-down_img, right, np.ones(len(uv))], axis=1)  # forward, right, down
    ned = body @ _body_to_ned(pose).T
    if (ned[:, 2] <= 1e-6).any():
        raise FrameError(f"a corner of the frame looks at or above the horizon (tilt {tilt_deg(pose):.1f}°)")
    t = pose.alt_m / ned[:, 2]
    north, east = ned[:, 0] * t, ned[:, 1] * t
    return np.stack([pose.x_m + east, pose.y_m + north], axis=1)


def corner_pixels(k: Intrinsics) -> np.ndarray:
    """The image's corners, top-left, top-right, bottom-right, bottom-left (pixel edges)."""
    w, h = float(k.width_px), float(k.height_px)
    return np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]])


def polygon_area_m2(corners_m: np.ndarray) -> float:
    x, y = corners_m[:, 0], corners_m[:, 1]
    return float(abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) / 2.0)


class TiltedFrame(FrameError):
    """A frame taken with the vehicle tilted beyond ``camera.max_tilt_deg``."""


def georeferenced_footprint(pose: Pose, k: Intrinsics, *, max_tilt_deg: float) -> Footprint:
    """The frame's footprint: its corners on the ground, the centre where the image centre's ray
    meets it, ``side_m`` the side of the square of the same area. ``TiltedFrame`` beyond
    ``max_tilt_deg``."""
    tilt = tilt_deg(pose)
    if tilt > max_tilt_deg:
        raise TiltedFrame(
            f"the vehicle was tilted {tilt:.1f}° at exposure, beyond camera.max_tilt_deg {max_tilt_deg:g}°"
        )
    corners = pixels_to_ground_m(pose, k, corner_pixels(k))
    centre = pixels_to_ground_m(pose, k, np.array([[k.width_px / 2.0, k.height_px / 2.0]]))[0]
    side = math.sqrt(polygon_area_m2(corners))
    return Footprint(
        float(centre[0]),
        float(centre[1]),
        side,
        alt_m=float(pose.alt_m),
        corners_m=tuple((float(x), float(y)) for x, y in corners),
    )


def image_to_ground(corners_m: tuple[tuple[float, float], ...], width_px: int, height_px: int) -> np.ndarray:
    """The 3 × 3 homography from pixel ``(u, v, 1)`` to ground ``(x, y, 1)`` (field metres) that
    takes the image's corners to ``corners_m`` (top-left, top-right, bottom-right, bottom-left):
    exact for a flat ground under a pinhole camera."""
    src = corner_pixels(Intrinsics(1.0, 1.0, 0.0, 0.0, width_px, height_px))
    dst = np.asarray(corners_m, dtype=float)
    rows = []
    for (u, v), (x, y) in zip(src, dst):
        rows.append([u, v, 1.0, 0.0, 0.0, 0.0, -u * x, -v * x, -x])
        rows.append([0.0, 0.0, 0.0, u, v, 1.0, -u * y, -v * y, -y])
    _, _, vt = np.linalg.svd(np.asarray(rows))
    h = vt[-1].reshape(3, 3)
    return h / h[2, 2]


def apply_homography(h: np.ndarray, uv_px: np.ndarray) -> np.ndarray:
    uv = np.atleast_2d(np.asarray(uv_px, dtype=float))
    p = np.concatenate([uv, np.ones((len(uv), 1))], axis=1) @ h.T
    return p[:, :2] / p[:, 2:3]
