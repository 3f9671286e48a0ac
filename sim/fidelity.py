"""The paper's representation-fidelity evaluation (§"Representations", Tables 2–3, Fig. 2).

One trial: scatter ``n_samples`` uniform random points over the orthomosaic (the whole label
image, as the paper), take the weed fraction of the ``crop_px``-sided crop centred on each
(average pooling), fit the GP's hyperparameters (MAP, ``agent.mapping.hyper.fit_map``), and
predict the posterior mean on a ``grid_cells × grid_cells`` grid over the field: the
high-resolution grid map. The map is treated as the image it is in the paper: scaled to [0, 1]
by its own min–max, so that the representations' homogeneity thresholds mean the same on every
field whatever its weed level. Every representation is built from that image (the variance
plays no part here, as in the paper) and rendered back; both go to the 0–255 scale for the
metrics. Metrics per representation, lower is better:

* ``one_minus_ssim``: 1 − SSIM (``skimage.metrics.structural_similarity``, data range 255);
* ``hamming``: Hamming distance of perceptual hashes (``imagehash.phash``) with
  ``phash_size``² bits — 64 × 64 = 4096 bits by default, since the paper's distances (up to
  ~2070) need more than the default 8 × 8 hash's 64 bits;
* ``mse``: mean squared error on the 0–255 scale;
* ``build_s``: wall time of the build; ``memory_mb``: ``Partition.memory_bytes`` / 1e6.

The paper's GP for this study used an exponential variogram; ours is the project's Matérn 3/2
GP. ``run_fidelity`` writes ``fidelity.csv`` (one row per trial and representation),
``fidelity.md`` (mean(std) per representation, the paper's map-000 row beside it) and
``fidelity.png`` (the grid map and the six renderings of trial 0, like the paper's Fig. 2).
"""

from __future__ import annotations

import csv
import time
from dataclasses import dataclass, field as dc_field
from pathlib import Path

import numpy as np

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
    "quadtree": (0.02, 0.77), "wedgelet": (4.13, 0.72), "bsp_lse": (141.0, 0.23),
    "bsp_region": (0.01, 1.02), "hexagon": (7.32, 0.05), "voronoi": (4.76, 0.07),
}
METRICS = ("one_minus_ssim", "hamming", "mse", "build_s", "memory_mb", "n_leaves")


@dataclass(frozen=True)
class FidelitySettings:
    """Evaluation parameters; ``crop_px`` 150 is the paper's, the rest documented defaults."""

    grid_cells: int = 256
    n_samples: int = 400
    crop_px: int = 150
    phash_size: int = 64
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


@dataclass(frozen=True)
class Trial:
    """One trial: the grid map and, per representation, its rendering and metrics."""

    grid: Grid
    grid_map: np.ndarray
    renders: dict[str, np.ndarray]
    rows: list[dict[str, float | int | str]]


def grid_map(field: Field, settings: FidelitySettings, seed: int) -> tuple[Grid, np.ndarray]:
    """The GP posterior mean ``(grid_cells, grid_cells)`` from one random sampling of ``field``."""
    grid, mean, _ = grid_maps(field, settings, seed)
    return grid, mean


def grid_maps(field: Field, settings: FidelitySettings, seed: int) -> tuple[Grid, np.ndarray, np.ndarray]:
    """Grid, posterior mean and posterior variance (``grid.shape``) of one random sampling."""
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


