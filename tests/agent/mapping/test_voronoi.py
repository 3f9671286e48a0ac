"""Voronoi: LBG stipples follow the density, and jump flooding agrees with the exact labelling."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from agent.mapping.grid import Grid
from agent.mapping.representations.base import RepresentationError
from agent.mapping.representations.homogeneity import dyadic_leaf_count, scaled_channels
from agent.mapping.representations.jfa import jump_flood_labels
from agent.mapping.representations.voronoi import (
    VoronoiSettings,
    adaptive_cell_count,
    build_voronoi,
    interest_density,
    lbg_stipples,
    voronoi_labels,
)

SHAPE = (64, 80)
GRID = Grid(origin_m=(0.0, 0.0), cell_m=0.5, shape=SHAPE)


def _blob_map() -> np.ndarray:
    yy, xx = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]] + 0.5
    return 0.7 * np.exp(-(((xx - 60) ** 2 + (yy - 20) ** 2) / (2 * 6.0**2)))


def _excess_px(labels: np.ndarray, seeds: np.ndarray) -> np.ndarray:
    """How much farther each cell's seed is than its nearest seed, in pixels."""
    iy, ix = np.indices(labels.shape)
    pts = np.stack([ix.ravel() + 0.5, iy.ravel() + 0.5], axis=1)
    nearest = cKDTree(seeds).query(pts)[0]
    return np.linalg.norm(seeds[labels.ravel()] - pts, axis=1) - nearest


def test_jfa_matches_kdtree_on_stipples_up_to_ties() -> None:
    mean = _blob_map()
    settings = VoronoiSettings(n_cells=120)
    seeds = lbg_stipples(interest_density(mean, None, settings), settings)
    jfa = jump_flood_labels(SHAPE, seeds)
    iy, ix = np.indices(SHAPE)
    kd = cKDTree(seeds).query(np.stack([ix.ravel() + 0.5, iy.ravel() + 0.5], axis=1))[1]
    differ = jfa.ravel() != kd
    # where the two differ the cell is equidistant from both seeds (float32 rounding)
    assert np.all(_excess_px(jfa, seeds) < 1e-4)
    assert differ.mean() < 1e-3
    part_kd = build_voronoi(GRID, mean, None, VoronoiSettings(n_cells=120, labeller="kdtree"))
    part_jfa = build_voronoi(GRID, mean, None, VoronoiSettings(n_cells=120, labeller="jfa"))
    assert np.mean(part_kd.index_map != part_jfa.index_map) < 1e-3
    assert part_kd.descriptor is not None
    assert part_jfa.descriptor is not None
    np.testing.assert_allclose(part_kd.descriptor["seeds"], part_jfa.descriptor["seeds"])


