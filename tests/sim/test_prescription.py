"""The common yardstick and the prescription's score, against brute force and against zones drawn
with shapely as the GIS export draws them."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from shapely.geometry import box

from agent.mapping.grid import Grid
from sim.prescription import Yardstick


def _brute_cell_truth(weed: np.ndarray, gsd_m: float, grid: Grid) -> np.ndarray:
    weed_in = np.zeros(grid.shape)
    all_in = np.zeros(grid.shape)
    ox, oy = grid.origin_m
    for r in range(weed.shape[0]):
        for c in range(weed.shape[1]):
            i = int(np.floor(((r + 0.5) * gsd_m - oy) / grid.cell_m))
            j = int(np.floor(((c + 0.5) * gsd_m - ox) / grid.cell_m))
            if 0 <= i < grid.ny and 0 <= j < grid.nx:
                weed_in[i, j] += weed[r, c]
                all_in[i, j] += 1
    return np.where(all_in > 0, weed_in / np.maximum(all_in, 1), 0.0)


def test_cell_truth_is_each_cells_weed_share_by_pixel_centre() -> None:
    rng = np.random.default_rng(3)
    weed = rng.random((47, 61)) < 0.2
    grid = Grid((0.0, 0.0), 0.13, (4, 5))  # cells that do not fall on pixel edges, image past the grid
    y = Yardstick.build(weed, np.ones_like(weed), 0.02, grid, np.ones(grid.shape, bool))
    np.testing.assert_allclose(y.cell_truth, _brute_cell_truth(weed, 0.02, grid))


def test_rmse_is_zero_for_the_truth_and_counts_only_the_cells_that_count() -> None:
    weed = np.zeros((300, 400), bool)
    weed[50:100, 100:150] = True  # a quarter of cell (0, 1)
    cells = np.ones((3, 4), bool)
    cells[2, 3] = False
    y = Yardstick.build(weed, np.ones_like(weed), 0.01, Grid((0.0, 0.0), 1.0, (3, 4)), cells)
    assert y.cell_truth[0, 1] == pytest.approx(0.25)
    assert y.rmse(y.cell_truth) == 0.0
    off = np.zeros((3, 4))
    off[2, 3] = 9.0  # a cell outside the field does not count
    assert y.rmse(off) == pytest.approx(np.sqrt(0.25**2 / 11))


def test_zones_score_recall_and_sprayed_share() -> None:
    weed = np.zeros((400, 400), bool)
    weed[0:100, 0:100] = True  # all of cell (0, 0)
    weed[250:260, 350:360] = True  # a speck in cell (2, 3)
    y = Yardstick.build(weed, np.ones_like(weed), 0.01, Grid((0.0, 0.0), 1.0, (4, 4)), np.ones((4, 4), bool))
    total = 100 * 100 + 10 * 10
    oracle = y.oracle(treat_above=0.05, buffer_m=0.0, min_area_m2=0.0)
    assert oracle.recall_pct == pytest.approx(100.0 * 10_000 / total)  # the speck's cell is 1 % weed
    assert oracle.sprayed_pct == pytest.approx(100.0 / 16)
    low = y.oracle(treat_above=0.005, buffer_m=0.0, min_area_m2=0.0)
    assert low.recall_pct == pytest.approx(100.0) and low.sprayed_pct == pytest.approx(200.0 / 16)
    # a buffer of 0.5 m grows cell (0, 0) to 1.5 x 1.5 m inside the field
    grown = y.oracle(treat_above=0.05, buffer_m=0.5, min_area_m2=0.0)
    assert grown.sprayed_pct == pytest.approx(100.0 * 2.25 / 16)
    # zones under the minimum area are dropped
    assert y.oracle(treat_above=0.05, buffer_m=0.0, min_area_m2=1.5).recall_pct == 0.0
    nothing = y.prescription(np.zeros((4, 4)), treat_above=0.05, buffer_m=0.5, min_area_m2=0.0)
    assert nothing.recall_pct == 0.0 and nothing.sprayed_pct == 0.0


def test_the_least_a_perfect_map_sprays_to_hold_a_share_of_the_weed() -> None:
    weed = np.zeros((400, 400), bool)
    weed[0:100, 0:100] = True  # all of cell (0, 0)
    weed[250:260, 350:360] = True  # a speck in cell (2, 3): 1 % of it, 0.99 % of the weed
    y = Yardstick.build(weed, np.ones_like(weed), 0.01, Grid((0.0, 0.0), 1.0, (4, 4)), np.ones((4, 4), bool))
    # 95 %: cell (0, 0) alone holds it, at treat_above
    held = y.oracle_holding(95.0, treat_above=0.05, buffer_m=0.0, min_area_m2=0.0)
    assert held == y.oracle(treat_above=0.05, buffer_m=0.0, min_area_m2=0.0)
    # 99.5 %: the threshold falls just under the speck's cell, which is sprayed whole
    all_of_it = y.oracle_holding(99.5, treat_above=0.05, buffer_m=0.0, min_area_m2=0.0)
    assert all_of_it.recall_pct == pytest.approx(100.0) and all_of_it.sprayed_pct == pytest.approx(200.0 / 16)
    # with a buffer, the zones are the ones export draws at that threshold
    buffered = y.oracle_holding(99.5, treat_above=0.05, buffer_m=0.5, min_area_m2=0.0)
    assert buffered == y.oracle(treat_above=0.0099, buffer_m=0.5, min_area_m2=0.0)
    # no weed: nothing to hold, nothing sprayed
    none = Yardstick.build(
        np.zeros_like(weed), np.ones_like(weed), 0.01, Grid((0.0, 0.0), 1.0, (4, 4)), np.ones((4, 4), bool)
    )
    assert none.oracle_holding(95.0, treat_above=0.05, buffer_m=0.5, min_area_m2=0.0).sprayed_pct == 0.0


def _squares(mask: np.ndarray, cell_m: float) -> shapely.Geometry:
    rows, cols = np.nonzero(mask)
    return shapely.union_all(
        [box(cell_m * j, cell_m * i, cell_m * (j + 1), cell_m * (i + 1)) for i, j in zip(rows, cols, strict=True)]
    )


def test_the_zones_match_the_exports_drawing() -> None:
    """Cells above the threshold, grown with mitred corners, kept in the field's cells: the sprayed
    area equals shapely's within the scoring raster's block."""
    rng = np.random.default_rng(11)
    grid = Grid((0.0, 0.0), 2.0, (12, 15))
    cells = np.ones(grid.shape, bool)
    cells[:, :2] = False  # the field's cells: the western strip is not field
    cells[9:, 10:] = False
    mean = np.where(rng.random(grid.shape) < 0.15, 0.2, 0.0)
    weed = np.zeros((24 * 20, 30 * 20), bool)  # 5 cm pixels
    y = Yardstick.build(weed, np.ones_like(weed), 0.05, grid, cells)
    for buffer_m in (0.0, 0.5, 1.0):
        zone = y.zones(mean, treat_above=0.05, buffer_m=buffer_m, min_area_m2=0.0)
        above = [
            box(2 * j, 2 * i, 2 * j + 2, 2 * i + 2) for i, j in zip(*np.nonzero(cells & (mean > 0.05)), strict=True)
        ]
        field = shapely.union_all(
            [box(2 * j, 2 * i, 2 * j + 2, 2 * i + 2) for i, j in zip(*np.nonzero(cells), strict=True)]
        )
        drawn = shapely.union_all(above).buffer(buffer_m, join_style="mitre").intersection(field)
        assert zone.sum() * y.block_m**2 == pytest.approx(drawn.area, rel=1e-9)


def test_bad_shapes_are_refused() -> None:
    grid = Grid((0.0, 0.0), 1.0, (2, 2))
    with pytest.raises(ValueError, match="one 2-D shape"):
        Yardstick.build(np.zeros((3, 3), bool), np.zeros((3, 4), bool), 0.5, grid, np.ones((2, 2), bool))
    y = Yardstick.build(np.zeros((4, 4), bool), np.ones((4, 4), bool), 0.5, grid, np.ones((2, 2), bool))
    with pytest.raises(ValueError, match="shape"):
        y.rmse(np.zeros((3, 3)))
