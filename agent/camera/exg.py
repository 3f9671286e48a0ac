"""Weeds in a real RGB frame: vegetation by Excess Green and Otsu, weeds as vegetation off the crop rows.

1. Vegetation: Excess Green on chromatic coordinates, ExG = 2g − r − b with r = R/(R+G+B) (and
   so on), thresholded by Otsu's method over the frame (Woebbecke et al. 1995; Meyer & Neto
   2008). Near-black pixels (R+G+B < 30) are soil in shadow, never vegetation.
2. Crop rows by frequency analysis at the known row spacing P (pixels): for a row normal at angle
   θ, the vegetation pixels' coordinate d = x·cos θ + y·sin θ is periodic in P along that normal,
   and the strength |mean(exp(−2πi·d/P))| is largest at the rows' angle. Its phase places the
   rows; the vegetation's profile folded onto one period gives the row band (half-maximum of the
   folded histogram, one bin of margin).
3. Weeds: vegetation outside the row band. A frame whose row band is less than ``min_row_cover``
   vegetation shows no rows (a headland, a field before the crop emerged; weed blobs scattered
   at random fit a "row" of about a tenth cover): all its vegetation is weed.

Weeds that grow inside the crop row cannot be told apart from the crop by colour and position
alone; they count as crop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agent.camera.frame import FrameError

_FOLD_BINS = 48
_MAX_SEARCH_PX = 10_000  # vegetation pixels the angle search looks at (an even subsample)


@dataclass(frozen=True)
class RowFit:
    """Crop rows found in a frame: the normal's angle (degrees, image x right, y down), the
    offset of a row centre along it and the half-width of the row band (pixels), and the
    strength of the periodicity in [0, 1] (1: all vegetation on infinitely thin rows)."""

    normal_deg: float
    centre_px: float
    half_width_px: float
    strength: float


def excess_green(image: np.ndarray) -> np.ndarray:
    """``H × W`` float ExG = 2g − r − b of an RGB uint8 image, in [−1, 2]; 0 where R+G+B is 0."""
    rgb = image.astype(np.float64)
    total = rgb.sum(axis=2)
    with np.errstate(invalid="ignore", divide="ignore"):
        chrom = np.where(total[..., None] > 0, rgb / total[..., None], 0.0)
    return 2.0 * chrom[..., 1] - chrom[..., 0] - chrom[..., 2]


def otsu_threshold(values: np.ndarray, *, bins: int = 256) -> float:
    """Otsu's threshold of ``values``: the split of their histogram with the largest
    between-class variance."""
    v = np.asarray(values, dtype=np.float64).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0 or v.min() == v.max():
        return float(v.max()) if v.size else 0.0
    hist, edges = np.histogram(v, bins=bins)
    centres = (edges[:-1] + edges[1:]) / 2.0
    w0 = np.cumsum(hist).astype(np.float64)
    w1 = w0[-1] - w0
    s0 = np.cumsum(hist * centres)
    m0 = s0 / np.maximum(w0, 1e-12)
    m1 = (s0[-1] - s0) / np.maximum(w1, 1e-12)
    between = w0 * w1 * (m0 - m1) ** 2
    return float(edges[int(np.argmax(between[:-1])) + 1])


def vegetation_mask(image: np.ndarray) -> np.ndarray:
    """``H × W`` bool: vegetation by ExG over its Otsu threshold (and never near-black pixels).

    A frame with no bimodal ExG (bare soil only) gets Otsu's split of noise; vegetation is
    therefore kept only where ExG is also clearly green (> 0.15: soil's ExG is near 0, green
    leaves' 0.3 to 0.7), and an opening drops specks of a pixel or two."""
    import cv2

    exg = excess_green(image)
    lit = image.astype(np.int32).sum(axis=2) >= 30
    t = otsu_threshold(exg[lit]) if lit.any() else 0.0
    veg = (lit & (exg > max(t, 0.15))).astype(np.uint8)
    # an opening by a 3 x 3 square: single green pixels of sensor noise on soil are not plants
    return cv2.morphologyEx(veg, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).astype(bool)


def _strength(ys: np.ndarray, xs: np.ndarray, normal_rad: np.ndarray, period_px: float) -> np.ndarray:
    """The complex fundamental at ``period_px`` of the points' coordinate along each normal."""
    out = np.empty(normal_rad.shape, dtype=np.complex128)
    for i in range(0, normal_rad.size, 16):  # a few MB at a time
        a = normal_rad[i : i + 16]
        d = np.cos(a)[:, None] * xs[None, :] + np.sin(a)[:, None] * ys[None, :]
        out[i : i + 16] = np.exp(-2j * np.pi * d / period_px).mean(axis=1)
    return out


def find_rows(veg: np.ndarray, row_spacing_px: float) -> RowFit | None:
    """The crop rows of a vegetation mask at ``row_spacing_px``; None with no vegetation."""
    if not (math.isfinite(row_spacing_px) and row_spacing_px >= 2.0):
        raise ValueError(f"expected a row spacing of at least 2 px, got {row_spacing_px}")
    ys, xs = np.nonzero(veg)
    if ys.size == 0:
        return None
    step = max(1, ys.size // _MAX_SEARCH_PX)
    sy, sx = ys[::step].astype(np.float64), xs[::step].astype(np.float64)
    coarse = np.radians(np.arange(0.0, 180.0, 2.0))
    z = _strength(sy, sx, coarse, row_spacing_px)
    best = float(coarse[int(np.argmax(np.abs(z)))])
    fine = best + np.radians(np.arange(-2.0, 2.0001, 0.1))
    z = _strength(sy, sx, fine, row_spacing_px)
    i = int(np.argmax(np.abs(z)))
    theta = float(fine[i]) % math.pi  # a normal and its opposite are one set of rows: phase taken at [0, π)
    zi = complex(_strength(sy, sx, np.array([theta]), row_spacing_px)[0])
    # the fundamental of the density along the normal peaks at d = −arg(z)·P/2π (mod P)
    centre = (-math.atan2(zi.imag, zi.real) * row_spacing_px / (2.0 * math.pi)) % row_spacing_px
    d = math.cos(theta) * xs + math.sin(theta) * ys
    u = (d - centre + row_spacing_px / 2.0) % row_spacing_px - row_spacing_px / 2.0
    hist, edges = np.histogram(u, bins=_FOLD_BINS, range=(-row_spacing_px / 2.0, row_spacing_px / 2.0))
    mid = _FOLD_BINS // 2
    level = hist.min() + 0.5 * (hist.max() - hist.min())
    lo = mid
    while lo > 0 and hist[lo - 1] >= level:
        lo -= 1
    hi = mid
    while hi < _FOLD_BINS - 1 and hist[hi + 1] >= level:
        hi += 1
    bin_px = row_spacing_px / _FOLD_BINS
    half_width = max(abs(edges[lo]), abs(edges[hi + 1])) + bin_px
    return RowFit(math.degrees(theta), centre, float(half_width), float(abs(zi)))


def row_distance_px(fit: RowFit, shape: tuple[int, int], row_spacing_px: float) -> np.ndarray:
    """``shape`` array: each pixel's distance (pixels) to the nearest row centre line of ``fit``."""
    yy, xx = np.mgrid[0 : shape[0], 0 : shape[1]]
    theta = math.radians(fit.normal_deg)
    d = math.cos(theta) * xx + math.sin(theta) * yy
    return np.abs((d - fit.centre_px + row_spacing_px / 2.0) % row_spacing_px - row_spacing_px / 2.0)


@dataclass(frozen=True)
class ExgSegmenter:
    """Weeds as vegetation off the crop rows (see the module's docstring). ``row_spacing_m``:
    the crop's row spacing; ``min_row_cover``: the least share of the row band that is
    vegetation for the frame to show rows."""

    row_spacing_m: float = 0.5
    min_row_cover: float = 0.25

    def __post_init__(self) -> None:
        if not (self.row_spacing_m > 0 and 0.0 <= self.min_row_cover <= 1.0):
            raise ValueError(f"expected row_spacing_m > 0 and min_row_cover in [0, 1], got {self}")

    def weed_mask(self, image: np.ndarray, gsd_m: float) -> np.ndarray:
        """``H × W`` bool weed mask of an RGB uint8 image of ground sample distance ``gsd_m``."""
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise FrameError(f"expected an H x W x 3 uint8 RGB image, got {image.shape} {image.dtype}")
        veg = vegetation_mask(image)
        period_px = self.row_spacing_m / gsd_m
        if period_px < 2.0 or period_px > max(image.shape[:2]):  # rows finer than pixels, or wider than the frame
            return veg
        fit = find_rows(veg, period_px)
        if fit is None:
            return veg
        off_row = row_distance_px(fit, veg.shape, period_px) > fit.half_width_px
        if off_row.all() or veg[~off_row].mean() < self.min_row_cover:
            return veg
        return veg & off_row
