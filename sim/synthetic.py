"""The built-in synthetic field: crop rows made of plants plus clustered weed patches.

Everything is drawn into a ``uint8`` label image in the field frame (row 0 = south edge,
column 0 = west edge; 0 background, 1 crop, 2 weed) from one seeded ``numpy`` generator, so a
seed always gives the same field. Plants are discs stamped with vectorised ``numpy`` writes
rather than one ``cv2.circle`` call each: a 300 m field has about two million crop plants, and
a Python loop over them would take seconds.

Field regimes (``regime_settings``): named layouts for experiment sweeps. A regime is a set of
generator settings that scales with the field, so that a 0.15 ha field and a 4 ha one show the
same layout. With ``s = sqrt(width_m · height_m / 2400 m²)``, the field's linear size against
the default 60 × 40 m field, patch counts grow as ``s`` (rounded, at least 1) and patch radii
as ``sqrt(s)``, so the weed cover (a fraction of the field) is the same at any size; the one
dominant patch's radius grows as ``s``, so it keeps its share of the field:

==============  =============  ===================  ============  ==================  ====================
regime          n_patches      patch_radius_m       weed_density  dominant_radius_m   isolated weeds / m²
==============  =============  ===================  ============  ==================  ====================
patchy          12 · s         3.0 · √s             0.3           –                   0.005
dispersed       80 · s         0.6 · √s             0.5           –                   0.005
one_dominant    4 · s (small)  1.0 · √s (small)     0.4           6.0 · s             0.005
sparse          4 · s          0.5 · √s             0.15          –                   0.02
uniform         0              3.0 · √s (unused)    0.02          –                   weed_density / plant
==============  =============  ===================  ============  ==================  ====================

* ``patchy``: a moderate number of medium patches; on the 60 × 40 m field it is exactly the
  generator's defaults (12 patches of 3 m, density 0.3): about 5 % of the pixels are weed.
* ``dispersed``: many small dense patches spread over the whole field (about 2 % weed).
* ``one_dominant``: one large patch, kept inside the field where the field is wide enough,
  with most of the weed (80–90 % of it), plus a few small patches (about 2 % weed).
* ``sparse``: a few tiny patches and isolated weeds: well under 1 % of the field is weed (about
  0.05 %).
* ``uniform``: no patches; isolated weeds at a uniform rate over the whole field, their plants
  covering about ``weed_density`` (2 %) of the ground, so every footprint sees the same fraction.

``n_patches``, ``patch_radius_m`` and ``weed_density`` given beside a regime replace its values
(for ``uniform``, ``weed_density`` sets the isolated weeds' rate; for ``one_dominant``,
``n_patches`` and ``patch_radius_m`` are the small patches').
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.field import FieldError

BACKGROUND, CROP, WEED = 0, 1, 2

MAX_PIXELS = 64_000_000  # label image size above which the caller must pass a coarser gsd_m
PATCH_RADIUS_SPREAD = 0.35  # sigma of log(patch radius / patch_radius_m)
PLANT_RADIUS_SPREAD = 0.25  # sigma of log(plant radius / plant_radius_m)
PLANT_SPACING_FACTOR = 2.5  # crop plants along a row, centre to centre, in plant radii
CROP_DROPOUT = 0.08  # fraction of crop plants missing from the rows
ISOLATED_WEEDS_PER_M2 = 0.005  # stray weeds outside the patches (a 30 m field gets a few)
PLANTS_PER_CHUNK = 1_000_000  # crop plants generated at once (bounds peak memory)
REFERENCE_AREA_M2 = 60.0 * 40.0  # the default field: regimes are stated for it and scaled

REGIMES = ("patchy", "dispersed", "one_dominant", "sparse", "uniform")
# per regime at s = 1 (the 60 x 40 m field): n_patches, patch_radius_m, weed_density,
# dominant_radius_m, isolated weeds per m^2 (None: weed_density of the ground, see uniform)
_REGIME_BASE: dict[str, tuple[int, float, float, float, float | None]] = {
    "patchy": (12, 3.0, 0.3, 0.0, ISOLATED_WEEDS_PER_M2),
    "dispersed": (80, 0.6, 0.5, 0.0, ISOLATED_WEEDS_PER_M2),
    "one_dominant": (4, 1.0, 0.4, 6.0, ISOLATED_WEEDS_PER_M2),
    "sparse": (4, 0.5, 0.15, 0.0, 0.02),
    "uniform": (0, 3.0, 0.02, 0.0, None),
}
GENERATOR_DEFAULTS = {
    "n_patches": 12,
    "patch_radius_m": 3.0,
    "weed_density": 0.3,
    "dominant_radius_m": 0.0,
    "isolated_weeds_per_m2": ISOLATED_WEEDS_PER_M2,
}


@dataclass(frozen=True)
class SyntheticLayout:
    """A generated field: ``labels`` (rows, cols) uint8 and where its weed patches are.

    ``patch_centres_m`` is ``(n_patches, 2)`` field metres, ``patch_radii_m`` ``(n_patches,)``.
    """

    labels: np.ndarray
    gsd_m: float
    patch_centres_m: np.ndarray
    patch_radii_m: np.ndarray


def default_gsd_m(size_m: tuple[float, float]) -> float:
    """The WeedMap GSD (1.04 cm/px), coarsened so the longer side stays about 4000 px."""
    return max(0.0104, max(size_m) / 4000.0)


def _positive(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v) or v <= 0.0:
        raise FieldError(f"synthetic field: {name} must be a finite number > 0, got {value!r}")
    return v


def _size(size_m: tuple[float, float]) -> tuple[float, float]:
    try:
        width_m, height_m = (float(s) for s in size_m)
    except (TypeError, ValueError):
        raise FieldError(f"synthetic field: size_m must be two numbers (width_m, height_m), got {size_m!r}") from None
    _positive("size_m width", width_m)
    _positive("size_m height", height_m)
    return width_m, height_m


def mean_plant_area_m2(plant_radius_m: float = 0.04) -> float:
    """Mean area of one plant disc: radii are log-normal around ``plant_radius_m``."""
    return math.pi * plant_radius_m**2 * math.exp(2.0 * PLANT_RADIUS_SPREAD**2)


def regime_settings(
    regime: str | None,
    size_m: tuple[float, float],
    *,
    n_patches: int | None = None,
    patch_radius_m: float | None = None,
    weed_density: float | None = None,
    plant_radius_m: float = 0.04,
) -> dict[str, float | int]:
    """``synthetic_layout`` keywords of ``regime`` on a ``size_m`` field (see the module docstring).

    Returns ``n_patches``, ``patch_radius_m``, ``weed_density``, ``dominant_radius_m`` and
    ``isolated_weeds_per_m2``; the keywords given (not None) replace the regime's values.
    ``regime`` None: the generator's defaults (today's field). Raises ``FieldError`` for an
    unknown regime or a bad ``size_m``.
    """
    offered = {"n_patches": n_patches, "patch_radius_m": patch_radius_m, "weed_density": weed_density}
    given: dict[str, float | int] = {k: v for k, v in offered.items() if v is not None}
    if regime is None:
        return GENERATOR_DEFAULTS | given
    if regime not in _REGIME_BASE:
        raise FieldError(f"synthetic field: regime must be one of {', '.join(REGIMES)} (or None), got {regime!r}")
    width_m, height_m = _size(size_m)
    s = math.sqrt(width_m * height_m / REFERENCE_AREA_M2)
    n0, r0, density, dominant0, isolated = _REGIME_BASE[regime]
    out: dict[str, float | int] = {
        "n_patches": max(1, round(n0 * s)) if n0 > 0 else 0,
        "patch_radius_m": r0 * math.sqrt(s),
        "weed_density": density,
        "dominant_radius_m": dominant0 * s,
    } | given
    if isolated is None:  # uniform: the weed covers weed_density of the ground everywhere
        isolated = float(out["weed_density"]) / mean_plant_area_m2(plant_radius_m)
    out["isolated_weeds_per_m2"] = isolated
    return out


def _validate(
    size_m: tuple[float, float],
    gsd_m: float | None,
    n_patches: int,
    patch_radius_m: float,
    weed_density: float,
    row_spacing_m: float,
    row_width_m: float,
    row_heading_deg: float,
    plant_radius_m: float,
    dominant_radius_m: float = 0.0,
    isolated_weeds_per_m2: float = ISOLATED_WEEDS_PER_M2,
) -> tuple[float, float, float]:
    width_m, height_m = _size(size_m)
    gsd = default_gsd_m((width_m, height_m)) if gsd_m is None else _positive("gsd_m", gsd_m)
    for name, value in (
        ("patch_radius_m", patch_radius_m),
        ("row_spacing_m", row_spacing_m),
        ("row_width_m", row_width_m),
        ("plant_radius_m", plant_radius_m),
    ):
        _positive(name, value)
    if isinstance(n_patches, bool) or not isinstance(n_patches, (int, np.integer)) or n_patches < 0:
        raise FieldError(f"synthetic field: n_patches must be an integer >= 0, got {n_patches!r}")
    if not (math.isfinite(float(weed_density)) and 0.0 <= float(weed_density) <= 1.0):
        raise FieldError(f"synthetic field: weed_density must be in [0, 1], got {weed_density!r}")
    if row_width_m >= row_spacing_m:
        raise FieldError(
            f"synthetic field: row_width_m must be smaller than row_spacing_m ({row_spacing_m}), got {row_width_m}"
        )
    for name, value in (
        ("dominant_radius_m", dominant_radius_m),
        ("isolated_weeds_per_m2", isolated_weeds_per_m2),
    ):
        if not (math.isfinite(float(value)) and float(value) >= 0.0):
            raise FieldError(f"synthetic field: {name} must be a finite number >= 0, got {value!r}")
    if not math.isfinite(float(row_heading_deg)):
        raise FieldError(f"synthetic field: row_heading_deg must be finite, got {row_heading_deg!r}")
    n_px = round(width_m / gsd) * round(height_m / gsd)
    if n_px > MAX_PIXELS:
        raise FieldError(
            f"synthetic field: {width_m} x {height_m} m at gsd_m={gsd} is {n_px} pixels, "
            f"more than the {MAX_PIXELS} allowed; pass a larger gsd_m"
        )
    if round(width_m / gsd) < 1 or round(height_m / gsd) < 1:
        raise FieldError(
            f"synthetic field: size_m {size_m!r} is under one pixel at gsd_m={gsd}; "
            "pass a smaller gsd_m or a larger field"
        )
    return width_m, height_m, gsd


def stamp_discs(
    canvas: np.ndarray, x_m: np.ndarray, y_m: np.ndarray, radius_m: np.ndarray, gsd_m: float, value: int
) -> None:
    """Paint discs (centres ``x_m``, ``y_m``, radii ``radius_m``, all ``(n,)``) into ``canvas``.

    A pixel is painted when its centre lies within the radius; the pixel under each centre is
    always painted, so sub-pixel plants still show. Discs partly outside the canvas are clipped.
    """
    rows_px, cols_px = canvas.shape
    cf = np.asarray(x_m, float) / gsd_m - 0.5  # pixel-centre coordinates
    rf = np.asarray(y_m, float) / gsd_m - 0.5
    rad = np.asarray(radius_m, float) / gsd_m
    c0 = np.rint(cf).astype(np.int64)
    r0 = np.rint(rf).astype(np.int64)
    reach = np.ceil(rad).astype(np.int64)  # group discs by how far their stencil reaches
    for k in np.unique(reach):
        sel = np.flatnonzero(reach == k)
        rr, cc, dr0, dc0 = r0[sel], c0[sel], rf[sel] - r0[sel], cf[sel] - c0[sel]
        rad2 = rad[sel] ** 2
        span = np.arange(-k, k + 1)
        for dr in span:
            for dc in span:
                if dr * dr + dc * dc > (k + 0.75) ** 2:
                    continue
                if dr == 0 and dc == 0:
                    hit = np.ones(sel.size, dtype=bool)
                else:
                    hit = (dr - dr0) ** 2 + (dc - dc0) ** 2 <= rad2
                r = rr[hit] + dr
                c = cc[hit] + dc
                inside = (r >= 0) & (r < rows_px) & (c >= 0) & (c < cols_px)
                canvas[r[inside], c[inside]] = value


def _crop_rows(
    canvas: np.ndarray,
    rng: np.random.Generator,
    width_m: float,
    height_m: float,
    gsd_m: float,
    row_spacing_m: float,
    row_width_m: float,
    heading_deg: float,
    plant_radius_m: float,
) -> None:
    """Rows along compass heading ``heading_deg`` (0 = north), each a line of jittered plants."""
    h = math.radians(heading_deg)
    along = np.array([math.sin(h), math.cos(h)])  # unit vector along the rows (x east, y north)
    across = np.array([math.cos(h), -math.sin(h)])
    corners = np.array([[0.0, 0.0], [width_m, 0.0], [0.0, height_m], [width_m, height_m]])
    u, v = corners @ along, corners @ across
    margin = plant_radius_m * 3.0
    row_v = np.arange(v.min() + rng.uniform(0.0, row_spacing_m) - margin, v.max() + margin, row_spacing_m)
    spacing_m = max(PLANT_SPACING_FACTOR * plant_radius_m, gsd_m)
    n_along = math.ceil((u.max() - u.min() + 2 * margin) / spacing_m) + 1
    lateral_m = max(0.0, row_width_m / 2.0 - plant_radius_m)
    rows_per_chunk = max(1, PLANTS_PER_CHUNK // n_along)
    for start in range(0, row_v.size, rows_per_chunk):
        vs = row_v[start : start + rows_per_chunk]
        phase = rng.uniform(0.0, spacing_m, size=(vs.size, 1))
        us = u.min() - margin + phase + spacing_m * np.arange(n_along)[None, :]
        us = us + rng.uniform(-0.2, 0.2, size=us.shape) * spacing_m
        vv = vs[:, None] + rng.uniform(-lateral_m, lateral_m, size=us.shape)
        radius = plant_radius_m * np.exp(rng.normal(0.0, PLANT_RADIUS_SPREAD, size=us.shape))
        keep = rng.random(us.shape) >= CROP_DROPOUT
        x = us * along[0] + vv * across[0]
        y = us * along[1] + vv * across[1]
        keep &= (x > -margin) & (x < width_m + margin) & (y > -margin) & (y < height_m + margin)
        stamp_discs(canvas, x[keep], y[keep], radius[keep], gsd_m, CROP)


def synthetic_layout(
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
    dominant_radius_m: float = 0.0,
    isolated_weeds_per_m2: float = ISOLATED_WEEDS_PER_M2,
) -> SyntheticLayout:
    """Generate a field ``size_m = (width_m, height_m)``; see ``Field.synthetic`` for the knobs.

    Weed patches: ``n_patches`` centres uniform over the field, radii log-normal around
    ``patch_radius_m``; each patch holds a Poisson number of weeds with mean
    ``weed_density · patch area / plant area``, scattered as a 2-D Gaussian with σ = radius / 2
    (86 % of them fall inside the radius). ``dominant_radius_m`` > 0 adds one more patch of
    exactly that radius (first in ``patch_centres_m``), its centre at least that far inside the
    field on each axis where the field is wide enough. Isolated weeds lie anywhere, Poisson
    with ``isolated_weeds_per_m2`` (default 0.005: a 30 m field gets a few). Raises
    ``FieldError`` for a parameter out of range.
    """
    width_m, height_m, gsd = _validate(
        size_m, gsd_m, n_patches, patch_radius_m, weed_density,
        row_spacing_m, row_width_m, row_heading_deg, plant_radius_m,
        dominant_radius_m, isolated_weeds_per_m2,
    )  # fmt: skip
    rng = np.random.default_rng(seed)
    labels = np.zeros((round(height_m / gsd), round(width_m / gsd)), dtype=np.uint8)
    _crop_rows(
        labels, rng, width_m, height_m, gsd,
        row_spacing_m, row_width_m, row_heading_deg, plant_radius_m,
    )  # fmt: skip

    centres = rng.uniform([0.0, 0.0], [width_m, height_m], size=(n_patches, 2))
    radii = patch_radius_m * np.clip(np.exp(rng.normal(0.0, PATCH_RADIUS_SPREAD, size=n_patches)), 0.3, 3.0)
    if dominant_radius_m > 0.0:  # drawn after the others, so the rest of the field is unchanged
        lo = np.minimum(dominant_radius_m, [width_m / 2.0, height_m / 2.0])
        centre = rng.uniform(lo, [width_m - lo[0], height_m - lo[1]])
        centres = np.concatenate([centre[None, :], centres])
        radii = np.concatenate([[float(dominant_radius_m)], radii])
    plant_area_m2 = math.pi * plant_radius_m**2
    mean_counts = weed_density * np.pi * radii**2 / plant_area_m2
    # never more weeds than pixels in the patch: beyond that they only overwrite each other
    counts = rng.poisson(np.minimum(mean_counts, np.pi * (radii / gsd) ** 2 + 1.0))
    owner = np.repeat(np.arange(radii.size), counts)
    xy = centres[owner] + rng.normal(0.0, 1.0, size=(owner.size, 2)) * (radii[owner, None] / 2.0)

    # isolated weeds: never more than pixels in the field, stamped a chunk at a time
    n_isolated = int(rng.poisson(min(isolated_weeds_per_m2 * width_m * height_m, labels.size)))
    first = min(n_isolated, PLANTS_PER_CHUNK)
    xy = np.concatenate([xy, rng.uniform([0.0, 0.0], [width_m, height_m], size=(first, 2))])
    weed_r = plant_radius_m * np.exp(rng.normal(0.0, PLANT_RADIUS_SPREAD, size=xy.shape[0]))
    stamp_discs(labels, xy[:, 0], xy[:, 1], weed_r, gsd, WEED)
    for start in range(first, n_isolated, PLANTS_PER_CHUNK):
        n = min(PLANTS_PER_CHUNK, n_isolated - start)
        xy = rng.uniform([0.0, 0.0], [width_m, height_m], size=(n, 2))
        weed_r = plant_radius_m * np.exp(rng.normal(0.0, PLANT_RADIUS_SPREAD, size=n))
        stamp_discs(labels, xy[:, 0], xy[:, 1], weed_r, gsd, WEED)
    return SyntheticLayout(labels=labels, gsd_m=gsd, patch_centres_m=centres, patch_radii_m=radii)
