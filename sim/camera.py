"""The simulated orthomosaic camera: a nadir view cut out of a field's label image.

It satisfies ``agent.camera.frame.Camera``. The footprint is the square of side
``2·alt·tan(FOV/2)`` centred under the vehicle, top edge north; the frame is that window of the
label image, coloured (weed red, crop green, background black) and resampled to the camera's
resolution. Parts of the footprint beyond the image are background.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from agent.camera.frame import Footprint, Frame, FrameError, footprint_side_m
from sim.field import Field

Pose = Callable[[], tuple[float, float, float, float]]  # () -> (x_m, y_m, alt_m, time_s)


class SimulatedCamera:
    """A camera over ``field`` that asks ``pose()`` for ``(x_m, y_m, alt_m, time_s)`` at capture.

    ``resolution_px`` None gives one frame pixel per label pixel: ``round(footprint side / gsd)``
    (399 px at 7 m, 33°, 1.04 cm/px).
    """

    def __init__(
        self,
        field: Field,
        pose: Pose,
        *,
        fov_deg: float = 33.0,
        resolution_px: int | None = None,
    ) -> None:
        if not callable(pose):
            raise TypeError(f"expected pose to be a callable () -> (x_m, y_m, alt_m, time_s), got {pose!r}")
        if not (math.isfinite(float(fov_deg)) and 0.0 < float(fov_deg) < 180.0):
            raise ValueError(f"expected fov_deg in (0, 180), got {fov_deg!r}")
        if resolution_px is not None and (
            isinstance(resolution_px, bool) or not isinstance(resolution_px, (int, np.integer)) or resolution_px < 1
        ):
            raise ValueError(f"expected resolution_px to be None or an integer >= 1, got {resolution_px!r}")
        self._field = field
        self._pose = pose
        self._fov_deg = float(fov_deg)
        self._resolution_px = None if resolution_px is None else int(resolution_px)

    @property
    def fov_deg(self) -> float:
        return self._fov_deg

    async def ready(self) -> None:
        """Always there."""

    def close(self) -> None:
        """Nothing to let go of."""

    def _side_m(self, alt_m: float) -> float:
        if not (math.isfinite(alt_m) and alt_m > 0.0):
            raise FrameError(f"cannot capture at alt_m={alt_m!r}: the camera needs alt_m > 0")
        return footprint_side_m(alt_m, self._fov_deg)

    def _px(self, side_m: float) -> int:
        if self._resolution_px is not None:
            return self._resolution_px
        return max(1, round(side_m / self._field.gsd_m))

    @property
    def footprint_side_m(self) -> float:
        """Footprint side at the vehicle's present altitude, metres."""
        return self._side_m(float(self._pose()[2]))

    @property
    def frame_px(self) -> int:
        """Frame side in pixels at the vehicle's present altitude (fixed if ``resolution_px`` set)."""
        return self._px(self.footprint_side_m)

    async def capture(self) -> Frame:
        """The frame at the present pose: ``frame_px × frame_px × 3`` uint8 RGB, row 0 north."""
        x_m, y_m, alt_m, time_s = (float(v) for v in self._pose())
        if not (math.isfinite(x_m) and math.isfinite(y_m)):
            raise FrameError(f"cannot capture at a non-finite position ({x_m}, {y_m})")
        side_m = self._side_m(alt_m)
        footprint = Footprint(center_x_m=x_m, center_y_m=y_m, side_m=side_m, alt_m=alt_m)
        image = self._field.rgb_crop(footprint, self._px(side_m))
        return Frame(image=image, footprint=footprint, time_s=time_s)
