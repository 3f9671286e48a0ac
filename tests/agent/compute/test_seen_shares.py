"""The weed the frames saw, cell by cell: a frame's pixels binned into the grid's cells hold the
cells' own weed shares, a georeferenced frame's lattice agrees with them, the journal's record
of a block reads back, and the zones' map is the seen share where a frame looked, the GP's mean
elsewhere."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.camera.frame import Footprint, Frame
from agent.compute.seen_shares import CellBlock, SeenShares, cells_from_record, cells_record, frame_cells
from agent.mapping.grid import Grid

GSD_M = 0.01
GRID = Grid((0.0, 0.0), 0.5, (40, 40))  # 20 x 20 m of 0.5 m cells


def _field(seed: int) -> np.ndarray:
    """A 20 x 20 m field of 1 cm pixels (row 0 south), weed in blobs of a few pixels."""
    rng = np.random.default_rng(seed)
    return rng.random((2000, 2000)) < rng.random((20, 20)).repeat(100, 0).repeat(100, 1) * 0.4


def _frame(field: np.ndarray, x0_px: int, y0_px: int, side_px: int, *, corners: bool = False) -> Frame:
    """The frame over the field's pixels [y0, y0 + side) x [x0, x0 + side), row 0 north."""
    window = field[y0_px : y0_px + side_px, x0_px : x0_px + side_px][::-1]
    image = np.zeros((*window.shape, 3), dtype=np.uint8)
    image[window, 0] = 255
    side_m = side_px * GSD_M
    cx, cy = (x0_px + side_px / 2) * GSD_M, (y0_px + side_px / 2) * GSD_M
    fp = Footprint(cx, cy, side_m)
    if corners:
        x_min, x_max, y_min, y_max = fp.bounds_m
        fp = Footprint(cx, cy, side_m, corners_m=((x_min, y_max), (x_max, y_max), (x_max, y_min), (x_min, y_min)))
    return Frame(image, fp, time_s=0.0)


def _cell_truth(field: np.ndarray) -> np.ndarray:
    return field.reshape(40, 50, 40, 50).mean(axis=(1, 3))


def test_a_frame_on_the_cells_edges_holds_each_cells_own_weed_share() -> None:
    field = _field(1)
    frame = _frame(field, 300, 450, 400)  # 3.0 .. 7.0 m east, 4.5 .. 8.5 m north: 8 x 8 whole cells
    block = frame_cells(frame, GRID)
    assert block is not None and (block.row, block.col) == (9, 6) and block.shape == (8, 8)
    np.testing.assert_allclose(block.seen_m2, 0.25)
    np.testing.assert_allclose(block.weed_m2 / block.seen_m2, _cell_truth(field)[9:17, 6:14], atol=1e-12)


def test_a_frame_across_cells_counts_the_part_of_each_it_shows() -> None:
    field = _field(2)
    frame = _frame(field, 1225, 610, 415)  # 12.25 .. 16.40 m east, 6.10 .. 10.25 m north
    block = frame_cells(frame, GRID)
    assert block is not None
    # it covers the 1/8 m sub-cells whose centre it holds: 12.25 .. 16.375 m east, 6.125 .. 10.25 m north
    assert block.seen_m2.sum() == pytest.approx(4.125**2, rel=1e-3)  # to a row of pixels
    assert block.weed_m2.sum() == pytest.approx(field[612:1025, 1225:1637].sum() * GSD_M**2, rel=0.02)
    assert block.shape == (9, 9) and (block.seen_m2 < 0.25 - 1e-9).sum() == 32  # the ring of part cells
    inner = (slice(1, 8), slice(1, 8))
    np.testing.assert_allclose(block.weed_m2[inner] / 0.25, _cell_truth(field)[13:20, 25:32], atol=1e-12)