def to_255(image: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """``image`` mapped to [0, 255] (float) by the reference's ``lo``/``hi``, clipped."""
    span = hi - lo if hi > lo else 1.0
    return np.clip((image - lo) / span, 0.0, 1.0) * 255.0


def image_metrics(reference: np.ndarray, image: np.ndarray, phash_size: int) -> dict[str, float]:
    """1 − SSIM, pHash Hamming distance and MSE of two 0–255 float images."""
    import imagehash
    from PIL import Image
    from skimage.metrics import structural_similarity

    ssim = structural_similarity(reference, image, data_range=255.0)
    h_ref = imagehash.phash(Image.fromarray(np.round(reference).astype(np.uint8)), hash_size=phash_size)
    h_img = imagehash.phash(Image.fromarray(np.round(image).astype(np.uint8)), hash_size=phash_size)
    return {
        "one_minus_ssim": float(1.0 - ssim),
        "hamming": float(h_ref - h_img),
        "mse": float(np.mean((reference - image) ** 2)),
    }


def run_trial(field: Field, settings: FidelitySettings, seed: int, trial: int = 0) -> Trial:
    """Grid map, every representation, and their metrics for one seeded trial."""
    grid, mean = grid_map(field, settings, seed)
    lo, hi = float(mean.min()), float(mean.max())
    image = to_255(mean, lo, hi) / 255.0  # the grid map as a [0, 1] image
    ref = image * 255.0
    renders: dict[str, np.ndarray] = {}
    rows: list[dict[str, float | int | str]] = []
    for name in settings.representations:
        overrides = settings.rep_settings.get(name)
        start = time.perf_counter()
        part = build_representation(name, grid, image, None, overrides)
        build_s = time.perf_counter() - start
        img = to_255(part.render(), 0.0, 1.0)
        renders[name] = img
        rows.append({
            "field": field.name, "trial": trial, "seed": seed, "representation": name,
            **image_metrics(ref, img, settings.phash_size),
            "build_s": build_s, "memory_mb": part.memory_bytes() / 1e6, "n_leaves": part.n_leaves,
        })  # fmt: skip
    rows.append({
        "field": field.name, "trial": trial, "seed": seed, "representation": "grid_map",
        "one_minus_ssim": 0.0, "hamming": 0.0, "mse": 0.0, "build_s": float("nan"),
        "memory_mb": mean.nbytes / 1e6, "n_leaves": mean.size,
    })  # fmt: skip
    return Trial(grid=grid, grid_map=mean, renders=renders, rows=rows)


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
        out[name] = {m: (float(np.mean([r[m] for r in mine])), float(np.std([r[m] for r in mine])))
                     for m in METRICS}
    return out


def markdown_table(summary: dict[str, dict[str, tuple[float, float]]], *, title: str) -> str:
    """The Table 2/3-style markdown: ours as mean(std), the paper's map-000 row beside."""
    lines = [f"### {title}", "",
             "| representation | leaves | 1−SSIM (e-4) | paper | HD | paper | MSE | paper | build [s] | paper | memory [MB] | paper |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, s in summary.items():
        p = PAPER_MAP000.get(name, {})
        pt = PAPER_TABLE3.get(name, (float("nan"), 11.94 if name == "grid_map" else float("nan")))
        f = lambda m, k=1.0, d=2: f"{s[m][0] * k:.{d}f}({s[m][1] * k:.{d}f})"  # noqa: E731
        lines.append(
            f"| {name} | {s['n_leaves'][0]:.0f} | {f('one_minus_ssim', 1e4)} | "
            f"{p.get('one_minus_ssim', float('nan')) * 1e4:.2f} | {f('hamming', d=0)} | "
            f"{p.get('hamming', float('nan')):.0f} | {f('mse')} | {p.get('mse', float('nan')):.2f} | "
            f"{f('build_s', d=3)} | {pt[0]:g} | {f('memory_mb', d=3)} | {pt[1]:g} |"
        )
    return "\n".join(lines) + "\n"


def figure_panel(trial: Trial, path: Path, *, title: str) -> None:
    """The grid map and every rendering side by side (the paper's Fig. 2), saved to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lo, hi = float(trial.grid_map.min()), float(trial.grid_map.max())
    panels = [("grid map", to_255(trial.grid_map, lo, hi))] + list(trial.renders.items())
    fig, axes = plt.subplots(1, len(panels), figsize=(2.4 * len(panels), 2.8))
    for ax, (name, img) in zip(np.atleast_1d(axes), panels):
        ax.imshow(img, origin="lower", cmap="gray", vmin=0, vmax=255, extent=trial.grid.extent_m)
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
    title = (f"{field.name}: {trials} trial(s), {settings.n_samples} samples of "
             f"{settings.crop_px} px, {settings.grid_cells}² grid map")
    return write_outputs(rows, first, Path(out_dir), title=title)
