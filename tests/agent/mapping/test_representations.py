"""Properties every representation must have, checked on all six through the registry."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from agent.mapping.grid import Grid
from agent.mapping.representations.base import Partition, RepresentationError
from agent.mapping.representations.registry import (
    NAMES,
    REPRESENTATIONS,
    build_representation,
    make_settings,
    settings_class,
)

N = 64
GRID = Grid(origin_m=(10.0, -5.0), cell_m=0.5, shape=(N, N))


def _smooth(seed: int, shape: tuple[int, int] = (N, N)) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    mean = gaussian_filter(rng.random(shape), 4.0)
    mean = 0.6 * (mean - mean.min()) / np.ptp(mean)
    var = gaussian_filter(rng.random(shape), 8.0)
    var = 0.8 * (var - var.min()) / np.ptp(var) + 0.05
    return mean, var


def _check_partition(part: Partition, grid: Grid) -> None:
    idx = part.index_map
    assert idx.shape == grid.shape
    counts = np.bincount(idx.ravel())
    # every cell in exactly one leaf, ids 0..n-1 all used
    assert idx.min() == 0 and counts.size == part.n_leaves and counts.min() >= 1
    np.testing.assert_allclose(part.areas_m2, counts * grid.cell_m**2)
    np.testing.assert_allclose(part.areas_m2.sum(), grid.size * grid.cell_m**2)
    # centroids inside their own leaf, hence inside the grid's extent
    iy, ix = grid.cell_of(part.centroids_m)
    np.testing.assert_array_equal(idx[iy, ix], np.arange(part.n_leaves))
    x0, x1, y0, y1 = grid.extent_m
    assert np.all((part.centroids_m[:, 0] > x0) & (part.centroids_m[:, 0] < x1))
    assert np.all((part.centroids_m[:, 1] > y0) & (part.centroids_m[:, 1] < y1))
    # leaf means are the averages of the map over the leaf
    assert part.memory_bytes() > 0


@pytest.mark.parametrize("name", NAMES)
def test_leaves_tile_the_grid_and_centroids_lie_inside(name: str) -> None:
    mean, var = _smooth(1)
    for v in (None, var):
        part = REPRESENTATIONS[name](GRID, mean, v)
        _check_partition(part, GRID)
        assert 1 < part.n_leaves < GRID.size
        expect = np.bincount(part.index_map.ravel(), weights=mean.ravel()) / np.bincount(part.index_map.ravel())
        np.testing.assert_allclose(part.mean, expect, rtol=0, atol=1e-12)
        assert (part.variance is None) == (v is None)


@pytest.mark.parametrize("name", NAMES)
def test_constant_map_renders_exactly(name: str) -> None:
    for value in (0.0, 0.3, 0.123456789):
        const = np.full(GRID.shape, value)
        part = build_representation(name, GRID, const, np.full(GRID.shape, 0.2))
        _check_partition(part, GRID)
        np.testing.assert_array_equal(part.render(), const)


@pytest.mark.parametrize("name", ["wedgelet", "bsp_lse", "bsp_region", "hexagon", "voronoi"])
def test_non_square_grid(name: str) -> None:
    grid = Grid(origin_m=(0.0, 0.0), cell_m=1.0, shape=(40, 57))
    mean, var = _smooth(2, grid.shape)
    part = build_representation(name, grid, mean, var)
    _check_partition(part, grid)


@pytest.mark.parametrize("name", NAMES)
def test_rendering_explains_most_of_a_smooth_map(name: str) -> None:
    """Default settings leave less than a tenth of a smooth map's variance unexplained."""
    mean, _ = _smooth(3)
    part = build_representation(name, GRID, mean, None)
    mse = float(np.mean((part.render() - mean) ** 2))
    assert mse < 0.1 * float(np.var(mean))


@pytest.mark.parametrize("name", ["quadtree", "wedgelet", "bsp_lse", "bsp_region"])
def test_two_level_step_costs_few_leaves_and_no_error(name: str) -> None:
    """A vertical step at a square boundary is exact, with at most 4 leaves, for the trees."""
    step = np.zeros(GRID.shape)
    step[:, N // 2 :] = 0.5
    part = build_representation(name, GRID, step, None)
    np.testing.assert_array_equal(part.render(), step)
    assert part.n_leaves <= 4


def test_registry_errors_name_what_is_allowed() -> None:
    mean, var = _smooth(4)
    with pytest.raises(RepresentationError, match="unknown representation 'kd_tree'.*quadtree"):
        build_representation("kd_tree", GRID, mean, var)
    with pytest.raises(RepresentationError, match="unknown wedgelet setting.*depth.*max_depth"):
        make_settings("wedgelet", {"depth": 3})
    with pytest.raises(RepresentationError, match="expected WedgeletSettings"):
        build_representation("wedgelet", GRID, mean, var, make_settings("hexagon"))
    with pytest.raises(RepresentationError, match="max_depth >= 1"):
        make_settings("bsp_lse", {"max_depth": 0})
    with pytest.raises(RepresentationError, match="expected mean_map of shape"):
        build_representation("voronoi", GRID, mean[:-1], var)


def test_settings_from_a_mapping_are_applied() -> None:
    mean, var = _smooth(5)
    coarse = build_representation("bsp_lse", GRID, mean, var, {"max_depth": 2})
    assert coarse.n_leaves <= 4
    assert make_settings("bsp_lse", {"max_depth": 2}) == settings_class("bsp_lse")(max_depth=2)
    assert settings_class("bsp_lse")().max_depth == 9  # the paper's value
    assert settings_class("bsp_lse")().mean_threshold == 2e-4
    assert settings_class("bsp_region")().min_region_px == 10
