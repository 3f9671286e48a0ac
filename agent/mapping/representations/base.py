"""A discrete representation of a grid map: a partition of the grid into leaves.

Every representation (quadtree, Voronoi, …) is built from grid maps and returns a ``Partition``;
the planner takes leaf centroids as candidate viewpoints and the metrics paint it back with
``render``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from agent.mapping.grid import Grid


class RepresentationError(ValueError):
    """Inputs a representation cannot be built from (wrong map shape, non-finite values, bad settings)."""


@dataclass(frozen=True)
class Partition:
    """Leaves of a representation over ``grid``.

    ``index_map[iy, ix]`` is the leaf id (``0 … n_leaves-1``) of each grid cell: every cell belongs
    to exactly one leaf. ``centroids_m`` is ``(n_leaves, 2)`` in field metres, ``areas_m2`` and
    ``mean`` are ``(n_leaves,)``; ``variance`` is the mean posterior variance per leaf when built
    from a variance map.
    """

    grid: Grid
    index_map: np.ndarray
    centroids_m: np.ndarray
    areas_m2: np.ndarray
    mean: np.ndarray
    variance: np.ndarray | None = None
    # The arrays that define the leaves' geometry compactly (Voronoi seeds, BSP lines, hexagon
    # cell ids, …); ``memory_bytes`` counts them. Empty when the index map is the geometry.
    descriptor: Mapping[str, np.ndarray] | None = None

    @property
    def n_leaves(self) -> int:
        return int(self.centroids_m.shape[0])

    def render(self) -> np.ndarray:
        """The grid map this partition stands for: each cell painted with its leaf's mean."""
        return self.mean[self.index_map]

    def memory_bytes(self) -> int:
        """Bytes needed to store this representation: leaf table plus leaf geometry.

        The leaf table is ``centroids_m``, ``areas_m2``, ``mean`` (and ``variance``). The geometry
        is ``descriptor`` when given; otherwise one int32 box per leaf when every leaf fills its
        bounding box exactly (quadtree-like leaves), else the int32 index map itself.
        """
        table = self.centroids_m.nbytes + self.areas_m2.nbytes + self.mean.nbytes
        if self.variance is not None:
            table += self.variance.nbytes
        if self.descriptor is not None:
            return int(table + sum(np.asarray(a).nbytes for a in self.descriptor.values()))
        if _leaves_fill_boxes(self.index_map, self.n_leaves):
            return int(table + self.n_leaves * 4 * np.dtype(np.int32).itemsize)
        return int(table + self.index_map.size * np.dtype(np.int32).itemsize)

    @classmethod
    def from_index_map(
        cls,
        grid: Grid,
        index_map: np.ndarray,
        mean_map: np.ndarray,
        var_map: np.ndarray | None = None,
        *,
        snap_centroids: bool = False,
        descriptor: Mapping[str, np.ndarray] | None = None,
    ) -> Partition:
        """Leaf statistics (centroid, area, mean, variance) from a labelling of the grid.

        With ``snap_centroids`` a leaf whose centroid falls in a cell of another leaf (a
        non-convex or digitised-convex leaf) gets the centre of its own cell nearest to that
        centroid instead, so every centroid lies inside its leaf.
        """
        labels = np.asarray(index_map, dtype=np.int32)
        if labels.shape != grid.shape:
            raise ValueError(f"expected index_map of shape {grid.shape}, got {labels.shape}")
        n = int(labels.max()) + 1
        flat = labels.ravel()
        counts = np.bincount(flat, minlength=n).astype(float)
        if np.any(counts == 0):
            raise ValueError("index_map leaves must be numbered 0..n-1 with no gaps")
        centers = grid.centers_m()
        cx = np.bincount(flat, weights=centers[:, 0], minlength=n) / counts
        cy = np.bincount(flat, weights=centers[:, 1], minlength=n) / counts
        mean = _leaf_means(flat, np.asarray(mean_map, float).ravel(), counts)
        var = None
        if var_map is not None:
            var = _leaf_means(flat, np.asarray(var_map, float).ravel(), counts)
        centroids = np.stack([cx, cy], axis=1)
        if snap_centroids:
            centroids = snap_centroids_into_leaves(grid, labels, centroids)
        return cls(
            grid=grid,
            index_map=labels,
            centroids_m=centroids,
            areas_m2=counts * grid.cell_m**2,
            mean=mean,
            variance=var,
            descriptor=descriptor,
        )


