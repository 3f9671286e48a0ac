import numpy as np
import pytest

from agent.mapping.grid import Grid
from agent.mapping.representations.sparse_grid import build_sparse_grid


def test_uniform_blocks_tile_a_128_grid():
    grid = Grid(origin_m=(0.0, 0.0), cell_m=0.5, shape=(128, 128))
    rng = np.random.default_rng(0)
    mean = rng.uniform(0, 1, (128, 128))
    var = rng.uniform(0, 1, (128, 128))
    part = build_sparse_grid(grid, mean, var, cells_per_side=8)
    assert part.n_leaves == 64
    np.testing.assert_allclose(part.areas_m2, 16 * 16 * 0.25)
    for by in range(8):
        for bx in range(8):
            block = part.index_map[16 * by : 16 * by + 16, 16 * bx : 16 * bx + 16]
            leaf = by * 8 + bx
            assert np.all(block == leaf)
            assert part.mean[leaf] == pytest.approx(mean[16 * by : 16 * by + 16, 16 * bx : 16 * bx + 16].mean())
            assert part.variance[leaf] == pytest.approx(var[16 * by : 16 * by + 16, 16 * bx : 16 * bx + 16].mean())
            np.testing.assert_allclose(part.centroids_m[leaf], [8 * bx + 4, 8 * by + 4])


def test_uneven_grid_blocks_are_contiguous_and_near_equal():
    grid = Grid(origin_m=(10.0, -5.0), cell_m=1.0, shape=(10, 13))
    part = build_sparse_grid(grid, np.zeros((10, 13)), np.ones((10, 13)), cells_per_side=4)
    assert part.n_leaves == 16
    assert part.areas_m2.sum() == pytest.approx(130.0)
    counts = np.bincount(part.index_map.ravel())
    assert counts.min() >= 2 * 3 and counts.max() <= 3 * 4
    for leaf in range(16):
        rows, cols = np.nonzero(part.index_map == leaf)
        assert rows.size == (np.ptp(rows) + 1) * (np.ptp(cols) + 1)  # a full rectangle


def test_more_blocks_than_cells_is_clamped_and_bad_counts_rejected():
    grid = Grid(origin_m=(0.0, 0.0), cell_m=1.0, shape=(4, 4))
    part = build_sparse_grid(grid, np.arange(16.0).reshape(4, 4), np.ones((4, 4)), cells_per_side=9)
    assert part.n_leaves == 16
    np.testing.assert_allclose(part.render(), np.arange(16.0).reshape(4, 4))
    with pytest.raises(ValueError, match="cells_per_side"):
        build_sparse_grid(grid, np.zeros((4, 4)), np.ones((4, 4)), cells_per_side=0)
    with pytest.raises(ValueError, match="var_map of shape"):
        build_sparse_grid(grid, np.zeros((4, 4)), np.ones((3, 4)))
