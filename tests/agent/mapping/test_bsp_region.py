"""BSP-region: connected regions, the 10-px minimum, and Kruskal-order absorption."""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter, label

from agent.mapping.grid import Grid
from agent.mapping.representations.bsp_region import BspRegionSettings, build_bsp_region, kruskal_regions

N = 64
GRID = Grid(origin_m=(0.0, 0.0), cell_m=1.0, shape=(N, N))


def _n_components(index_map: np.ndarray) -> int:
    return sum(label(index_map == i)[1] for i in range(int(index_map.max()) + 1))


def test_regions_are_connected_and_at_least_ten_cells() -> None:
    rng = np.random.default_rng(0)
    mean = gaussian_filter(rng.random((N, N)), 3.0)
    mean = 0.6 * (mean - mean.min()) / np.ptp(mean)
    part = build_bsp_region(GRID, mean, None)
    assert BspRegionSettings().min_region_px == 10
    assert np.bincount(part.index_map.ravel()).min() >= 10
    assert _n_components(part.index_map) == part.n_leaves  # 4-connected, one piece each


def test_small_blob_is_absorbed_into_its_closest_neighbour() -> None:
    """A 3-cell spike on a two-level map joins the level it differs from least."""
    mean = np.zeros((N, N))
    mean[:, N // 2 :] = 0.5
    mean[10, 20:23] = 0.4  # inside the 0.0 half, closer in value to 0.5 but not adjacent to it
    mean[40, 30:33] = 0.45  # touches the 0.5 half (column 32), 0.05 from it
    part = build_bsp_region(GRID, mean, None)
    assert part.n_leaves == 2
    assert part.index_map[10, 21] == part.index_map[0, 0]
    assert part.index_map[40, 31] == part.index_map[0, N - 1]


def test_range_allowance_controls_the_number_of_regions() -> None:
    ramp = np.tile(np.linspace(0.0, 1.0, N), (N, 1))
    counts = [build_bsp_region(GRID, ramp, None, BspRegionSettings(mean_range=r)).n_leaves for r in (0.5, 0.2, 0.05)]
    # a ramp of 1.0 cut into pieces of range ≤ r: about 1/r bands (Kruskal chaining alone would give one)
    assert counts[0] <= 3 and counts[0] < counts[1] < counts[2]
    assert 15 <= counts[2] <= 40


def _reference_kruskal(values: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Textbook constrained Kruskal: every 4-adjacency edge in weight order, union-find."""
    ny, nx = shape
    edges = [(i * nx + j, i * nx + j + 1) for i in range(ny) for j in range(nx - 1)]
    edges += [(i * nx + j, (i + 1) * nx + j) for i in range(ny - 1) for j in range(nx)]
    w = [max(abs(c[p] - c[q]) for c in values) for p, q in edges]
    parent = list(range(ny * nx))
    hi = [list(c) for c in values]
    lo = [list(c) for c in values]

    def find(x: int) -> int:
        while parent[x] != x:
            x = parent[x]
        return x

    for k in sorted(range(len(edges)), key=lambda k: w[k]):
        x, y = find(edges[k][0]), find(edges[k][1])
        if x == y:
            continue
        if all(max(h[x], h[y]) - min(m[x], m[y]) <= 1.0 for h, m in zip(hi, lo)):
            parent[y] = x
            for h, m in zip(hi, lo):
                h[x], m[x] = max(h[x], h[y]), min(m[x], m[y])
    return np.array([find(i) for i in range(ny * nx)])


def _same_partition(p: np.ndarray, q: np.ndarray) -> bool:
    pairs = np.unique(np.stack([p.ravel(), q.ravel()], axis=1), axis=0)
    return pairs.shape[0] == np.unique(p).size == np.unique(q).size


def test_fast_kruskal_matches_the_textbook_one() -> None:
    rng = np.random.default_rng(3)
    shape = (24, 30)
    for channels in (1, 2):
        values = np.stack([gaussian_filter(rng.random(shape), 2.0).ravel() * s for s in (12.0, 6.0)[:channels]])
        fast, _ = kruskal_regions(values, shape)
        ref = _reference_kruskal(values, shape)
        assert 5 < np.unique(ref).size < 300
        assert _same_partition(fast, ref)
