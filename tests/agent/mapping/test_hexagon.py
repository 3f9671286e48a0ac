"""Hexagon map: the lattice, the exactly nested aperture-7 hierarchy, and the coarsest-fit rule."""

from __future__ import annotations

from collections import Counter

import numpy as np
from scipy.ndimage import gaussian_filter

from agent.mapping.grid import Grid
from agent.mapping.representations.hexagon import (
    HexagonSettings,
    build_hexagon,
    hex_round,
    leaves_from_cells,
    rosette_parent,
)

N = 48
GRID = Grid(origin_m=(0.0, 0.0), cell_m=1.0, shape=(N, N))


def test_hex_round_is_the_nearest_lattice_centre() -> None:
    rng = np.random.default_rng(0)
    pts = rng.uniform(-20, 20, size=(2000, 2))
    q, r = hex_round(pts[:, 0], pts[:, 1])
    qq, rr = np.meshgrid(np.arange(-40, 41), np.arange(-40, 41))
    centres = np.stack([qq.ravel() + rr.ravel() / 2.0, rr.ravel() * np.sqrt(3) / 2.0], axis=1)
    d2 = ((pts[:, None, :] - centres[None, :, :]) ** 2).sum(-1)
    best = d2.argmin(axis=1)
    np.testing.assert_array_equal(q, qq.ravel()[best])
    np.testing.assert_array_equal(r, rr.ravel()[best])


def test_rosettes_are_a_cell_and_its_six_neighbours() -> None:
    q, r = (a.ravel() for a in np.meshgrid(np.arange(-30, 30), np.arange(-30, 30)))
    pq, pr = rosette_parent(q, r)
    # the parent's centre, back in child coordinates (basis (2, 1), (-1, 3))
    cq, cr = 2 * pq - pr, pq + 3 * pr
    hex_dist = (np.abs(q - cq) + np.abs(r - cr) + np.abs(q + r - cq - cr)) // 2
    assert hex_dist.max() == 1
    sizes = Counter(Counter(zip(pq.tolist(), pr.tolist())).values())
    assert sizes.most_common(1)[0][0] == 7  # interior rosettes are complete
    # the next level is again a hexagonal lattice: six neighbouring rosettes, √7 apart
    centres = np.unique(np.stack([cq, cr], axis=1), axis=0)
    xy = np.stack([centres[:, 0] + centres[:, 1] / 2.0, centres[:, 1] * np.sqrt(3) / 2.0], axis=1)
    d = np.sqrt(((xy[:, None] - xy[None]) ** 2).sum(-1))
    d[d == 0] = np.inf
    np.testing.assert_allclose(d.min(axis=1), np.sqrt(7.0))


def test_descriptor_redraws_the_index_map() -> None:
    rng = np.random.default_rng(1)
    mean = gaussian_filter(rng.random((N, N)), 3.0)
    part = build_hexagon(GRID, mean, None)
    d = part.descriptor
    assert d is not None
    drawn = leaves_from_cells(GRID.shape, HexagonSettings().spacing_px, d["level"], d["qr"])
    np.testing.assert_array_equal(drawn, part.index_map)
    assert len(set(d["level"].tolist())) >= 2  # variable resolution


def test_constant_map_takes_only_the_coarsest_cells_and_a_blob_refines() -> None:
    const = build_hexagon(GRID, np.full(GRID.shape, 0.4), None)
    assert const.descriptor is not None
    top = const.descriptor["level"].max()
    assert np.all(const.descriptor["level"] == top) and const.n_leaves <= 4
    blob = np.zeros(GRID.shape)
    blob[20:28, 20:28] = 0.8
    part = build_hexagon(GRID, blob, None)
    assert part.descriptor is not None
    level = part.descriptor["level"][part.index_map]
    assert level[24, 24] < top and level[2, 2] > level[20, 20]  # fine at the edge, coarse far away