def test_ground_a_frame_before_covered_is_not_counted_again() -> None:
    field = _field(5)
    grid_shares = SeenShares.empty(GRID)
    first = _frame(field, 300, 450, 400)
    block = frame_cells(first, GRID, grid_shares.covered)
    assert block is not None
    shares = grid_shares.add(block, first.footprint)
    again = frame_cells(first, GRID, shares.covered)
    assert again is not None and again.seen_px.sum() == 0  # nothing new
    shifted = _frame(field, 500, 450, 400)  # half of it new
    more = frame_cells(shifted, GRID, shares.covered)
    assert more is not None and more.seen_m2.sum() == pytest.approx(2.0 * 4.0)
    shares = shares.add(more, shifted.footprint)
    covered = shares.cover > 0
    assert covered.sum() == 8 * 12 and np.all(shares.cover[covered] == 1.0)
    np.testing.assert_allclose(shares.share[covered], _cell_truth(field)[covered], atol=1e-12)


def test_a_frame_half_off_the_grid_counts_only_the_ground_on_it() -> None:
    field = np.ones((2000, 2000), dtype=bool)
    frame = Frame(np.full((400, 400, 3), (255, 0, 0), dtype=np.uint8), Footprint(-1.0, 10.0, 4.0), time_s=0.0)
    block = frame_cells(frame, GRID)
    assert block is not None and block.col == 0 and block.seen_m2.sum() == pytest.approx(1.0 * 4.0)
    assert np.array_equal(block.weed_m2, block.seen_m2)
    assert frame_cells(Frame(frame.image, Footprint(-5.0, 10.0, 4.0), time_s=0.0), GRID) is None
    del field


def test_a_georeferenced_frame_agrees_with_the_square_it_covers() -> None:
    field = _field(3)
    plain = frame_cells(_frame(field, 300, 450, 400), GRID)
    georef = frame_cells(_frame(field, 300, 450, 400, corners=True), GRID)
    assert plain is not None and georef is not None and georef.shape == plain.shape
    assert georef.seen_m2.sum() == pytest.approx(plain.seen_m2.sum())
    np.testing.assert_allclose(georef.seen_m2, plain.seen_m2, rtol=0.05)
    np.testing.assert_allclose(georef.weed_m2 / georef.seen_m2, plain.weed_m2 / plain.seen_m2, atol=0.05)


def test_the_journals_record_of_a_block_reads_back() -> None:
    block = frame_cells(_frame(_field(4), 1225, 610, 415), GRID)
    assert block is not None
    back = cells_from_record(cells_record(block))
    assert (back.row, back.col) == (block.row, block.col)
    assert np.array_equal(back.seen_px, block.seen_px) and np.array_equal(back.weed_px, block.weed_px)
    assert back.px_m2 == block.px_m2


def test_a_block_with_more_weed_than_ground_is_refused() -> None:
    with pytest.raises(ValueError, match="0 <= weed_px <= seen_px"):
        CellBlock(0, 0, np.full((2, 2), 3), np.full((2, 2), 2), 1e-4)
    with pytest.raises(ValueError, match="as integers"):
        CellBlock(0, 0, np.full((2, 2), 0.3), np.full((2, 2), 2.0), 1e-4)
    with pytest.raises(ValueError, match="does not fit"):
        SeenShares.empty(GRID).add(
            CellBlock(39, 39, np.zeros((2, 2), int), np.zeros((2, 2), int), 1e-4), Footprint(19.9, 19.9, 1.0)
        )


