import numpy as np
import pytest

from agent.mapping.grid import Grid
from agent.mapping.representations.quadtree import QuadtreeSettings, _block_reduce, build_quadtree


def _grid(n: int, cell_m: float = 0.5) -> Grid:
    return Grid(origin_m=(0.0, 0.0), cell_m=cell_m, shape=(n, n))


def _smooth_maps(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:n, 0:n] / n
    mean = np.zeros((n, n))
    for _ in range(4):
        cx, cy, w, a = rng.uniform(0, 1), rng.uniform(0, 1), rng.uniform(0.03, 0.15), rng.uniform(0.1, 0.6)
        mean += a * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * w**2))
    var = 0.2 + 0.8 * (1 - np.exp(-((xx - 0.3) ** 2 + (yy - 0.6) ** 2) / 0.05))
    return mean, var


def _reference_blocks(mean, var, settings, y0=0, x0=0, size=None, depth=0, out=None):
    """Plain recursive quadtree: the set of leaf blocks (y0, x0, size)."""
    if size is None:
        size, out = mean.shape[0], set()
    m = mean[y0 : y0 + size, x0 : x0 + size]
    v = var[y0 : y0 + size, x0 : x0 + size]
    split = (m.max() - m.min() > settings.mean_tol) or (v.max() - v.min() > settings.var_tol * var.max())
    if split and depth < settings.max_depth and size > 1:
        h = size // 2
        for dy in (0, h):
            for dx in (0, h):
                _reference_blocks(mean, var, settings, y0 + dy, x0 + dx, h, depth + 1, out)
    else:
        out.add((y0, x0, size))
    return out


def _blocks_of(index_map: np.ndarray) -> set[tuple[int, int, int]]:
    blocks = set()
    for leaf in range(int(index_map.max()) + 1):
        rows, cols = np.nonzero(index_map == leaf)
        side = rows.max() - rows.min() + 1
        assert cols.max() - cols.min() + 1 == side, f"leaf {leaf} is not square"
        assert rows.size == side * side, f"leaf {leaf} is not a full block"
        assert side & (side - 1) == 0 and rows.min() % side == 0 and cols.min() % side == 0
        blocks.add((int(rows.min()), int(cols.min()), int(side)))
    return blocks


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_leaves_tile_the_grid_exactly_and_match_a_recursive_reference(seed):
    grid = _grid(128)
    mean, var = _smooth_maps(128, seed)
    settings = QuadtreeSettings()
    part = build_quadtree(grid, mean, var, settings)
    labels = part.index_map
    assert labels.shape == grid.shape
    assert set(np.unique(labels)) == set(range(part.n_leaves))  # every cell in exactly one leaf
    assert part.areas_m2.sum() == pytest.approx(grid.size * grid.cell_m**2)
    assert 1 < part.n_leaves < grid.size
    assert _blocks_of(labels) == _reference_blocks(mean, var, settings)
    # Leaf statistics are the block averages.
    for leaf in (0, part.n_leaves // 2, part.n_leaves - 1):
        cells = labels == leaf
        assert part.mean[leaf] == pytest.approx(mean[cells].mean())
        assert part.variance[leaf] == pytest.approx(var[cells].mean())
        centres = grid.centers_m().reshape(128, 128, 2)[cells]
        np.testing.assert_allclose(part.centroids_m[leaf], centres.mean(axis=0))


def test_constant_map_is_one_leaf_and_renders_exactly():
    grid = _grid(64)
    mean = np.full((64, 64), 0.37)
    var = np.full((64, 64), 0.8)
    part = build_quadtree(grid, mean, var)
    assert part.n_leaves == 1
    assert np.all(part.index_map == 0)
    np.testing.assert_array_equal(part.render(), mean)
    np.testing.assert_allclose(part.centroids_m[0], [16.0, 16.0])


@pytest.mark.parametrize("max_depth", [3, 6, 7])
def test_single_hot_spot_splits_only_around_it(max_depth):
    grid = _grid(128)
    mean = np.zeros((128, 128))
    mean[77, 20] = 1.0
    var = np.full((128, 128), 0.5)
    part = build_quadtree(grid, mean, var, QuadtreeSettings(max_depth=max_depth))
    # Each split refines only the quadrant holding the hot spot: 3 siblings per level + 1.
    assert part.n_leaves == 3 * max_depth + 1
    sides = np.sqrt(part.areas_m2) / grid.cell_m
    expected = sorted([128 >> d for d in range(1, max_depth + 1)] * 3 + [128 >> max_depth])
    np.testing.assert_allclose(np.sort(sides), expected)
    hot = part.index_map[77, 20]
    assert sides[hot] == 128 >> max_depth  # the smallest leaf holds the spot
    assert np.all(part.mean[np.arange(part.n_leaves) != hot] == 0.0)


def test_variance_rule_is_relative_to_the_grid_maximum():
    grid = _grid(32)
    mean = np.zeros((32, 32))
    for step, expected in ((0.09, 1), (0.11, 4)):
        var = np.full((32, 32), 2.0)
        var[16:, 16:] = 2.0 - 2.0 * step  # range = step * max variance
        part = build_quadtree(grid, mean, var, QuadtreeSettings(var_tol=0.1))
        assert part.n_leaves == expected
    zero = build_quadtree(grid, mean, np.zeros((32, 32)))
    assert zero.n_leaves == 1


def test_max_depth_zero_and_one_cell_leaves():
    grid = _grid(8)
    rng = np.random.default_rng(3)
    mean = rng.uniform(0, 1, (8, 8))
    var = np.ones((8, 8))
    assert build_quadtree(grid, mean, var, QuadtreeSettings(max_depth=0)).n_leaves == 1
    # Depth beyond the grid resolution stops at single cells.
    full = build_quadtree(grid, mean, var, QuadtreeSettings(max_depth=10, mean_tol=0.0))
    assert full.n_leaves == 64
    np.testing.assert_allclose(full.render(), mean)


@pytest.mark.parametrize("shape", [(64, 32), (96, 96), (100, 100)])
def test_rejects_grids_that_are_not_square_powers_of_two(shape):
    grid = Grid(origin_m=(0.0, 0.0), cell_m=1.0, shape=shape)
    with pytest.raises(ValueError, match="power of two"):
        build_quadtree(grid, np.zeros(shape), np.zeros(shape))


def test_rejects_maps_of_the_wrong_shape_or_non_finite():
    grid = _grid(16)
    with pytest.raises(ValueError, match="mean_map of shape"):
        build_quadtree(grid, np.zeros((8, 8)), np.zeros((16, 16)))
    bad = np.zeros((16, 16))
    bad[3, 3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        build_quadtree(grid, np.zeros((16, 16)), bad)
    with pytest.raises(ValueError, match="max_depth"):
        QuadtreeSettings(max_depth=-1)


def test_without_a_variance_map_only_the_mean_is_tested():
    grid = _grid(32)
    mean = np.zeros((32, 32))
    mean[:16, :16] = 0.5
    part = build_quadtree(grid, mean, None)
    assert part.n_leaves == 4 and part.variance is None
    np.testing.assert_array_equal(part.render(), mean)


@pytest.mark.parametrize("factor", [2, 4, 8, 16, 3])
def test_block_reduce_equals_the_reduction_over_each_block(factor):
    rng = np.random.default_rng(factor)
    a = rng.standard_normal((factor * 8, factor * 8))
    blocks = a.reshape(8, factor, 8, factor)
    assert np.array_equal(_block_reduce(a, factor, "max"), blocks.max(axis=(1, 3)))
    assert np.array_equal(_block_reduce(a, factor, "min"), blocks.min(axis=(1, 3)))
