"""What a camera hands the agent: a frame and the patch of ground it shows."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


class FrameError(ValueError):
    """A camera frame that cannot be used (wrong shape, dtype, or empty)."""


@dataclass(frozen=True)
class Footprint:
    """The axis-aligned square of ground a nadir frame covers, in field metres.

    The camera looks straight down with its image top edge facing north (+y). ``alt_m`` is the
    altitude it was seen from (None where the camera does not say: taken as detection altitude).
    A georeferenced real frame also has ``corners_m``: where its image corners (top-left,
    top-right, bottom-right, bottom-left) lie on the ground; its square is the one of the same
    area about the image centre's ground point.
    """

    center_x_m: float
    center_y_m: float
    side_m: float
    alt_m: float | None = None
    corners_m: tuple[tuple[float, float], ...] | None = None

    def finds_weed(self, detect_alt_m: float | None) -> bool:
        """Whether a frame of this footprint can find weed: seen from at or below
        ``detect_alt_m`` (a footprint of unknown altitude, or no limit, counts as such)."""
        return self.alt_m is None or detect_alt_m is None or self.alt_m <= detect_alt_m + 1e-6

    @property
    def center_m(self) -> tuple[float, float]:
        return (self.center_x_m, self.center_y_m)

    @property
    def bounds_m(self) -> tuple[float, float, float, float]:
        """``(x_min, x_max, y_min, y_max)``."""
        h = self.side_m / 2.0
        return (
            self.center_x_m - h,
            self.center_x_m + h,
            self.center_y_m - h,
            self.center_y_m + h,
        )


@dataclass(frozen=True)
class Frame:
    """One image and where it was taken.

    ``image`` is ``H × W × 3`` uint8 RGB; row 0 is the north edge of the footprint, column 0 the
    west edge. ``time_s`` is the mission clock at capture. ``weed_mask`` (``H × W`` bool) is the
    segmentation of a real frame; None: the image holds label colours (weed is red).
    """

    image: np.ndarray
    footprint: Footprint
    time_s: float
    weed_mask: np.ndarray | None = None


class Camera(Protocol):
    """A downward-looking camera. ``capture`` returns the frame at the vehicle's present pose;
    ``ready`` returns once the camera can take one (a device opened, a first frame, a
    heartbeat), ``FrameError`` saying why not, at once for a camera that is always there;
    ``close`` lets go of the device, and is safe to call more than once."""

    async def capture(self) -> Frame: ...

    async def ready(self) -> None: ...

    def close(self) -> None: ...


def footprint_side_m(alt_m: float, fov_deg: float) -> float:
    """Side of the square ground footprint of a nadir camera: ``2·H·tan(FOV/2)``."""
    if alt_m <= 0:
        raise ValueError(f"expected alt_m > 0, got {alt_m}")
    if not 0.0 < fov_deg < 180.0:
        raise ValueError(f"expected fov_deg in (0, 180), got {fov_deg}")
    return 2.0 * alt_m * float(np.tan(np.radians(fov_deg) / 2.0))


def footprint_side_px(alt_m: float, fov_deg: float, gsd_m: float) -> float:
    """The paper's ``N = 2·H·tan(FOV/2) / GSD`` (≈ 399 px at 7 m, 33°, 1.04 cm/px)."""
    if gsd_m <= 0:
        raise ValueError(f"expected gsd_m > 0, got {gsd_m}")
    return footprint_side_m(alt_m, fov_deg) / gsd_m
