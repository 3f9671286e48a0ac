"""Wedgelet and BSP-LSE: the line search, the trees' rules, and straight edges against the quadtree."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from agent.mapping.grid import Grid
from agent.mapping.representations import wedgelet
from agent.mapping.representations.bsp_lse import BspLseSettings, build_bsp_lse, leaves_from_lines
from agent.mapping.representations.homogeneity import group_error, scaled_channels
from agent.mapping.representations.lines import LineSearch, far_side, pixel_xy, two_piece_sse_bound
from agent.mapping.representations.wedgelet import (
    WedgeletSettings,
    build_wedgelet,
    leaves_from_descriptor,
)

N = 64
GRID = Grid(origin_m=(0.0, 0.0), cell_m=1.0, shape=(N, N))


def _oblique_edge(angle_rad: float) -> np.ndarray:
    yy, xx = np.mgrid[0:N, 0:N] + 0.5
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.where(xx * c + yy * s > 0.45 * N * (c + s), 0.8, 0.1)


def _smooth(seed: int) -> np.ndarray:
    m = gaussian_filter(np.random.default_rng(seed).random((N, N)), 4.0)
    return 0.6 * (m - m.min()) / np.ptp(m)


def test_line_search_finds_the_brute_force_best_cut() -> None:
    rng = np.random.default_rng(0)
    shape = (10, 12)
    xy = pixel_xy(shape)
    vals = rng.normal(size=(2, xy.shape[0]))
    angles = np.arange(6) * np.pi / 6
    group = np.asarray(rng.integers(0, 3, size=xy.shape[0]))
    pix = np.flatnonzero(group >= 0)
    cuts = LineSearch(xy, vals, angles).best(pix, group, 3)
    for g in range(3):
        members = np.flatnonzero(group == g)
        best = np.inf
        for a in angles:
            p = xy[members, 0] * np.cos(a) + xy[members, 1] * np.sin(a)
            levels = np.unique(np.round(p, 9))
            for rho in 0.5 * (levels[1:] + levels[:-1]):
                side = p > rho
                sse = sum(
                    np.sum((v[side] - v[side].mean()) ** 2) + np.sum((v[~side] - v[~side].mean()) ** 2)
                    for v in vals[:, members]
                )
                best = min(best, sse)
        assert cuts.sse[g] == pytest.approx(best, rel=1e-9)
        side = far_side(
            xy[members],
            np.full(members.size, cuts.cos[g]),
            np.full(members.size, cuts.sin[g]),
            np.full(members.size, cuts.rho_px[g]),
        )
        got = sum(
            np.sum((v[side] - v[side].mean()) ** 2) + np.sum((v[~side] - v[~side].mean()) ** 2)
            for v in vals[:, members]
        )
        assert got == pytest.approx(cuts.sse[g], rel=1e-9)


@pytest.mark.parametrize("build", [build_wedgelet, build_bsp_lse])
@pytest.mark.parametrize("angle_rad", [0.35, 0.6, 1.0])
def test_oblique_edge_beats_a_quadtree_with_at_least_as_many_leaves(build, angle_rad: float) -> None:
    """Against the shallowest quadtree that has at least as many leaves, the error is lower."""
    from agent.mapping.representations.quadtree import QuadtreeSettings, build_quadtree

    edge = _oblique_edge(angle_rad)
    part = build(GRID, edge, None)
    mse = float(np.mean((part.render() - edge) ** 2))
    for depth in range(1, 7):
        quad = build_quadtree(GRID, edge, None, QuadtreeSettings(max_depth=depth))
        if quad.n_leaves >= part.n_leaves:
            break
    assert quad.n_leaves >= part.n_leaves
    quad_mse = float(np.mean((quad.render() - edge) ** 2))
    assert mse < quad_mse
    assert mse < 1e-4  # the edge is captured up to a few cells


def test_bsp_lse_descriptor_redraws_the_index_map_and_respects_depth() -> None:
    mean = _smooth(1)
    part = build_bsp_lse(GRID, mean, None)
    d = part.descriptor
    assert d is not None
    assert d["lines"].shape == (part.n_leaves - 1, 3) and d["lines"].dtype == np.float32
    np.testing.assert_array_equal(leaves_from_lines(GRID.shape, d["lines"], d["parent"]), part.index_map)
    assert part.n_leaves <= 2**9 and d["depth"].max() <= 9
    # a leaf short of the maximum depth is homogeneous
    chans = scaled_channels(mean, None, 2e-4, None).reshape(1, -1)
    _, mse = group_error(chans, part.index_map.ravel(), part.n_leaves)
    assert np.all((mse <= 1.0) | (d["depth"] == 9))
    shallow = build_bsp_lse(GRID, mean, None, BspLseSettings(max_depth=3))
    assert shallow.n_leaves == 8  # a smooth map keeps splitting every region


def test_wedgelet_descriptor_redraws_the_index_map_and_leaves_are_homogeneous() -> None:
    for mean in (_smooth(2), _oblique_edge(0.6)):
        part = build_wedgelet(GRID, mean, None)
        d = part.descriptor
        assert d is not None
        np.testing.assert_array_equal(leaves_from_descriptor(GRID.shape, d["square"], d["line"]), part.index_map)
        chans = scaled_channels(mean, None, 2e-4, None).reshape(1, -1)
        count, mse = group_error(chans, part.index_map.ravel(), part.n_leaves)
        smallest = d["square"][:, 0] == np.log2(N // WedgeletSettings().min_side_px)
        wedge = d["line"][:, 3] >= 0
        # a square leaf is homogeneous unless it has the smallest side
        assert np.all((mse <= 1.0) | smallest | wedge)
        # the two halves of a wedge (consecutive leaves, halves 0 and 1) meet it together
        first = np.flatnonzero(wedge & (d["line"][:, 3] == 0))
        np.testing.assert_array_equal(d["line"][first + 1, 3], 1.0)
        np.testing.assert_array_equal(d["square"][first + 1], d["square"][first])
        joint = (mse[first] * count[first] + mse[first + 1] * count[first + 1]) / (count[first] + count[first + 1])
        assert np.all(joint <= 1.0 + 1e-9)
        assert np.all(d["square"][wedge][:, 0] <= np.log2(N // WedgeletSettings().min_wedge_side_px))
        if mean.max() == 0.8:
            assert np.any(wedge)


def test_wedgelet_single_straight_edge_is_one_wedge_when_the_angle_is_sampled() -> None:
    angle = 3 * np.pi / 24  # one of the 24 sampled orientations
    yy, xx = np.mgrid[0:N, 0:N] + 0.5
    edge = np.where(xx * np.cos(angle) + yy * np.sin(angle) > 30.0, 0.9, 0.2)
    part = build_wedgelet(GRID, edge, None)
    assert part.n_leaves == 2
    np.testing.assert_array_equal(part.render(), edge)


def test_two_piece_bound_is_the_best_value_split_and_below_every_line() -> None:
    rng = np.random.default_rng(4)
    shape = (12, 14)
    xy = pixel_xy(shape)
    vals = rng.normal(size=(2, xy.shape[0]))
    group = np.asarray(rng.integers(0, 4, size=xy.shape[0]))
    bound = two_piece_sse_bound(vals, group, 5)
    assert bound[4] == 0.0  # an empty group
    cuts = LineSearch(xy, vals, np.arange(12) * np.pi / 12).best(np.arange(xy.shape[0]), group, 5)
    for g in range(4):
        total = 0.0
        for chan in vals[:, group == g]:
            v = np.sort(chan)
            total += min(
                np.sum((v[:k] - v[:k].mean()) ** 2) + np.sum((v[k:] - v[k:].mean()) ** 2) for k in range(1, v.size)
            )
        assert bound[g] == pytest.approx(total)
        assert bound[g] <= cuts.sse[g] + 1e-9


def test_wedgelet_skips_hopeless_searches_without_changing_the_partition(monkeypatch) -> None:
    mean, var = _smooth(7), gaussian_filter(np.random.default_rng(8).random((N, N)), 6.0)
    mean = mean + _oblique_edge(0.6) * 0.5
    fast = [build_wedgelet(GRID, mean, v) for v in (None, var)]
    monkeypatch.setattr(wedgelet, "_BOUND_MARGIN", np.inf)  # every square searched
    for part, v in zip(fast, (None, var)):
        slow = build_wedgelet(GRID, mean, v)
        pairs = np.unique(np.stack([part.index_map.ravel(), slow.index_map.ravel()]), axis=1)
        assert pairs.shape[1] == part.n_leaves == slow.n_leaves > 10
