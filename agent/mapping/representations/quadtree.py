"""Quadtree over the GP posterior grid: split a square cell while it is not homogeneous.

The grid is a ``2**K × 2**K`` lattice. A quadtree cell at depth ``L`` is a square block of
``(2**K >> L)²`` grid cells; the root (depth 0) is the whole grid. A cell is split into its four
quadrants while it is not homogeneous and its depth is below ``min(max_depth, K)``:

    split  ⇔  (max − min of the posterior mean inside the cell)     > mean_tol
           or (max − min of the posterior variance inside the cell) > var_tol · max(var_map)

``max(var_map)`` is the largest posterior variance over the whole grid, so ``var_tol`` is a
fraction of the current uncertainty scale (a grid with zero variance everywhere never splits on
variance). Leaves are therefore no smaller than ``2**K / 2**max_depth`` cells a side.

The build is vectorised level by level: min/max pyramids of both maps are formed by reshaping
2×2 blocks, the split masks are evaluated top-down on whole levels at once, and leaf ids are
painted down the pyramid. Leaves are numbered coarse levels first, row-major (south to north,
west to east) within a level.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from agent.mapping.grid import Grid
from agent.mapping.representations.base import Partition, RepresentationError, check_maps


@dataclass(frozen=True)
class QuadtreeSettings:
    """Split thresholds (see the module docstring for the exact rule).

    ``max_depth``: deepest level a leaf may sit at (leaves are at least ``side / 2**max_depth``
    cells a side); ``mean_tol``: allowed range of the posterior mean inside a leaf (weed
    fraction units); ``var_tol``: allowed range of the posterior variance inside a leaf, as a
    fraction of the largest variance over the grid.
    """

    max_depth: int = 6
    mean_tol: float = 0.02
    var_tol: float = 0.1

    def __post_init__(self) -> None:
        if self.max_depth < 0:
            raise RepresentationError(f"expected max_depth >= 0, got {self.max_depth}")
        if not self.mean_tol >= 0:
            raise RepresentationError(f"expected mean_tol >= 0, got {self.mean_tol}")
        if not self.var_tol >= 0:
            raise RepresentationError(f"expected var_tol >= 0, got {self.var_tol}")


def _side_exponent(grid: Grid) -> int:
    ny, nx = grid.shape
    if ny != nx or nx < 1 or nx & (nx - 1):
        raise RepresentationError(f"expected a square grid whose side is a power of two (e.g. 128x128), got {ny}x{nx}")
    return nx.bit_length() - 1


def _block_reduce(a: np.ndarray, factor: int, op: str) -> np.ndarray:
    """Min or max over non-overlapping ``factor × factor`` blocks of a square array.

    A power-of-two factor halves the array that many times, each time the elementwise max (or
    min) of its even and odd rows, then of its even and odd columns: the same values as a
    reduction over the blocks' axes, about 40 times faster on a 128 × 128 map."""
    pick = np.maximum if op == "max" else np.minimum
    if factor & (factor - 1) == 0:
        while factor > 1:
            a = pick(a[0::2], a[1::2])
            a = pick(a[:, 0::2], a[:, 1::2])
            factor //= 2
        return a
    n = a.shape[0] // factor
    blocks = a.reshape(n, factor, n, factor)
    return blocks.max(axis=(1, 3)) if op == "max" else blocks.min(axis=(1, 3))


def _pyramids(a: np.ndarray, depth: int, side_exp: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """``(lo[L], range[L])``, each ``(2**L, 2**L)``: min and max − min of ``a`` in each depth-``L`` cell."""
    finest = 1 << (side_exp - depth)
    hi = _block_reduce(a, finest, "max") if finest > 1 else a
    lo = _block_reduce(a, finest, "min") if finest > 1 else a
    los, ranges = [lo], [hi - lo]
    for _ in range(depth):
        hi = _block_reduce(hi, 2, "max")
        lo = _block_reduce(lo, 2, "min")
        los.append(lo)
        ranges.append(hi - lo)
    return los[::-1], ranges[::-1]


def _quadtree(
    grid: Grid, mean_map: np.ndarray, var_map: np.ndarray | None, settings: QuadtreeSettings
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Index map, and per leaf whether the mean is constant inside it and that constant value."""
    side_exp = _side_exponent(grid)
    mean, var = check_maps(grid, mean_map, var_map)
    depth = min(settings.max_depth, side_exp)
    mean_lo, mean_range = _pyramids(mean, depth, side_exp)
    if var is not None:
        var_threshold = settings.var_tol * float(var.max())
        _, var_range = _pyramids(var, depth, side_exp)

    labels = np.zeros((1, 1), dtype=np.int32)  # the root, provisionally leaf 0
    active = np.ones((1, 1), dtype=bool)
    constant: list[np.ndarray] = []
    value: list[np.ndarray] = []
    next_id = 0
    for level in range(depth + 1):
        if level < depth:
            uneven = mean_range[level] > settings.mean_tol
            if var is not None:
                uneven |= var_range[level] > var_threshold
            split = active & uneven
        else:
            split = np.zeros_like(active)
        leaf = active & ~split
        n_new = int(np.count_nonzero(leaf))
        labels[leaf] = np.arange(next_id, next_id + n_new, dtype=np.int32)
        constant.append(mean_range[level][leaf] == 0.0)
        value.append(mean_lo[level][leaf])
        next_id += n_new
        if level < depth:
            if not split.any():
                depth = level  # nothing left to refine: stop early
                break
            labels = labels.repeat(2, axis=0).repeat(2, axis=1)
            active = split.repeat(2, axis=0).repeat(2, axis=1)
    scale = 1 << (side_exp - depth)
    if scale > 1:
        labels = labels.repeat(scale, axis=0).repeat(scale, axis=1)
    return labels, np.concatenate(constant), np.concatenate(value)


def quadtree_index_map(
    grid: Grid, mean_map: np.ndarray, var_map: np.ndarray | None, settings: QuadtreeSettings = QuadtreeSettings()
) -> np.ndarray:
    """Leaf id of every grid cell, shape ``grid.shape`` int32, leaves numbered ``0 … n-1``."""
    return _quadtree(grid, mean_map, var_map, settings)[0]


def build_quadtree(
    grid: Grid, mean_map: np.ndarray, var_map: np.ndarray | None, settings: QuadtreeSettings = QuadtreeSettings()
) -> Partition:
    """The quadtree partition of ``grid`` for posterior maps ``mean_map``/``var_map`` (``grid.shape``).

    With ``var_map=None`` only the mean is tested (and the partition has no variance).
    Leaf means are the averages of ``mean_map`` over each leaf, and exactly the map's value on a
    leaf where it is constant (so ``render()`` reproduces a piecewise-constant map bit for bit).
    Raises ``RepresentationError`` (a ``ValueError``) when the grid is not square with a
    power-of-two side, or when a map has the wrong shape or non-finite values.
    """
    labels, constant, value = _quadtree(grid, mean_map, var_map, settings)
    part = Partition.from_index_map(grid, labels, mean_map, var_map)
    mean = np.where(constant, value, part.mean)
    return replace(part, mean=mean)