def test_jfa_on_dense_random_seeds_errs_only_by_near_ties() -> None:
    rng = np.random.default_rng(7)
    cells = rng.choice(SHAPE[0] * SHAPE[1], size=900, replace=False)
    seeds = np.stack([cells % SHAPE[1] + rng.random(900), cells // SHAPE[1] + rng.random(900)], axis=1)
    excess = _excess_px(jump_flood_labels(SHAPE, seeds), seeds)
    assert np.mean(excess > 1e-4) < 1e-3
    assert excess.max() < 0.05


def test_jfa_rejects_seeds_it_cannot_hold() -> None:
    with pytest.raises(RepresentationError, match="inside"):
        jump_flood_labels(SHAPE, np.array([[1.0, 1.0], [80.5, 3.0]]))
    with pytest.raises(RepresentationError, match="one seed per grid cell"):
        jump_flood_labels(SHAPE, np.array([[1.2, 1.2], [1.7, 1.4]]))


def test_stipples_are_denser_where_the_map_changes() -> None:
    mean = _blob_map()
    part = build_voronoi(GRID, mean, None, VoronoiSettings(n_cells=150, labeller="kdtree"))
    assert 100 <= part.n_leaves <= 200
    assert part.descriptor is not None
    seeds = part.descriptor["seeds"]
    near = np.hypot(seeds[:, 0] - 60, seeds[:, 1] - 20) < 12
    area_near = np.pi * 12**2
    assert near.sum() / area_near > 2.0 * (~near).sum() / (SHAPE[0] * SHAPE[1] - area_near)
    # cells hold roughly equal density mass (LBG's hysteresis band at the end)
    density = interest_density(mean, None, VoronoiSettings())
    mass = np.bincount(part.index_map.ravel(), weights=density.ravel())
    assert np.percentile(mass, 90) / np.percentile(mass, 10) < 4.0


def test_voronoi_labels_drop_seeds_without_cells() -> None:
    # the middle seed sits between two cell centres and is nearest to no cell centre
    seeds = np.array([[10.5, 10.5], [11.0, 10.5], [11.5, 10.5], [50.0, 30.0]])
    labels, used = voronoi_labels(SHAPE, seeds, "kdtree")
    np.testing.assert_array_equal(used, seeds[[0, 2, 3]])
    assert labels.max() + 1 == 3
    assert np.bincount(labels.ravel()).min() > 0


def _reference_leaf_count(chans: np.ndarray, y0: int, x0: int, side: int, min_side: int) -> int:
    """Recursive quadtree over the square at ``(y0, x0)``, clipped to the grid."""
    block = chans[:, y0 : y0 + side, x0 : x0 + side]
    if block.shape[1] == 0 or block.shape[2] == 0:
        return 0
    if block.reshape(block.shape[0], -1).var(axis=1).sum() <= 1.0 or side // 2 < min_side:
        return 1
    h = side // 2
    return sum(_reference_leaf_count(chans, y0 + dy, x0 + dx, h, min_side) for dy in (0, h) for dx in (0, h))


def test_dyadic_leaf_count_matches_a_recursive_quadtree() -> None:
    mean = _blob_map()
    var = np.random.default_rng(3).random(SHAPE) * 0.1
    for v, min_side in ((None, 2), (var, 2), (None, 1), (var, 4)):
        chans = scaled_channels(mean, v, 2e-4, 1e-3)
        assert dyadic_leaf_count(chans, min_side) == _reference_leaf_count(chans, 0, 0, 128, min_side)


def test_cell_count_follows_the_map() -> None:
    flat = build_voronoi(GRID, np.full(SHAPE, 0.3), None)
    assert flat.n_leaves == 1 and np.all(flat.render() == 0.3)
    blob = _blob_map()
    settings = VoronoiSettings(labeller="kdtree")
    one, two = blob, blob + np.roll(blob, (30, -40), axis=(0, 1))
    n_one, n_two = adaptive_cell_count(one, None, settings), adaptive_cell_count(two, None, settings)
    assert n_one == dyadic_leaf_count(scaled_channels(one, None, 2e-4, None)) and n_two > 1.5 * n_one
    parts = [build_voronoi(GRID, m, None, settings) for m in (one, two)]
    assert abs(parts[0].n_leaves - n_one) < 0.2 * n_one and abs(parts[1].n_leaves - n_two) < 0.2 * n_two
    # the count meets the paper's homogeneity on average: mean squared error near the threshold
    for part, m in zip(parts, (one, two)):
        assert np.mean((part.render() - m) ** 2) < 2 * 2e-4
    with pytest.raises(RepresentationError, match="n_cells"):
        VoronoiSettings(n_cells=0)


def test_a_warm_start_from_the_last_seeds_follows_a_changed_map() -> None:
    mean = _blob_map()
    var = np.full(SHAPE, 0.01)
    first = build_voronoi(GRID, mean, var)
    moved = np.roll(mean, 3, axis=1)  # the map a step later: the blob a little further east
    cold = build_voronoi(GRID, moved, var)
    assert first.descriptor is not None
    warm = build_voronoi(GRID, moved, var, warm_seeds_px=first.descriptor["seeds"])
    assert abs(warm.n_leaves - cold.n_leaves) <= 0.2 * cold.n_leaves
    assert warm.index_map.shape == SHAPE and warm.index_map.min() == 0 and warm.index_map.max() == warm.n_leaves - 1
    # the seeds crowd where the map changes, as the cold build's do: more cells near the blob
    assert warm.descriptor is not None
    seeds = warm.descriptor["seeds"]
    near = np.hypot(seeds[:, 0] - 63, seeds[:, 1] - 20) < 12
    assert near.mean() > (np.pi * 12**2) / (SHAPE[0] * SHAPE[1])
    with pytest.raises(RepresentationError):
        VoronoiSettings(warm_iterations=0)