class RepresentationBuilder(Protocol):
    """What every representation module exposes: ``build_<name>(grid, mean, var, settings)``.

    ``mean_map`` and ``var_map`` are ``grid.shape`` arrays (posterior mean and variance of the
    GP on the grid); ``var_map`` may be ``None``. ``settings`` is the module's frozen settings
    dataclass; leaving it out uses the module's defaults.
    """

    def __call__(
        self, grid: Grid, mean_map: np.ndarray, var_map: np.ndarray | None, settings: Any = ...
    ) -> Partition: ...


def check_maps(grid: Grid, mean_map: np.ndarray, var_map: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    """``mean_map`` (and ``var_map``) as float64 arrays of ``grid.shape``, or ``RepresentationError``."""
    mean = np.asarray(mean_map, dtype=float)
    if mean.shape != grid.shape:
        raise RepresentationError(f"expected mean_map of shape {grid.shape}, got {mean.shape}")
    if not np.all(np.isfinite(mean)):
        raise RepresentationError(f"mean_map has {int(np.sum(~np.isfinite(mean)))} non-finite cells")
    if var_map is None:
        return mean, None
    var = np.asarray(var_map, dtype=float)
    if var.shape != grid.shape:
        raise RepresentationError(f"expected var_map of shape {grid.shape}, got {var.shape}")
    if not np.all(np.isfinite(var)):
        raise RepresentationError(f"var_map has {int(np.sum(~np.isfinite(var)))} non-finite cells")
    return mean, var


def compact_labels(labels: np.ndarray) -> np.ndarray:
    """Renumber an integer labelling to ``0 … n-1`` in order of first label value, same shape."""
    flat = np.asarray(labels).ravel()
    if flat.size and flat.min() >= 0 and flat.max() < 8 * flat.size + 1024:
        present = np.bincount(flat) > 0
        return (np.cumsum(present) - 1)[flat].reshape(np.shape(labels)).astype(np.int32)
    _, inverse = np.unique(flat, return_inverse=True)
    return inverse.reshape(np.shape(labels)).astype(np.int32)


def snap_centroids_into_leaves(grid: Grid, index_map: np.ndarray, centroids_m: np.ndarray) -> np.ndarray:
    """Centroids ``(n, 2)`` [m], each moved to its nearest own cell centre when outside its leaf.

    A centroid is inside leaf ``i`` when ``grid.cell_of`` puts it in a cell labelled ``i``.
    """
    labels = np.asarray(index_map).ravel()
    n = centroids_m.shape[0]
    iy, ix = grid.cell_of(centroids_m)
    outside = index_map[iy, ix] != np.arange(n)
    if not np.any(outside):
        return centroids_m
    centers = grid.centers_m()
    member = outside[labels]
    cells = np.flatnonzero(member)
    own = labels[cells]
    d2 = np.sum((centers[cells] - centroids_m[own]) ** 2, axis=1)
    order = np.lexsort((d2, own))  # by leaf, nearest first
    first = np.ones(order.size, dtype=bool)
    first[1:] = own[order][1:] != own[order][:-1]
    nearest = cells[order[first]]
    snapped = centroids_m.copy()
    snapped[own[order[first]]] = centers[nearest]
    return snapped


def _leaf_means(flat: np.ndarray, values: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Per-leaf mean of ``values``, summed relative to one member value of each leaf.

    Summing offsets from a member value is better conditioned than summing raw values, and
    makes the mean of a constant leaf exactly that constant (so ``render`` returns a constant
    map bit for bit).
    """
    ref = np.empty(counts.size)
    ref[flat] = values
    return ref + np.bincount(flat, weights=values - ref[flat], minlength=counts.size) / counts


def _leaves_fill_boxes(index_map: np.ndarray, n: int) -> bool:
    """Whether every leaf is exactly its bounding box of cells."""
    iy, ix = np.indices(index_map.shape)
    flat = index_map.ravel()
    counts = np.bincount(flat, minlength=n)
    y0 = np.full(n, np.iinfo(np.int64).max)
    x0 = np.full(n, np.iinfo(np.int64).max)
    y1 = np.full(n, -1)
    x1 = np.full(n, -1)
    np.minimum.at(y0, flat, iy.ravel())
    np.minimum.at(x0, flat, ix.ravel())
    np.maximum.at(y1, flat, iy.ravel())
    np.maximum.at(x1, flat, ix.ravel())
    return bool(np.all((y1 - y0 + 1) * (x1 - x0 + 1) == counts))
