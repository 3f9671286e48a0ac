import numpy as np
import pytest

from agent.camera.frame import Footprint
from agent.mapping.grid import Grid
from agent.planning.coverage import CoverageMask

GRID = Grid(origin_m=(0.0, 0.0), cell_m=1.0, shape=(10, 12))


def test_mark_sets_the_cells_whose_centres_lie_in_the_footprint_and_copies():
    empty = CoverageMask.empty(GRID)
    marked = empty.mark(Footprint(center_x_m=4.0, center_y_m=3.0, side_m=4.0))  # x,y in [2, 6] x [1, 5]
    expected = np.zeros((10, 12), dtype=bool)
    expected[1:5, 2:6] = True  # centres 1.5..4.5 and 2.5..5.5
    np.testing.assert_array_equal(marked.seen, expected)
    assert not empty.seen.any()  # the original is unchanged
    again = marked.mark(Footprint(center_x_m=11.5, center_y_m=9.5, side_m=1.0))
    assert again.seen[9, 11] and again.seen.sum() == 17 and marked.seen.sum() == 16
    assert again.seen_fraction(np.ones((10, 12), dtype=bool)) == pytest.approx(17 / 120)


def test_values_at_reads_the_cell_under_each_point_and_zero_off_grid():
    mask = CoverageMask.empty(GRID).mark(Footprint(center_x_m=4.0, center_y_m=3.0, side_m=4.0))
    pts = np.array([[[2.1, 1.1], [5.9, 4.9], [6.1, 3.0]], [[-0.5, 2.0], [3.0, 10.5], [0.5, 0.5]]])
    values = mask.values_at(pts)
    assert values.shape == (2, 3) and values.dtype == float
    np.testing.assert_array_equal(values, [[1.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
    assert mask.values_at(np.array([3.0, 3.0])).shape == ()


def test_rejects_masks_of_the_wrong_shape_or_type():
    with pytest.raises(ValueError, match="shape"):
        CoverageMask(grid=GRID, seen=np.zeros((3, 3), dtype=bool))
    with pytest.raises(ValueError, match="bool"):
        CoverageMask(grid=GRID, seen=np.zeros((10, 12)))
