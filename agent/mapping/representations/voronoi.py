"""Voronoi partition whose seeds are weighted Linde–Buzo–Gray stipples of the GP map's interest.

Seeds (Deussen et al. 2017, "Weighted Linde-Buzo-Gray stippling") follow a density that is high
where the map is interesting: ``floor + w_g·|∇mean| + w_m·mean + w_v·variance`` (each term scaled
to [0, 1]). The gradient term puts small cells where the mean changes — for a piecewise-constant
approximation the squared error is smallest when the cell density follows ``|∇mean|`` — and the
mean and variance terms add cells over weed and over what is still unknown. Every iteration
labels the cells by nearest seed, moves each seed to its cell's density centroid (Lloyd), splits
a cell whose density mass exceeds ``(1 + h/2)·T`` into two seeds along its principal axis and
removes one whose mass is below ``(1 − h/2)·T`` (its area merges into the neighbours), with
``T = total mass / n_cells``; the hysteresis ``h`` grows each iteration, and the loop ends when an
iteration neither splits nor removes (stable) or after ``max_iterations``. Grids larger than
``lbg_max_side_px`` are stippled on a block-pooled density, then labelled at full resolution.

The number of cells follows the map (``n_cells=None``, the default): as many as a quadtree needs
for every leaf to meet the homogeneity test the top-down representations share
(``homogeneity.py``: the paper's 2e-4 on the mean, and the variance when given), counted from
block sums without building the tree (``homogeneity.dyadic_leaf_count``). A flat map gets one
cell, a map with many edges and ramps gets thousands; the LBG density then decides where they go.

Labelling: exact nearest seed with ``scipy.spatial.cKDTree`` on the CPU, or jump flooding in
JAX (``jfa.py``, the paper's GPU method); ``labeller="auto"`` uses jump flooding when JAX has a
GPU. Both agree up to ties (see ``jfa.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from agent.mapping.grid import Grid
from agent.mapping.representations.base import (
    Partition,
    RepresentationError,
    check_maps,
    compact_labels,
)
from agent.mapping.representations.homogeneity import (
    check_threshold,
    dyadic_leaf_count,
    scaled_channels,
)

LABELLERS = ("auto", "kdtree", "jfa")


@dataclass(frozen=True)
class VoronoiSettings:
    """Voronoi parameters (the paper gives none; these are documented defaults).

    ``n_cells``: target number of cells; ``None`` sets it from the map (module docstring) with
    ``mean_threshold``, ``var_threshold`` (as in ``homogeneity.py``) and ``min_cell_side_px``
    (the smallest square the count splits down to). ``density_floor``, ``gradient_weight``, ``mean_weight``,
    ``variance_weight``: the density terms above (the variance term only with a variance map).
    ``hysteresis`` and ``hysteresis_step``: LBG's ``h`` at the start and its growth per
    iteration. ``seed``: the RNG seed of the initial stipples. ``warm_iterations``: the LBG
    iterations of a build warm-started from the previous build's seeds (a mission's map changes
    a little between steps, so a few Lloyd/split/merge passes follow it).
    """

    n_cells: int | None = None
    mean_threshold: float = 2e-4
    var_threshold: float | None = 1e-3
    min_cell_side_px: int = 2
    density_floor: float = 0.1
    gradient_weight: float = 1.0
    mean_weight: float = 0.25
    variance_weight: float = 0.5
    hysteresis: float = 0.2
    hysteresis_step: float = 0.05
    max_iterations: int = 40
    warm_iterations: int = 3
    lbg_max_side_px: int = 128
    labeller: str = "auto"
    seed: int = 0

    def __post_init__(self) -> None:
        if self.n_cells is not None and self.n_cells < 1:
            raise RepresentationError(f"expected n_cells >= 1 or None, got {self.n_cells}")
        check_threshold("mean_threshold", self.mean_threshold)
        if self.var_threshold is not None:
            check_threshold("var_threshold", self.var_threshold)
        if self.min_cell_side_px < 1:
            raise RepresentationError(f"expected min_cell_side_px >= 1, got {self.min_cell_side_px}")
        if self.labeller not in LABELLERS:
            raise RepresentationError(f"expected labeller in {LABELLERS}, got {self.labeller!r}")
        if not self.density_floor > 0:
            raise RepresentationError(f"expected density_floor > 0, got {self.density_floor}")
        for name in ("gradient_weight", "mean_weight", "variance_weight", "hysteresis_step"):
            if getattr(self, name) < 0:
                raise RepresentationError(f"expected {name} >= 0, got {getattr(self, name)}")
        if self.max_iterations < 1 or self.warm_iterations < 1 or self.lbg_max_side_px < 2:
            raise RepresentationError(
                f"expected max_iterations >= 1 and lbg_max_side_px >= 2, got "
                f"{self.max_iterations} and {self.lbg_max_side_px}"
            )


def build_voronoi(
    grid: Grid,
    mean_map: np.ndarray,
    var_map: np.ndarray | None,
    settings: VoronoiSettings = VoronoiSettings(),
    *,
    warm_seeds_px: np.ndarray | None = None,
) -> Partition:
    """Voronoi partition of the grid around LBG stipples of the map's interest density.

    The descriptor holds the ``seeds`` ``(n_leaves, 2)`` in grid pixels (float32).
    ``warm_seeds_px``: a previous build's seeds, to start LBG from (``warm_iterations`` passes)
    instead of random stipples.
    """
    mean, var = check_maps(grid, mean_map, var_map)
    n_cells = settings.n_cells if settings.n_cells is not None else adaptive_cell_count(mean, var, settings)
    density = interest_density(mean, var, settings)
    seeds = lbg_stipples(density, settings, n_cells, init_px=warm_seeds_px)
    labels, seeds = voronoi_labels(grid.shape, seeds, settings.labeller)
    return Partition.from_index_map(
        grid, labels, mean, var, snap_centroids=True, descriptor={"seeds": seeds.astype(np.float32)}
    )


def interest_density(mean: np.ndarray, var: np.ndarray | None, settings: VoronoiSettings) -> np.ndarray:
    """The stippling density, ``mean.shape``, ≥ ``density_floor`` everywhere."""
    gy, gx = np.gradient(mean)
    density = settings.density_floor + settings.gradient_weight * _unit(np.hypot(gx, gy))
    density = density + settings.mean_weight * _unit(mean - mean.min())
    if var is not None:
        density = density + settings.variance_weight * _unit(var - var.min())
    return density


def adaptive_cell_count(mean: np.ndarray, var: np.ndarray | None, settings: VoronoiSettings) -> int:
    """The number of cells the map needs (module docstring): ≥ 1, at most one per grid cell."""
    chans = scaled_channels(mean, var, settings.mean_threshold, settings.var_threshold)
    return min(dyadic_leaf_count(chans, settings.min_cell_side_px), mean.size)


def lbg_stipples(
    density: np.ndarray, settings: VoronoiSettings, n_cells: int | None = None, *, init_px: np.ndarray | None = None
) -> np.ndarray:
    """Weighted LBG stipples ``(S, 2)`` of ``density`` in grid pixels, one per grid cell at most.

    ``n_cells``: the target count (default ``settings.n_cells``; one of the two must be set).
    ``init_px``: seeds to start from (``settings.warm_iterations`` passes) instead of random
    stipples (``settings.max_iterations`` passes).
    """
    n_cells = settings.n_cells if n_cells is None else n_cells
    if n_cells is None or n_cells < 1:
        raise RepresentationError(f"expected a target cell count >= 1, got {n_cells}")
    ny, nx = density.shape
    factor = int(np.ceil(max(ny, nx) / settings.lbg_max_side_px))
    mass, xy = _pooled(density, factor)
    rng = np.random.default_rng(settings.seed)
    target = mass.sum() / n_cells
    n0 = min(n_cells, mass.size)
    if init_px is not None and len(init_px):
        seeds = np.asarray(init_px, dtype=float).reshape(-1, 2).copy()
        iterations = settings.warm_iterations
    else:
        start = rng.choice(mass.size, size=n0, replace=False, p=mass / mass.sum())
        seeds = xy[start] + rng.uniform(-0.25, 0.25, size=(n0, 2)) * factor
        iterations = settings.max_iterations
    h = settings.hysteresis
    for _ in range(iterations):
        lab = np.asarray(cKDTree(seeds, balanced_tree=False, compact_nodes=False).query(xy)[1])
        m = np.bincount(lab, weights=mass, minlength=seeds.shape[0])
        live = m > 0
        safe = np.where(live, m, 1.0)
        cx = np.bincount(lab, weights=mass * xy[:, 0], minlength=m.size) / safe
        cy = np.bincount(lab, weights=mass * xy[:, 1], minlength=m.size) / safe
        split = m > (1.0 + h / 2.0) * target
        remove = ~live | (m < (1.0 - h / 2.0) * target)
        keep = ~split & ~remove
        children = _split_along_axis(lab, mass, xy, np.flatnonzero(split), cx, cy, safe)
        seeds = np.concatenate([np.stack([cx[keep], cy[keep]], axis=1), children])
        if seeds.shape[0] == 0:  # everything removed: one seed at the density centroid
            seeds = (mass @ xy / mass.sum())[None, :]
        if not np.any(split) and not np.any(remove):
            break
        h += settings.hysteresis_step
    seeds[:, 0] = np.clip(seeds[:, 0], 0.0, nx - 1e-6)
    seeds[:, 1] = np.clip(seeds[:, 1], 0.0, ny - 1e-6)
    cell = np.floor(seeds[:, 1]).astype(np.int64) * nx + np.floor(seeds[:, 0]).astype(np.int64)
    _, first = np.unique(cell, return_index=True)
    return seeds[np.sort(first)]


def voronoi_labels(
    shape: tuple[int, int], seeds_px: np.ndarray, labeller: str = "kdtree"
) -> tuple[np.ndarray, np.ndarray]:
    """Compact nearest-seed labels ``shape`` and the seeds that own at least one cell, in label order."""
    if labeller not in LABELLERS:
        raise RepresentationError(f"expected labeller in {LABELLERS}, got {labeller!r}")
    if labeller == "auto":
        labeller = "jfa" if _jax_has_gpu() else "kdtree"
    if labeller == "jfa":
        from agent.mapping.representations.jfa import jump_flood_labels

        raw = jump_flood_labels(shape, seeds_px)
    else:
        iy, ix = np.indices(shape)
        pts = np.stack([ix.ravel() + 0.5, iy.ravel() + 0.5], axis=1)
        raw = np.asarray(cKDTree(seeds_px).query(pts)[1]).reshape(shape)
    used = np.unique(raw)
    return compact_labels(raw), seeds_px[used]


def _split_along_axis(
    lab: np.ndarray,
    mass: np.ndarray,
    xy: np.ndarray,
    cells: np.ndarray,
    cx: np.ndarray,
    cy: np.ndarray,
    m: np.ndarray,
) -> np.ndarray:
    """Two seeds per cell in ``cells``, half a standard deviation either side along its long axis."""
    if cells.size == 0:
        return np.zeros((0, 2))
    n = m.size
    dx = xy[:, 0] - cx[lab]
    dy = xy[:, 1] - cy[lab]
    sxx = np.bincount(lab, weights=mass * dx * dx, minlength=n)[cells] / m[cells]
    syy = np.bincount(lab, weights=mass * dy * dy, minlength=n)[cells] / m[cells]
    sxy = np.bincount(lab, weights=mass * dx * dy, minlength=n)[cells] / m[cells]
    angle = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    lam = 0.5 * (sxx + syy) + np.sqrt(0.25 * (sxx - syy) ** 2 + sxy**2)
    step = 0.5 * np.sqrt(np.maximum(lam, 1e-12))
    off = np.stack([np.cos(angle) * step, np.sin(angle) * step], axis=1)
    centre = np.stack([cx[cells], cy[cells]], axis=1)
    return np.concatenate([centre - off, centre + off])


def _pooled(density: np.ndarray, factor: int) -> tuple[np.ndarray, np.ndarray]:
    """Mass ``(P,)`` and mass centre ``(P, 2)`` [grid px] of ``factor``-sided blocks with mass."""
    ny, nx = density.shape
    iy, ix = np.indices(density.shape)
    block = (iy // factor) * ((nx + factor - 1) // factor) + ix // factor
    flat = block.ravel()
    w = density.ravel()
    mass = np.bincount(flat, weights=w)
    keep = mass > 0
    mx = np.bincount(flat, weights=w * (ix.ravel() + 0.5))[keep] / mass[keep]
    my = np.bincount(flat, weights=w * (iy.ravel() + 0.5))[keep] / mass[keep]
    return mass[keep], np.stack([mx, my], axis=1)


def _unit(x: np.ndarray) -> np.ndarray:
    top = float(np.max(x))
    return x / top if top > 0 else np.zeros_like(x)


def _jax_has_gpu() -> bool:
    try:
        import jax

        return any(d.platform == "gpu" for d in jax.devices())
    except RuntimeError:
        return False
