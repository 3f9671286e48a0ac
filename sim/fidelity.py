"""The paper's representation-fidelity evaluation (§"Representations", Tables 2–3, Fig. 2).

What the paper states: the GP is trained on the weed fraction of random 150 px crops scattered
uniformly over the orthomosaic (average pooling); a "high-resolution grid map" of the posterior
is computed; every representation is built from it and compared with it by SSIM (reported as
1 − SSIM, in units of 1e-4), the Hamming distance of perceptual hashes ("a string of letters and
numbers"), MSE, build time and memory; 7 (text) or 10 (caption) trials; the grid map of map 000
takes 11.94 MB.

What it leaves open, and what we chose (``FidelitySettings``; the choices that put our figures
on the paper's scale, found by trying the candidates on ``000_gt.png``, see
``docs/representations.md``):

* Extent and background. The map covers the whole label image, and outside the field mask
  (``Field.field_mask``, the labelled strip) it is background: 0, black, as the orthomosaic's
  own background (``field_only``). The paper's remark that BSP-LSE may win "since the
  orthomosaics were captured at a roughly 45° tilt … diagonal regions" only makes sense if the
  tilted field edge is in the image, and with it our Hamming distances and MSEs land on the
  paper's (quadtree HD 487 vs 566, MSE 40 vs 102); without it every method's HD is ≥ 1550
  of 4096 (near the 2048 of unrelated images) and every MSE ≤ 35, and the paper's MSEs, all
  ≈ 100–130 whatever the method, have no common source.
* Value scale. Inside the field the posterior mean is min–max scaled to [0, 1] (0 = the
  field's least weedy cell); the representations are built from that image (so their
  homogeneity thresholds mean the same on every field), the variance plays no part (as in the
  paper); MSE and pHash use it on the 0–255 scale (× 255, rounded to 8 bits for the hash).
* SSIM's data range. ``skimage.metrics.structural_similarity`` on the [0, 1] images with
  ``data_range=ssim_data_range`` = 255 — as if the 8-bit range were the data range
  (equivalently: 8-bit values held in a uint16 array, compared with scikit-image's default
  range for that type, 65535). Only a data range ~255 times the images' range puts 1 − SSIM
  on the paper's 1e-5…1e-4 scale: with the textbook range (the images' own, 1) our 1 − SSIM is
  0.02–0.15, and no resolution or background fraction brings it down 1000-fold. The textbook
  value is reported beside it (``one_minus_ssim_unit``). The paper's own rows cannot all come
  from one image pair per trial under any single data range (1 − SSIM ≤ MSE / C1, so its BSP-LSE
  row needs a range ≤ 46 800 on the 0–255 scale, under which its quadtree row, at the same MSE,
  could not be below 5e-5 instead of 2.3e-5), so this fixes the scale, not every figure.
* pHash size. ``imagehash.phash`` with ``hash_size`` 64 (4096 bits): the paper's distances reach
  2071, so its hash had at least 46² bits; 64² is the next size imagehash's square hashes take,
  and 2048 is then the distance of unrelated images.
* Resolution. ``grid_cells`` 256 (24 cm cells on field 000): the GP's mean varies over metres
  (MAP length scale 7–11 m on 000), so 256² resolves it; pHash 64 works on a 256² image, so
  the map is hashed as it is; and the build-time targets hold there. The paper's 11.94 MB grid
  map is about 1.5 M float64 cells (≈ 1220²); at 1024² our HD and MSE move little, quadtree's
  1 − SSIM doubles (its leaves stop at ``max_depth``), and wedgelet and BSP-LSE take 5 and 23 s.
* Samples. ``n_samples`` 400 crops per trial (the paper gives no number).
* GP. The project's Matérn 3/2 GP with MAP hyperparameters (``agent.mapping.hyper.fit_map``);
  the paper's study kriged with an exponential variogram.

``FidelitySettings.unmasked()`` is the earlier protocol: no field mask, the whole map min–max
scaled, textbook SSIM. ``run_fidelity`` writes ``fidelity.csv`` (one row per trial and
representation), ``fidelity.md`` (mean(std), the paper's map-000 row beside) and
``fidelity.png`` (the grid map and the six renderings of trial 0, like the paper's Fig. 2).
"""

from __future__ import annotations

import csv
import time
from dataclasses import dataclass
from dataclasses import field as dc_field
from pathlib import Path
from typing import Any

import numpy as np

from agent.extras import require
from agent.mapping.gp import GPMap, UnitFrame
from agent.mapping.grid import Grid
from agent.mapping.hyper import fit_map
from agent.mapping.representations.registry import NAMES, build_representation
from sim.field import Field

