"""A discrete representation of a grid map: a partition of the grid into leaves.

Every representation (quadtree, Voronoi, …) is built from grid maps and returns a ``Partition``;
the planner takes leaf centroids as candidate viewpoints and the metrics paint it back with
``render``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent.mapping.grid import Grid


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

    @property
    def n_leaves(self) -> int:
        return int(self.centroids_m.shape[0])

    def render(self) -> np.ndarray:
        """The grid map this partition stands for: each cell painted with its leaf's mean."""
        return self.mean[self.index_map]

    @classmethod
    def from_index_map(
        cls, grid: Grid, index_map: np.ndarray, mean_map: np.ndarray, var_map: np.ndarray | None = None
    ) -> "Partition":
        """Leaf statistics (centroid, area, mean, variance) from a labelling of the grid."""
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
        mean = np.bincount(flat, weights=np.asarray(mean_map, float).ravel(), minlength=n) / counts
        var = None
        if var_map is not None:
            var = np.bincount(flat, weights=np.asarray(var_map, float).ravel(), minlength=n) / counts
        return cls(
            grid=grid,
            index_map=labels,
            centroids_m=np.stack([cx, cy], axis=1),
            areas_m2=counts * grid.cell_m**2,
            mean=mean,
            variance=var,
        )