@settings(max_examples=40, deadline=None)
@given(quarters=st.integers(0, 4), share=st.floats(0.0, 1.0), mean=st.floats(-0.2, 1.2), frames=st.integers(1, 3))
def test_the_zones_map_is_the_seen_share_over_the_covered_part_and_the_mean_over_the_rest(
    quarters: int, share: float, mean: float, frames: int
) -> None:
    """``frames`` frames over the same west ``quarters``/4 of a cell: that part counts once."""
    grid = Grid((0.0, 0.0), 0.5, (2, 2))
    width_m = quarters * 0.125
    seen = np.full((1, 1), quarters * 625)  # 1 cm pixels: 2500 to a cell
    weed = np.round(seen * share).astype(np.int64)
    footprint = Footprint(width_m / 2, 0.75, max(width_m, 1e-3))  # the cell at row 1, col 0
    footprint = Footprint(width_m / 2, 0.75, 0.5) if quarters == 4 else footprint
    shares = SeenShares.empty(grid)
    for _ in range(frames):
        shares = shares.add(CellBlock(1, 0, weed, seen, 1e-4), _strip(width_m))
    zones = shares.zones_map(np.full(grid.shape, mean))
    c = quarters / 4
    s = weed[0, 0] / seen[0, 0] if seen[0, 0] else 0.0
    assert shares.cover[1, 0] == pytest.approx(c)
    assert zones[1, 0] == pytest.approx(c * s + (1 - c) * mean, abs=1e-12)
    assert zones[0, 0] == zones[0, 1] == zones[1, 1] == pytest.approx(mean)  # no frame looked there
    del footprint


def _strip(width_m: float) -> Footprint:
    """A georeferenced footprint over x in [0, width_m], y in [0.5, 1.0] (cell row 1, col 0)."""
    w = max(width_m, 1e-6)
    return Footprint(w / 2, 0.75, 0.5, corners_m=((0.0, 1.0), (w, 1.0), (w, 0.5), (0.0, 0.5)))


def test_two_frames_over_the_same_ground_count_it_once_and_two_halves_make_a_whole() -> None:
    grid = Grid((0.0, 0.0), 1.0, (1, 1))
    block = CellBlock(0, 0, np.zeros((1, 1), int), np.full((1, 1), 5000), 1e-4)
    west = Footprint(0.25, 0.5, 0.5)  # a 0.5 m square over the cell's west half, centred on its row
    west = Footprint(0.25, 0.5, 1.0, corners_m=((0.0, 1.0), (0.5, 1.0), (0.5, 0.0), (0.0, 0.0)))
    east = Footprint(0.75, 0.5, 1.0, corners_m=((0.5, 1.0), (1.0, 1.0), (1.0, 0.0), (0.5, 0.0)))
    twice = SeenShares.empty(grid).add(block, west).add(block, west)
    assert twice.cover[0, 0] == pytest.approx(0.5)
    assert twice.add(block, east).cover[0, 0] == pytest.approx(1.0)
    square = SeenShares.empty(grid).add(block, Footprint(0.5, 0.5, 0.5))  # the middle quarter's sub-cells
    assert square.cover[0, 0] == pytest.approx(4 / 16)


def test_a_flown_mission_sees_each_covered_cells_own_weed_share() -> None:
    """The simulated camera's frames, binned into the map's cells over a whole mission: where the
    frames covered a cell, the zones' map holds the truth's weed share of it."""
    import flights

    from sim.prescription import Yardstick

    flown = flights.fly(
        {
            "name": "seen",
            "seed": 2,
            "budget_s": 60.0,
            "field": {"synthetic": {"seed": 2, "size_m": [20.0, 20.0], "n_patches": 3}},
            "gp": {"grid_cells": 32},
        }
    )
    area, truth, state = flown.world.area, flown.world.truth, flown.result.state
    assert truth.gsd_m is not None and state.shares is not None
    cells = Yardstick.build(truth.weed_px, truth.field_px, truth.gsd_m, area.grid, area.field_mask).cell_truth
    full = (state.shares.cover >= 1.0) & area.field_mask
    assert full.sum() >= 50 and cells[full].max() > 0.05  # weed among them
    seen = state.zones_map(area)[full]
    # the frames' pixels are the truth's, resampled: each cell's share to within a pixel's row or so
    assert np.abs(seen - cells[full]).max() < 0.025
    assert np.abs(state.mean_map(area)[full] - cells[full]).mean() > 2 * np.abs(seen - cells[full]).mean()
