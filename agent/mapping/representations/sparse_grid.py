"""The sparse-grid fallback: uniform coarse blocks over the grid.

The paper uses it while the GP is still unstable during the first samples, before the quadtree
takes over: the grid is cut into ``cells_per_side × cells_per_side`` near-equal rectangular
blocks (block edges at ``floor(i · n / k)``), whatever the posterior looks like.
"""

from __future__ import annotations

import numpy as np

from agent.mapping.grid import Grid
from agent.mapping.representations.base import Partition, RepresentationError, check_maps


def sparse_grid_index_map(grid: Grid, *, cells_per_side: int = 8) -> np.ndarray:
    """Block id of every grid cell, shape ``grid.shape`` int32, numbered row-major from the south-west.

    Each axis is cut into ``min(cells_per_side, cells on that axis)`` blocks.
    """
    if cells_per_side < 1:
        raise RepresentationError(f"expected cells_per_side >= 1, got {cells_per_side}")
    ny, nx = grid.shape
    ky, kx = min(cells_per_side, ny), min(cells_per_side, nx)
    by = (np.arange(ny) * ky) // ny
    bx = (np.arange(nx) * kx) // nx
    return (by[:, None] * kx + bx[None, :]).astype(np.int32)


def build_sparse_grid(
    grid: Grid, mean_map: np.ndarray, var_map: np.ndarray | None, *, cells_per_side: int = 8
) -> Partition:
    """The uniform ``cells_per_side × cells_per_side`` partition with per-block mean and variance.

    ``mean_map`` and ``var_map`` (optional) have shape ``grid.shape``; bad maps raise
    ``RepresentationError`` (a ``ValueError``).
    """
    mean, var = check_maps(grid, mean_map, var_map)
    labels = sparse_grid_index_map(grid, cells_per_side=cells_per_side)
    return Partition.from_index_map(grid, labels, mean, var)
