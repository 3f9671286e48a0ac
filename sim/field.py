"""A simulated field: a label image in the field frame and the ground truth read from it.

Field frame: metres, x east from the west image edge, y north from the south image edge. The
label array is stored south-up (``labels[0]`` is the south edge), so pixel ``(r, c)`` has centre
``((c + 0.5)·gsd, (r + 0.5)·gsd)``. A square window of side ``s`` centred at ``(x, y)`` covers the
``n = round(s / gsd)`` pixels nearest to it on each axis; ``truth_fraction``, ``footprint_slices``
and ``rgb_crop`` all use that same window, so what the camera sees is what the truth counts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import cv2
import numpy as np

from agent.camera.frame import Footprint
from agent.mapping.grid import Grid

BACKGROUND, CROP, WEED = 0, 1, 2
PALETTE_RGB = np.array([[0, 0, 0], [0, 255, 0], [255, 0, 0]], dtype=np.uint8)
MAX_CROP_PX = 64_000_000  # largest footprint window (pixels) rgb_crop will build


class FieldError(ValueError):
    """A field that cannot be built; the message names the file or parameter and what is allowed."""


def _gsd(gsd_m: float, where: str) -> float:
    try:
        g = float(gsd_m)
    except (TypeError, ValueError):
        raise FieldError(f"{where}: gsd_m must be a number > 0 (metres per pixel), got {gsd_m!r}") from None
    if not math.isfinite(g) or g <= 0.0:
        raise FieldError(f"{where}: gsd_m must be a finite number > 0 (metres per pixel), got {gsd_m!r}")
    return g


def _as_points(xy_m: np.ndarray) -> np.ndarray:
    xy = np.atleast_2d(np.asarray(xy_m, dtype=float))
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"expected points of shape (n, 2) in field metres, got shape {xy.shape}")
    return xy


def _closed_filled(labelled: np.ndarray, kernel_px: int) -> np.ndarray:
    """Morphological closing with a square kernel, then every outer contour filled. uint8 in, bool out."""
    k = max(1, kernel_px) | 1
    closed = cv2.morphologyEx(labelled, cv2.MORPH_CLOSE, np.ones((k, k), np.uint8))
    contours, _ = cv2.findContours(closed, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    filled = np.zeros_like(closed)
    cv2.drawContours(filled, contours, -1, 1, thickness=cv2.FILLED)
    return filled.astype(bool)


@dataclass(frozen=True, eq=False)
class Field:
    """A label image over the field and its mask; see the module docstring for the frame.

    ``labels`` (rows, cols) uint8: 0 background, 1 crop, 2 weed, row 0 = south.
    ``field_mask`` (rows, cols) bool: the labelled region, closed and filled (map coverage counts it).
    Both arrays are made read-only.
    """

    labels: np.ndarray
    field_mask: np.ndarray
    gsd_m: float
    name: str

    def __post_init__(self) -> None:
        labels, mask = self.labels, self.field_mask
        if not isinstance(labels, np.ndarray) or labels.ndim != 2 or labels.dtype != np.uint8:
            raise FieldError(
                f"field {self.name!r}: labels must be a 2-D uint8 array, got "
                f"{type(labels).__name__} {getattr(labels, 'shape', '')} {getattr(labels, 'dtype', '')}"
            )
        if labels.size == 0:
            raise FieldError(f"field {self.name!r}: labels is empty, shape {labels.shape}")
        if int(labels.max()) > WEED:
            raise FieldError(
                f"field {self.name!r}: labels must be 0 (background), 1 (crop) or 2 (weed), "
                f"found {int(labels.max())}"
            )
        if not isinstance(mask, np.ndarray) or mask.dtype != bool or mask.shape != labels.shape:
            raise FieldError(
                f"field {self.name!r}: field_mask must be a bool array of shape {labels.shape}, got "
                f"{getattr(mask, 'dtype', type(mask).__name__)} {getattr(mask, 'shape', '')}"
            )
        object.__setattr__(self, "gsd_m", _gsd(self.gsd_m, f"field {self.name!r}"))
        labels.setflags(write=False)
        mask.setflags(write=False)

    # ---------------------------------------------------------------- construction

    @classmethod
    def from_label_image(cls, path: str | Path, gsd_m: float, *, closing_m: float = 0.5) -> "Field":
        """Read a WeedMap-style RGB label PNG: weed red (255,0,0), crop green (0,255,0), rest black.

        The image's row 0 is north; it is flipped so ``labels[0]`` is south. A pixel is weed when
        R ≥ 128 > G, B and crop when G ≥ 128 > R, B. The field mask is the labelled region closed
        with a ``closing_m`` square kernel, outer contours filled. Raises ``FieldError`` for a
        missing or unreadable file, an image that is not 3-channel 8-bit, no labelled pixel, or
        ``gsd_m`` ≤ 0.
        """
        p = Path(path)
        gsd = _gsd(gsd_m, f"label image {p}")
        if not p.is_file():
            raise FieldError(f"label image {p}: no such file")
        bgr = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if bgr is None:
            raise FieldError(f"label image {p}: not a readable image (expected an RGB PNG)")
        if bgr.ndim != 3 or bgr.shape[2] != 3:
            channels = 1 if bgr.ndim == 2 else bgr.shape[2]
            raise FieldError(
                f"label image {p}: expected a 3-channel RGB image, got {channels} channel(s)"
            )
        if bgr.dtype != np.uint8:
            raise FieldError(f"label image {p}: expected 8-bit channels, got {bgr.dtype}")
        # BGR order: weed is high red (channel 2), crop high green (channel 1)
        weed = cv2.inRange(bgr, (0, 0, 128), (127, 127, 255))
        crop = cv2.inRange(bgr, (0, 128, 0), (127, 255, 127))
        del bgr
        labels = np.zeros(weed.shape, dtype=np.uint8)
        labels[crop > 0] = CROP
        labels[weed > 0] = WEED
        del weed, crop
        labels = np.ascontiguousarray(labels[::-1])
        labelled = (labels > 0).view(np.uint8)
        if not labelled.any():
            raise FieldError(
                f"label image {p}: no labelled pixels (expected weed (255,0,0) or crop (0,255,0))"
            )
        closing_px = round(_gsd(closing_m, f"label image {p} closing_m") / gsd)
        mask = _closed_filled(labelled, closing_px)
        return cls(labels=labels, field_mask=mask, gsd_m=gsd, name=p.stem)

    @classmethod
    def synthetic(
        cls,
        *,
        seed: int,
        size_m: tuple[float, float],
        gsd_m: float | None = None,
        n_patches: int = 12,
        patch_radius_m: float = 3.0,
        weed_density: float = 0.3,
        row_spacing_m: float = 0.5,
        row_width_m: float = 0.08,
        row_heading_deg: float = 0.0,
        plant_radius_m: float = 0.04,
    ) -> "Field":
        """A seeded synthetic field of ``size_m = (width_m, height_m)``; the whole image is field.

        Crop rows every ``row_spacing_m`` along compass heading ``row_heading_deg`` (0 = rows run
        north), ``row_width_m`` wide, made of plants of radius ~``plant_radius_m``; ``n_patches``
        weed patches of radius ~``patch_radius_m`` whose plants cover about ``weed_density`` of
        the patch; a few isolated weeds. ``gsd_m`` None ⇒ ``max(0.0104, max(size_m) / 4000)``.
        Raises ``FieldError`` for a parameter out of range.
        """
        from sim.synthetic import synthetic_layout

        layout = synthetic_layout(
            seed=seed, size_m=size_m, gsd_m=gsd_m, n_patches=n_patches,
            patch_radius_m=patch_radius_m, weed_density=weed_density,
            row_spacing_m=row_spacing_m, row_width_m=row_width_m,
            row_heading_deg=row_heading_deg, plant_radius_m=plant_radius_m,
        )  # fmt: skip
        w, h = size_m
        return cls(
            labels=layout.labels,
            field_mask=np.ones(layout.labels.shape, dtype=bool),
            gsd_m=layout.gsd_m,
            name=f"synthetic-seed{seed}-{float(w):g}x{float(h):g}m",
        )

    # ---------------------------------------------------------------- sizes

    @property
    def shape_px(self) -> tuple[int, int]:
        return (int(self.labels.shape[0]), int(self.labels.shape[1]))

    @property
    def width_m(self) -> float:
        return self.labels.shape[1] * self.gsd_m

    @property
    def height_m(self) -> float:
        return self.labels.shape[0] * self.gsd_m

    @cached_property
    def weed_mask(self) -> np.ndarray:
        """(rows, cols) bool, read-only: ``labels == 2``."""
        m = self.labels == WEED
        m.setflags(write=False)
        return m

    @cached_property
    def n_weed_px(self) -> int:
        return int(np.count_nonzero(self.weed_mask))

    @cached_property
    def field_area_m2(self) -> float:
        return float(np.count_nonzero(self.field_mask)) * self.gsd_m**2

    # ---------------------------------------------------------------- windows and truth

    def _window_px(
        self, x_m: np.ndarray, y_m: np.ndarray, side_m: float
    ) -> tuple[np.ndarray, np.ndarray, int]:
        """First row, first column (unclipped, may be negative) and side ``n`` of each window."""
        n = max(1, math.floor(side_m / self.gsd_m + 0.5))
        c0 = np.floor(np.asarray(x_m) / self.gsd_m - n / 2.0 + 0.5).astype(np.int64)
        r0 = np.floor(np.asarray(y_m) / self.gsd_m - n / 2.0 + 0.5).astype(np.int64)
        return r0, c0, n

    @cached_property
    def _weed_integral(self) -> np.ndarray:
        """(rows+1, cols+1) summed-area table of the weed mask, zero first row and column."""
        rows, cols = self.labels.shape
        depth = cv2.CV_32S if rows * cols < 2**31 else cv2.CV_64F
        table = cv2.integral(self.weed_mask.view(np.uint8), sdepth=depth)
        table.setflags(write=False)
        return table

    def truth_fraction(self, xy_m: np.ndarray, window_m: float) -> np.ndarray:
        """Fraction of weed pixels in the ``window_m`` square centred at each of ``(n, 2)`` points.

        Returns ``(n,)`` in [0, 1]. Pixels outside the image count as background: the denominator
        is always the full window. Vectorised over an integral image (built once, on first use).
        """
        xy = _as_points(xy_m)
        if not np.all(np.isfinite(xy)):
            raise ValueError("expected finite points in field metres, got NaN or inf")
        w = float(window_m)
        if not math.isfinite(w) or w <= 0.0:
            raise ValueError(f"expected window_m > 0, got {window_m!r}")
        r0, c0, n = self._window_px(xy[:, 0], xy[:, 1], w)
        rows, cols = self.labels.shape
        ra, rb = np.clip(r0, 0, rows), np.clip(r0 + n, 0, rows)
        ca, cb = np.clip(c0, 0, cols), np.clip(c0 + n, 0, cols)
        s = self._weed_integral
        count = (
            s[rb, cb].astype(np.int64) - s[ra, cb] - s[rb, ca] + s[ra, ca]
        )
        return count / float(n * n)

    def footprint_slices(self, footprint: Footprint) -> tuple[slice, slice]:
        """``(rows, cols)`` slices of ``labels`` inside the footprint, clipped to the image."""
        r0, c0, n = self._window_px(footprint.center_x_m, footprint.center_y_m, footprint.side_m)
        rows, cols = self.labels.shape
        ra, rb = (int(np.clip(v, 0, rows)) for v in (r0, r0 + n))
        ca, cb = (int(np.clip(v, 0, cols)) for v in (c0, c0 + n))
        return slice(ra, rb), slice(ca, cb)

    def contains(self, xy_m: np.ndarray) -> np.ndarray:
        """``(n,)`` bool: the point lies inside the image and on the field mask."""
        xy = _as_points(xy_m)
        rows, cols = self.labels.shape
        with np.errstate(invalid="ignore"):
            c = np.floor(xy[:, 0] / self.gsd_m)
            r = np.floor(xy[:, 1] / self.gsd_m)
            inside = (c >= 0) & (c < cols) & (r >= 0) & (r < rows)  # False for NaN
        out = np.zeros(xy.shape[0], dtype=bool)
        out[inside] = self.field_mask[r[inside].astype(np.int64), c[inside].astype(np.int64)]
        return out

    def random_points(self, n: int, seed: int) -> np.ndarray:
        """``(n, 2)`` points drawn uniformly over the field mask (seeded, deterministic)."""
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise ValueError(f"expected n to be an integer >= 0, got {n!r}")
        if not self.field_mask.any():
            raise ValueError(f"field {self.name!r}: the field mask is empty, no point to draw")
        rng = np.random.default_rng(seed)
        rows_any = np.flatnonzero(self.field_mask.any(axis=1))
        cols_any = np.flatnonzero(self.field_mask.any(axis=0))
        lo = np.array([cols_any[0], rows_any[0]], float) * self.gsd_m
        hi = np.array([cols_any[-1] + 1, rows_any[-1] + 1], float) * self.gsd_m
        box_px = (cols_any[-1] + 1 - cols_any[0]) * (rows_any[-1] + 1 - rows_any[0])
        accept = np.count_nonzero(self.field_mask) / box_px
        if accept < 0.01:  # a sparse mask: draw its pixels directly, then a point inside each
            r, c = np.nonzero(self.field_mask)
            pick = rng.integers(0, r.size, size=n)
            jitter = rng.random((n, 2))
            return np.stack([c[pick] + jitter[:, 0], r[pick] + jitter[:, 1]], axis=1) * self.gsd_m
        found: list[np.ndarray] = []
        need = n
        while need > 0:  # rejection sampling inside the mask's bounding box
            batch = rng.uniform(lo, hi, size=(int(need / accept * 1.2) + 16, 2))
            batch = batch[self.contains(batch)][:need]
            found.append(batch)
            need -= batch.shape[0]
        return np.concatenate(found) if found else np.zeros((0, 2))

    def mask_on_grid(self, grid: Grid) -> np.ndarray:
        """``grid.shape`` bool: the cell centre lies inside the field mask."""
        return self.contains(grid.centers_m()).reshape(grid.shape)

    def truth_on_grid(self, grid: Grid, window_m: float) -> np.ndarray:
        """``grid.shape`` float: ``truth_fraction`` at every cell centre."""
        return self.truth_fraction(grid.centers_m(), window_m).reshape(grid.shape)

    # ---------------------------------------------------------------- camera

    def rgb_crop(self, footprint: Footprint, out_px: int) -> np.ndarray:
        """``out_px × out_px × 3`` uint8 RGB view of the footprint, row 0 = north, column 0 = west.

        Parts outside the image are background (black). The label window is resampled with
        nearest-neighbour (labels never blend) and then coloured: weed red, crop green.
        """
        if isinstance(out_px, bool) or not isinstance(out_px, (int, np.integer)) or out_px < 1:
            raise ValueError(f"expected out_px to be an integer >= 1, got {out_px!r}")
        if not (math.isfinite(footprint.side_m) and footprint.side_m > 0):
            raise ValueError(f"expected a footprint side_m > 0, got {footprint.side_m!r}")
        if not (math.isfinite(footprint.center_x_m) and math.isfinite(footprint.center_y_m)):
            raise ValueError(f"expected a finite footprint centre, got {footprint.center_m}")
        r0, c0, n = self._window_px(footprint.center_x_m, footprint.center_y_m, footprint.side_m)
        if n * n > MAX_CROP_PX:
            raise ValueError(
                f"footprint of {footprint.side_m} m is {n} px a side at gsd {self.gsd_m} m, "
                f"more than the {MAX_CROP_PX} px window allowed"
            )
        r0, c0 = int(r0), int(c0)
        rows, cols = self.labels.shape
        patch = np.zeros((n, n), dtype=np.uint8)
        ra, rb = max(r0, 0), min(r0 + n, rows)
        ca, cb = max(c0, 0), min(c0 + n, cols)
        if ra < rb and ca < cb:
            patch[ra - r0 : rb - r0, ca - c0 : cb - c0] = self.labels[ra:rb, ca:cb]
        patch = np.ascontiguousarray(patch[::-1])  # south-up labels -> north-up image
        if n != out_px:
            patch = cv2.resize(patch, (out_px, out_px), interpolation=cv2.INTER_NEAREST_EXACT)
        return PALETTE_RGB[patch]
