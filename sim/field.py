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
from scipy.ndimage import map_coordinates

from agent.camera.frame import Footprint
from agent.mapping.grid import Grid

BACKGROUND, CROP, WEED = 0, 1, 2
PALETTE_RGB = np.array([[0, 0, 0], [0, 255, 0], [255, 0, 0]], dtype=np.uint8)
MAX_CROP_PX = 64_000_000  # largest footprint window (pixels) rgb_crop will build
ROW_SPECTRUM_SIDE_PX = 1024  # the label image is pooled to about this side to find its rows
ROW_PROMINENCE = 100.0  # rows: the spectrum's peak over the median power at its frequency
MASK_HULL_WARNING = 0.5  # warn when the field mask covers less than this of the labels' hull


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


def row_spacing_px(labelled: np.ndarray) -> float | None:
    """Centre-to-centre spacing of the crop rows of a label image, pixels; None without rows.

    ``labelled`` (rows, cols) uint8, 1 where labelled. The labels' bounding box is pooled to
    about ``ROW_SPECTRUM_SIDE_PX`` a side and Hann-windowed. Rows, whatever their heading, make
    a sharp peak in its power spectrum: they count when the strongest frequency (a period of at
    least 3 px that fits 3 times in the box) holds more than ``ROW_PROMINENCE`` times the median
    power of the frequencies as fine as it (patches and scattered plants stay under 30, WeedMap
    000's rows are at 12,000). That peak may be a harmonic (thin rows make a comb of equally
    strong ones), but it points across the rows, and along that direction the autocorrelation
    has a ridge at every multiple of the spacing: the first one is the spacing. Rows that
    pooling blurs or hides (under 12 pooled pixels apart, or none found) are looked for again
    on a full-resolution window of that side around the labels' centroid.
    """
    rows_any = np.flatnonzero(labelled.any(axis=1))
    cols_any = np.flatnonzero(labelled.any(axis=0))
    if rows_any.size == 0:
        return None
    box = labelled[rows_any[0] : rows_any[-1] + 1, cols_any[0] : cols_any[-1] + 1]
    h, w = box.shape
    if min(h, w) < 16:
        return None
    spacing = _spectral_spacing_px(box)
    scale = max(h, w) / ROW_SPECTRUM_SIDE_PX
    if scale > 1.0 and (spacing is None or spacing < 12.0 * scale):
        m = cv2.moments(box, binaryImage=True)
        half = ROW_SPECTRUM_SIDE_PX // 2
        r = int(np.clip(m["m01"] / m["m00"] - half, 0, max(0, h - 2 * half)))
        c = int(np.clip(m["m10"] / m["m00"] - half, 0, max(0, w - 2 * half)))
        window = box[r : r + 2 * half, c : c + 2 * half]
        if window.any() and min(window.shape) >= 16:
            spacing = _spectral_spacing_px(window) or spacing
    return spacing