# The paper's Table 2 (map 000 row, mean over its trials) and Table 3 (all maps).
PAPER_MAP000 = {
    "quadtree": {"one_minus_ssim": 0.23e-4, "hamming": 566.0, "mse": 101.82},
    "wedgelet": {"one_minus_ssim": 0.28e-4, "hamming": 799.43, "mse": 103.28},
    "bsp_lse": {"one_minus_ssim": 4.69e-4, "hamming": 1762.0, "mse": 102.75},
    "bsp_region": {"one_minus_ssim": 3.91e-4, "hamming": 1323.71, "mse": 129.08},
    "hexagon": {"one_minus_ssim": 0.45e-4, "hamming": 1163.43, "mse": 115.89},
    "voronoi": {"one_minus_ssim": 0.29e-4, "hamming": 1528.86, "mse": 119.14},
}
PAPER_TABLE3 = {  # time [s] and space [MB] on an RTX 4070 / Ryzen 7 7700
    "quadtree": (0.02, 0.77),
    "wedgelet": (4.13, 0.72),
    "bsp_lse": (141.0, 0.23),
    "bsp_region": (0.01, 1.02),
    "hexagon": (7.32, 0.05),
    "voronoi": (4.76, 0.07),
}
FIDELITY = ("one_minus_ssim", "hamming", "mse")
METRICS = ("one_minus_ssim", "one_minus_ssim_unit", "hamming", "mse", "build_s", "memory_mb", "n_leaves")


@dataclass(frozen=True)
class FidelitySettings:
    """Evaluation parameters (the module docstring says which are the paper's and why the rest).

    ``field_only``: background (0) outside the field mask and min–max over the field, else
    min–max over the whole map. ``ssim_data_range``: SSIM's data range on the [0, 1] images
    (255: the paper's scale; 1: textbook). ``rep_settings``: per representation, overrides of
    its defaults.
    """

    grid_cells: int = 256
    n_samples: int = 400
    crop_px: int = 150
    phash_size: int = 64
    field_only: bool = True
    ssim_data_range: float = 255.0
    representations: tuple[str, ...] = NAMES
    rep_settings: dict = dc_field(default_factory=dict)  # name -> settings overrides

    def __post_init__(self) -> None:
        if self.grid_cells < 8 or self.grid_cells & (self.grid_cells - 1):
            raise ValueError(f"expected grid_cells a power of two >= 8, got {self.grid_cells}")
        if self.n_samples < 10 or self.crop_px < 1 or self.phash_size < 2:
            raise ValueError(
                f"expected n_samples >= 10, crop_px >= 1, phash_size >= 2, got "
                f"{self.n_samples}, {self.crop_px}, {self.phash_size}"
            )
        if not (np.isfinite(self.ssim_data_range) and self.ssim_data_range > 0):
            raise ValueError(f"expected ssim_data_range > 0, got {self.ssim_data_range}")

    @classmethod
    def unmasked(cls, **overrides: Any) -> FidelitySettings:
        """The earlier protocol: whole map min–max scaled, no background, textbook SSIM."""
        return cls(**{"field_only": False, "ssim_data_range": 1.0, **overrides})

    def describe(self) -> str:
        """One line naming the protocol, for table titles."""
        extent = "field only, background 0 outside" if self.field_only else "whole map, no mask"
        return (
            f"{self.grid_cells}² grid map, {extent}, SSIM data range {self.ssim_data_range:g} "
            f"on [0, 1] images, pHash {self.phash_size}² bits"
        )


@dataclass(frozen=True)
class Trial:
    """One trial: the evaluation image, and per representation its rendering and metrics.

    ``grid_map`` is the posterior mean (weed fraction); ``image`` the [0, 1] image the
    representations were built from and compared with (``evaluation_image``).
    """

    grid: Grid
    grid_map: np.ndarray
    image: np.ndarray
    renders: dict[str, np.ndarray]
    rows: list[dict[str, float | int | str]]


def grid_map(field: Field, settings: FidelitySettings, seed: int) -> tuple[Grid, np.ndarray]:
    """The GP posterior mean ``(grid_cells, grid_cells)`` from one random sampling of ``field``."""
    grid, mean, _ = grid_maps(field, settings, seed)
    return grid, mean


