"""RGB frames of a crop field drawn for the segmentation tests: soil, crop rows, weed blobs off them.

The weed blobs are discs placed between the rows so that none touches a row band; the true weed
fraction of a frame is the count of their pixels over the frame's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SOIL_RGB = (122, 92, 64)
CROP_RGB = (58, 128, 46)
WEED_RGB = (86, 150, 40)


@dataclass(frozen=True)
class Rendered:
    image: np.ndarray
    weed: np.ndarray  # H x W bool: the weed pixels drawn
    crop: np.ndarray  # H x W bool: the crop pixels drawn

    @property
    def weed_fraction(self) -> float:
        return float(self.weed.mean())


def render_rows(
    *,
    side_px: int = 320,
    gsd_m: float = 0.0125,
    row_spacing_m: float = 0.5,
    row_width_m: float = 0.14,
    row_angle_deg: float = 20.0,
    n_weeds: int = 12,
    weed_radius_m: tuple[float, float] = (0.05, 0.13),
    seed: int = 0,
    noise: float = 8.0,
) -> Rendered:
    """One frame: rows whose direction is ``row_angle_deg`` from the image x axis, plants along
    them with gaps, ``n_weeds`` discs off the rows (anywhere with ``row_width_m`` 0: no rows),
    colour noise of std ``noise``."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:side_px, 0:side_px].astype(np.float64)
    period = row_spacing_m / gsd_m
    a = math.radians(row_angle_deg + 90.0)  # the rows' normal
    d = np.cos(a) * xx + np.sin(a) * yy
    phase = rng.uniform(0, period)
    u = (d - phase + period / 2) % period - period / 2  # signed distance to the nearest row centre
    along = -np.sin(a) * xx + np.cos(a) * yy
    # plants: the row band, cut by short gaps along the row
    gaps = np.sin(2 * np.pi * along / (period * 0.9) + rng.uniform(0, 6)) > 0.85
    crop = (np.abs(u) <= row_width_m / gsd_m / 2) & ~gaps
    weed = np.zeros_like(crop)
    keep_out = row_width_m / gsd_m / 2 + 3.0  # pixels between a weed and a row band
    placed = 0
    for _ in range(2000):
        if placed == n_weeds:
            break
        r = rng.uniform(*weed_radius_m) / gsd_m
        cx, cy = rng.uniform(r, side_px - r, size=2)
        uc = (math.cos(a) * cx + math.sin(a) * cy - phase + period / 2) % period - period / 2
        if row_width_m > 0 and abs(uc) - r < keep_out:  # without rows, anywhere
            continue
        disc = (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r
        if (disc & weed).any():
            continue
        weed |= disc
        placed += 1
    image = np.empty((side_px, side_px, 3), dtype=np.float64)
    image[:] = SOIL_RGB
    image[crop] = CROP_RGB
    image[weed] = WEED_RGB
    image += rng.normal(0.0, noise, size=image.shape)
    image *= rng.uniform(0.9, 1.1, size=(side_px, side_px, 1))  # uneven light
    return Rendered(np.clip(image, 0, 255).astype(np.uint8), weed, crop)