def _spectral_spacing_px(box: np.ndarray) -> float | None:
    """``row_spacing_px`` on one image (uint8, 1 labelled), pooled to ``ROW_SPECTRUM_SIDE_PX``."""
    h, w = box.shape
    scale = max(1.0, max(h, w) / ROW_SPECTRUM_SIDE_PX)
    pooled: np.ndarray = box * np.uint8(255)  # pooled in 8 bits: a float copy of a large image is slow
    if scale > 1.0:
        size = (max(1, round(w / scale)), max(1, round(h / scale)))
        pooled = cv2.resize(pooled, size, interpolation=cv2.INTER_AREA)
    img = pooled.astype(np.float32)
    sy, sx = h / img.shape[0], w / img.shape[1]  # original pixels per pooled pixel
    img = (img - img.mean()) * np.outer(np.hanning(img.shape[0]), np.hanning(img.shape[1]))
    power = np.abs(np.fft.rfft2(img)) ** 2
    fy = np.fft.fftfreq(img.shape[0])[:, None] / sy  # cycles per original pixel
    fx = np.fft.rfftfreq(img.shape[1])[None, :] / sx
    freq = np.hypot(fx, fy)
    with np.errstate(divide="ignore"):
        period = 1.0 / freq
    allowed = (period >= max(3.0, 2.5 * scale)) & (period <= min(h, w) / 3.0)
    if not allowed.any():
        return None
    iy, ix = np.unravel_index(np.argmax(np.where(allowed, power, 0.0)), power.shape)
    ring = allowed & (np.abs(freq - freq[iy, ix]) <= 1.5 / (max(img.shape) * max(sx, sy)))
    if not ring.any() or not power[iy, ix] > ROW_PROMINENCE * float(np.median(power[ring])):  # none: no rows
        return None
    # the autocorrelation along the peak's direction, in quarter pooled pixels
    acf = np.fft.fftshift(np.fft.irfft2(power, s=img.shape))
    ky = iy if iy <= img.shape[0] // 2 else iy - img.shape[0]  # signed row frequency
    u = np.array([ky / img.shape[0], ix / img.shape[1]])
    u /= np.hypot(*u)
    t = np.arange(0.0, min(img.shape) / 2.0, 0.25)
    centre = np.array([img.shape[0] // 2, img.shape[1] // 2], float)
    profile = map_coordinates(acf, centre[:, None] + u[:, None] * t[None, :], order=1, mode="nearest")
    profile = profile / profile[0]
    lag_px = t * float(np.hypot(u[0] * sy, u[1] * sx))  # original pixels
    low = int(np.argmax(np.diff(profile) > 0))  # the first minimum after the central peak
    end = int(np.searchsorted(lag_px, min(h, w) / 3.0))
    if low == 0 or end <= low + 1:
        return None
    top = low + int(np.argmax(profile[low:end]))
    depth = profile[top] - profile[low]
    if depth < 0.1 * (1.0 - profile[low]):
        return None
    # the first ridge: the first local maximum at least half as high as the highest one
    p = profile
    peaks = np.flatnonzero((p[1:-1] >= p[:-2]) & (p[1:-1] >= p[2:])) + 1
    peaks = peaks[(peaks > low) & (peaks <= top) & (p[peaks] - p[low] >= 0.5 * depth)]
    k = int(peaks[0]) if peaks.size else top
    a, b, c = p[k - 1], p[k], p[min(k + 1, p.size - 1)]
    shift = 0.5 * (a - c) / (a - 2.0 * b + c) if a - 2.0 * b + c < 0 else 0.0  # the parabola's top
    spacing = float(np.interp(k + shift, np.arange(t.size), lag_px))
    return spacing if spacing >= 3.0 else None


def component_gap_px(labelled: np.ndarray) -> float | None:
    """Median, over the labelled regions (8-connected), of the distance from each to the
    nearest other one, pixels (centre to centre); None with fewer than two regions.

    Every pixel takes the region nearest to it (a distance transform); two neighbouring pixels
    of different regions ``a``, ``b`` at distances ``da``, ``db`` put them ``da + db + 1`` apart.
    """
    n, comp = cv2.connectedComponents(labelled, connectivity=8)
    if n <= 2:
        return None
    dist, near = cv2.distanceTransformWithLabels(
        (labelled == 0).view(np.uint8), cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL
    )
    r, c = np.nonzero(labelled)  # the labelled pixels, numbered 1.. in raster order
    owner = np.concatenate([[0], comp[r, c]]).astype(np.int32)[near]
    del near, comp, r, c
    best = np.full(n, np.inf)
    for a, b, da, db in (
        (owner[:, :-1], owner[:, 1:], dist[:, :-1], dist[:, 1:]),
        (owner[:-1, :], owner[1:, :], dist[:-1, :], dist[1:, :]),
    ):
        edge = a != b
        gap = da[edge] + db[edge] + 1.0
        np.minimum.at(best, a[edge], gap)
        np.minimum.at(best, b[edge], gap)
    best = best[1:][np.isfinite(best[1:])]
    return float(np.median(best)) if best.size else None


def auto_closing_px(labelled: np.ndarray) -> tuple[int, str]:
    """The closing kernel a label image's own spacing asks for, pixels, and where it came from.

    One row spacing (``row_spacing_px``): the gap between two rows is narrower than that at
    any heading. Without rows, the typical gap between labelled regions
    (``component_gap_px``). A single region needs no closing (1 px). Odd, at least 1.
    """
    spacing = row_spacing_px(labelled)
    if spacing is not None:
        return max(1, round(spacing)) | 1, f"one row spacing, {spacing:.1f} px"
    gap = component_gap_px(labelled)
    if gap is not None:
        return max(1, round(gap)) | 1, f"the median gap between labelled regions, {gap:.1f} px"
    return 1, "a single labelled region"


def _hull_px(labelled: np.ndarray) -> int:
    """Pixels inside the convex hull of the labelled pixels."""
    contours, _ = cv2.findContours(labelled, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    hull = cv2.convexHull(np.concatenate(contours))
    return int(np.count_nonzero(cv2.fillConvexPoly(np.zeros_like(labelled), hull, 1)))


@dataclass(frozen=True, eq=False)
class Field:
    """A label image over the field and its mask; see the module docstring for the frame.

    ``labels`` (rows, cols) uint8: 0 background, 1 crop, 2 weed, row 0 = south.
    ``field_mask`` (rows, cols) bool: the labelled region, closed and filled (map coverage counts it).
    Both arrays are made read-only. ``warnings``: what a user should know about the field (a
    field mask much smaller than its labels' extent), one sentence each.
    """

    labels: np.ndarray
    field_mask: np.ndarray
    gsd_m: float
    name: str
    warnings: tuple[str, ...] = ()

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
                f"field {self.name!r}: labels must be 0 (background), 1 (crop) or 2 (weed), found {int(labels.max())}"
            )
        if not isinstance(mask, np.ndarray) or mask.dtype != bool or mask.shape != labels.shape:
            raise FieldError(
                f"field {self.name!r}: field_mask must be a bool array of shape {labels.shape}, got "
                f"{getattr(mask, 'dtype', type(mask).__name__)} {getattr(mask, 'shape', '')}"
            )
        object.__setattr__(self, "gsd_m", _gsd(self.gsd_m, f"field {self.name!r}"))
        object.__setattr__(self, "warnings", tuple(str(w) for w in self.warnings))
        labels.setflags(write=False)
        mask.setflags(write=False)

    # ---------------------------------------------------------------- construction

    @classmethod
    def from_label_image(cls, path: str | Path, gsd_m: float, *, closing_m: float | None = None) -> Field:
        """Read a WeedMap-style RGB label PNG: weed red (255,0,0), crop green (0,255,0), rest black.

        The image's row 0 is north; it is flipped so ``labels[0]`` is south. A pixel is weed when
        R ≥ 128 > G, B and crop when G ≥ 128 > R, B. The field mask is the labelled region closed
        with a square kernel, outer contours filled. The kernel is ``closing_m`` metres, or, with
        ``closing_m`` None, measured on the image in pixels (``auto_closing_px``: one row
        spacing), so it is the same whatever ``gsd_m`` says. A mask covering less than half of
        the labelled pixels' convex hull (rows the closing did not bridge) puts a warning in
        ``warnings``. Raises ``FieldError`` for a missing or unreadable file, an image that is not
        3-channel 8-bit, no labelled pixel, ``gsd_m`` ≤ 0 or ``closing_m`` ≤ 0.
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
            raise FieldError(f"label image {p}: expected a 3-channel RGB image, got {channels} channel(s)")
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
            raise FieldError(f"label image {p}: no labelled pixels (expected weed (255,0,0) or crop (0,255,0))")
        if closing_m is None:
            closing_px, how = auto_closing_px(labelled)
        else:
            try:
                c = float(closing_m)
            except (TypeError, ValueError):
                c = float("nan")
            if not math.isfinite(c) or c <= 0.0:
                raise FieldError(f"label image {p}: closing_m must be a finite number > 0 (metres), got {closing_m!r}")
            closing_px = min(round(c / gsd), 2 * max(labels.shape) + 1)
            how = f"closing_m {c:g} m"
        mask = _closed_filled(labelled, closing_px)
        hull_px = _hull_px(labelled)
        mask_px = int(np.count_nonzero(mask))
        warnings: list[str] = []
        if mask_px < MASK_HULL_WARNING * hull_px:
            k = max(1, closing_px) | 1
            warnings.append(
                f"label image {p.name}: the field mask covers {100.0 * mask_px / hull_px:.0f} % of "
                f"the labelled region's convex hull; its closing ({k} px = {k * gsd:.3g} m, "
                f"from {how}) may not bridge the gaps between the crop rows: set field.closing_m "
                "to about the row spacing in metres"
            )
        return cls(labels=labels, field_mask=mask, gsd_m=gsd, name=p.stem, warnings=tuple(warnings))

    @classmethod
    def synthetic(
        cls,
        *,
        seed: int,
        size_m: tuple[float, float],
        gsd_m: float | None = None,
        n_patches: int | None = None,
        patch_radius_m: float | None = None,
        weed_density: float | None = None,
        row_spacing_m: float = 0.5,
        row_width_m: float = 0.08,
        row_heading_deg: float = 0.0,
        plant_radius_m: float = 0.04,
        regime: str | None = None,
        dominant_radius_m: float | None = None,
        isolated_weeds_per_m2: float | None = None,
    ) -> Field:
        """A seeded synthetic field of ``size_m = (width_m, height_m)``; the whole image is field.

        Crop rows every ``row_spacing_m`` along compass heading ``row_heading_deg`` (0 = rows run
        north), ``row_width_m`` wide, made of plants of radius ~``plant_radius_m``; ``n_patches``
        weed patches of radius ~``patch_radius_m`` whose plants cover about ``weed_density`` of
        the patch; a few isolated weeds. ``gsd_m`` None ⇒ ``max(0.0104, max(size_m) / 4000)``.

        ``regime`` (``patchy``, ``dispersed``, ``one_dominant``, ``sparse``, ``uniform``) picks
        the weed settings of that layout, scaled to the field (table in ``sim.synthetic``); the
        weed keywords given here (not None) replace the regime's. Without a regime, None means
        the generator's defaults: 12 patches of 3 m at density 0.3, no dominant patch, 0.005
        isolated weeds per m². Raises ``FieldError`` for a parameter out of range.
        """
        from sim.synthetic import regime_settings, synthetic_layout

        weeds = regime_settings(
            regime, size_m, n_patches=n_patches, patch_radius_m=patch_radius_m,
            weed_density=weed_density, plant_radius_m=plant_radius_m,
        )  # fmt: skip
        if dominant_radius_m is not None:
            weeds["dominant_radius_m"] = dominant_radius_m
        if isolated_weeds_per_m2 is not None:
            weeds["isolated_weeds_per_m2"] = isolated_weeds_per_m2
        layout = synthetic_layout(
            seed=seed, size_m=size_m, gsd_m=gsd_m,
            row_spacing_m=row_spacing_m, row_width_m=row_width_m,
            row_heading_deg=row_heading_deg, plant_radius_m=plant_radius_m,
            **weeds,  # type: ignore[arg-type]
        )  # fmt: skip
        w, h = size_m
        kind = f"synthetic-{regime}" if regime is not None else "synthetic"
        return cls(
            labels=layout.labels,
            field_mask=np.ones(layout.labels.shape, dtype=bool),
            gsd_m=layout.gsd_m,
            name=f"{kind}-seed{seed}-{float(w):g}x{float(h):g}m",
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
        self, x_m: np.ndarray | float, y_m: np.ndarray | float, side_m: float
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
        count = s[rb, cb].astype(np.int64) - s[ra, cb] - s[rb, ca] + s[ra, ca]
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

    def ground_on_grid(self, grid: Grid) -> np.ndarray:
        """``grid.shape`` bool: the cell holds the centre of at least one field-mask pixel."""
        rows, cols = self.field_mask.shape
        ox, oy = grid.origin_m
        col_cell = np.floor(((np.arange(cols) + 0.5) * self.gsd_m - ox) / grid.cell_m).astype(np.int64)
        row_cell = np.floor(((np.arange(rows) + 0.5) * self.gsd_m - oy) / grid.cell_m).astype(np.int64)
        out = np.zeros(grid.shape, dtype=bool)
        keep_c = (col_cell >= 0) & (col_cell < grid.nx)
        keep_r = (row_cell >= 0) & (row_cell < grid.ny)
        mask = self.field_mask[np.ix_(keep_r, keep_c)]
        col_cell, row_cell = col_cell[keep_c], row_cell[keep_r]
        if mask.size == 0:
            return out
        c_starts = np.flatnonzero(np.r_[True, col_cell[1:] != col_cell[:-1]])
        r_starts = np.flatnonzero(np.r_[True, row_cell[1:] != row_cell[:-1]])
        per_col = np.logical_or.reduceat(mask, c_starts, axis=1)  # (rows, column groups)
        blocks = np.logical_or.reduceat(per_col, r_starts, axis=0)  # (row groups, column groups)
        out[np.ix_(row_cell[r_starts], col_cell[c_starts])] = blocks
        return out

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
        row0, col0 = int(r0), int(c0)
        rows, cols = self.labels.shape
        window = np.zeros((n, n), dtype=np.uint8)
        ra, rb = max(row0, 0), min(row0 + n, rows)
        ca, cb = max(col0, 0), min(col0 + n, cols)
        if ra < rb and ca < cb:
            window[ra - row0 : rb - row0, ca - col0 : cb - col0] = self.labels[ra:rb, ca:cb]
        patch: np.ndarray = np.ascontiguousarray(window[::-1])  # south-up labels -> north-up image
        if n != out_px:
            patch = cv2.resize(patch, (out_px, out_px), interpolation=cv2.INTER_NEAREST_EXACT)
        return np.take(PALETTE_RGB, patch, axis=0)  # PALETTE_RGB[patch], in a quarter of the time