def grid_maps(field: Field, settings: FidelitySettings, seed: int) -> tuple[Grid, np.ndarray, np.ndarray]:
    """Grid, posterior mean and posterior variance (``grid.shape``) of one random sampling.

    ``n_samples`` points uniform over the whole label image, each the weed fraction of the
    ``crop_px``-sided crop centred on it; MAP hyperparameters; the grid covers the image.
    """
    rng = np.random.default_rng(seed)
    xy = rng.uniform([0.0, 0.0], [field.width_m, field.height_m], size=(settings.n_samples, 2))
    y = field.truth_fraction(xy, settings.crop_px * field.gsd_m)
    frame = UnitFrame.for_extent(field.width_m, field.height_m)
    x_unit = frame.to_unit(xy)
    hyper = fit_map(x_unit, y, backend="numpy")
    grid = Grid.covering(field.width_m, field.height_m, cells=settings.grid_cells)
    gp = GPMap.create(frame.to_unit(grid.centers_m()[:1]), hyper).add(x_unit, y)
    centres = frame.to_unit(grid.centers_m())
    parts = [gp.predict(chunk) for chunk in np.array_split(centres, max(1, centres.shape[0] // 4096))]
    mean = np.concatenate([p[0] for p in parts]).reshape(grid.shape)
    var = np.concatenate([p[1] for p in parts]).reshape(grid.shape)
    return grid, mean, var


def evaluation_image(mean: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """The [0, 1] image of ``mean``: min–max over ``mask`` (all cells if ``None``), 0 outside it.

    A map that is constant over the mask becomes 0 there.
    """
    m = np.asarray(mean, dtype=float)
    inside = np.ones(m.shape, bool) if mask is None else np.asarray(mask, bool)
    if inside.shape != m.shape:
        raise ValueError(f"expected a mask of shape {m.shape}, got {inside.shape}")
    if not inside.any():
        raise ValueError("expected a field mask with at least one cell inside the field")
    lo, hi = float(m[inside].min()), float(m[inside].max())
    span = hi - lo if hi > lo else 1.0
    return np.where(inside, np.clip((m - lo) / span, 0.0, 1.0), 0.0)


def to_255(image: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """``image`` mapped to [0, 255] (float) by ``lo``/``hi``, clipped."""
    span = hi - lo if hi > lo else 1.0
    return np.clip((image - lo) / span, 0.0, 1.0) * 255.0


def image_metrics(
    reference: np.ndarray, image: np.ndarray, phash_size: int, ssim_data_range: float = 255.0
) -> dict[str, float]:
    """Metrics of two [0, 1] images of one shape, lower is better.

    ``one_minus_ssim``: 1 − SSIM with ``data_range=ssim_data_range``; ``one_minus_ssim_unit``:
    the same with the images' own range (1); ``hamming``: pHash (``phash_size``² bits) Hamming
    distance of the 8-bit images (× 255, rounded); ``mse``: mean squared error × 255².
    """
    from PIL import Image

    require("imagehash", "the fidelity check")
    require("skimage", "the fidelity check")
    import imagehash
    from skimage.metrics import structural_similarity

    ref = np.asarray(reference, dtype=float)
    img = np.asarray(image, dtype=float)
    if ref.shape != img.shape:
        raise ValueError(f"expected images of one shape, got {ref.shape} and {img.shape}")
    ssim = structural_similarity(ref, img, data_range=ssim_data_range)
    ssim_unit = structural_similarity(ref, img, data_range=1.0)
    h_ref, h_img = (
        imagehash.phash(Image.fromarray(np.round(255.0 * np.clip(a, 0, 1)).astype(np.uint8)), hash_size=phash_size)
        for a in (ref, img)
    )
    return {
        "one_minus_ssim": float(1.0 - ssim),
        "one_minus_ssim_unit": float(1.0 - ssim_unit),
        "hamming": float(h_ref - h_img),
        "mse": float(np.mean((255.0 * (ref - img)) ** 2)),
    }


def run_trial(field: Field, settings: FidelitySettings, seed: int, trial: int = 0) -> Trial:
    """Grid map, every representation, and their metrics for one seeded trial."""
    grid, mean = grid_map(field, settings, seed)
    image = evaluation_image(mean, field.mask_on_grid(grid) if settings.field_only else None)
    renders: dict[str, np.ndarray] = {}
    rows: list[dict[str, float | int | str]] = []
    for name in settings.representations:
        overrides = settings.rep_settings.get(name)
        start = time.perf_counter()
        part = build_representation(name, grid, image, None, overrides)
        build_s = time.perf_counter() - start
        renders[name] = part.render()
        rows.append({
            "field": field.name, "trial": trial, "seed": seed, "representation": name,
            **image_metrics(image, renders[name], settings.phash_size, settings.ssim_data_range),
            "build_s": build_s, "memory_mb": part.memory_bytes() / 1e6, "n_leaves": part.n_leaves,
        })  # fmt: skip
    rows.append({
        "field": field.name, "trial": trial, "seed": seed, "representation": "grid_map",
        "one_minus_ssim": 0.0, "one_minus_ssim_unit": 0.0, "hamming": 0.0, "mse": 0.0,
        "build_s": float("nan"), "memory_mb": mean.nbytes / 1e6, "n_leaves": mean.size,
    })  # fmt: skip
    return Trial(grid=grid, grid_map=mean, image=image, renders=renders, rows=rows)


def evaluate(field: Field, settings: FidelitySettings, *, trials: int, seed: int) -> tuple[list[dict], Trial]:
    """All rows of ``trials`` trials (seeds ``seed, seed+1, …``) and the first trial."""
    if trials < 1:
        raise ValueError(f"expected trials >= 1, got {trials}")
    first = run_trial(field, settings, seed, 0)
    rows = list(first.rows)
    for t in range(1, trials):
        rows += run_trial(field, settings, seed + t, t).rows
    return rows, first


def summarise(rows: list[dict]) -> dict[str, dict[str, tuple[float, float]]]:
    """Per representation, ``(mean, std)`` of each metric over the trials."""
    out: dict[str, dict[str, tuple[float, float]]] = {}
    for name in dict.fromkeys(r["representation"] for r in rows):
        mine = [r for r in rows if r["representation"] == name]
        out[name] = {m: (float(np.mean([r[m] for r in mine])), float(np.std([r[m] for r in mine]))) for m in METRICS}
    return out


def worse_than_paper(summary: dict[str, dict[str, tuple[float, float]]]) -> dict[str, list[str]]:
    """Per representation with a paper row, the fidelity metrics whose mean exceeds the paper's."""
    return {
        name: [m for m in FIDELITY if s[m][0] > PAPER_MAP000[name][m]]
        for name, s in summary.items()
        if name in PAPER_MAP000
    }


def markdown_table(summary: dict[str, dict[str, tuple[float, float]]], *, title: str) -> str:
    """The Table 2/3-style markdown: ours as mean(std), the paper's map-000 row beside."""
    lines = [
        f"### {title}",
        "",
        "| representation | leaves | 1−SSIM (e-4) | paper | HD | paper | MSE | paper | "
        "build [s] | paper | memory [MB] | paper | worse than paper | 1−SSIM, range 1 (e-2) |",
        "| --- " * 14 + "|",
    ]
    worse = worse_than_paper(summary)
    for name, s in summary.items():
        p = PAPER_MAP000.get(name, {})
        pt = PAPER_TABLE3.get(name, (float("nan"), 11.94 if name == "grid_map" else float("nan")))
        f = lambda m, k=1.0, d=2: f"{s[m][0] * k:.{d}f}({s[m][1] * k:.{d}f})"  # noqa: E731
        verdict = ("none" if not worse[name] else ", ".join(worse[name])) if name in worse else ""
        lines.append(
            f"| {name} | {s['n_leaves'][0]:.0f} | {f('one_minus_ssim', 1e4)} | "
            f"{p.get('one_minus_ssim', float('nan')) * 1e4:.2f} | {f('hamming', d=0)} | "
            f"{p.get('hamming', float('nan')):.0f} | {f('mse')} | {p.get('mse', float('nan')):.2f} | "
            f"{f('build_s', d=3)} | {pt[0]:g} | {f('memory_mb', d=3)} | {pt[1]:g} | {verdict} | "
            f"{f('one_minus_ssim_unit', 1e2)} |"
        )
    return "\n".join(lines) + "\n"


def figure_panel(trial: Trial, path: Path, *, title: str) -> None:
    """The grid map and every rendering side by side (the paper's Fig. 2), saved to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("grid map", trial.image)] + list(trial.renders.items())
    fig, axes = plt.subplots(1, len(panels), figsize=(2.4 * len(panels), 2.8))
    for ax, (name, img) in zip(np.atleast_1d(axes), panels):
        ax.imshow(img, origin="lower", cmap="gray", vmin=0.0, vmax=1.0, extent=trial.grid.extent_m)
        ax.set_title(name, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_outputs(rows: list[dict], first: Trial, out_dir: Path, *, title: str) -> Path:
    """``fidelity.csv``, ``fidelity.md`` and ``fidelity.png`` in ``out_dir``; returns the markdown path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    with open(out_dir / "fidelity.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    md = out_dir / "fidelity.md"
    md.write_text(markdown_table(summarise(rows), title=title))
    figure_panel(first, out_dir / "fidelity.png", title=title)
    return md


def run_fidelity(
    field_path: Path,
    gsd_m: float,
    out_dir: Path,
    *,
    trials: int,
    seed: int,
    settings: FidelitySettings = FidelitySettings(),
) -> Path:
    """Evaluate every representation on the label image ``field_path``; returns ``fidelity.md``.

    Writes ``fidelity.csv``, ``fidelity.md`` and ``fidelity.png`` into ``out_dir`` (created).
    """
    field = Field.from_label_image(field_path, gsd_m)
    rows, first = evaluate(field, settings, trials=trials, seed=seed)
    title = (
        f"{field.name}: {trials} trial(s), {settings.n_samples} samples of {settings.crop_px} px, {settings.describe()}"
    )
    return write_outputs(rows, first, Path(out_dir), title=title)
