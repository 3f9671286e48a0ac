import numpy as np
import pytest

from agent.camera.frame import Footprint
from agent.mapping.grid import Grid
from agent.planning.coverage import CoverageMask
from agent.planning.lawnmower import lawnmower_waypoints

GRID = Grid(origin_m=(0.0, 0.0), cell_m=0.5, shape=(128, 128))  # 64 m a side
SIDE_M = 4.15  # the footprint at 7 m and 33°


def _strip(angle_deg: float, length_m: float = 50.0, width_m: float = 16.0) -> np.ndarray:
    t = np.radians(angle_deg)
    along = np.array([np.cos(t), np.sin(t)])
    across = np.array([-along[1], along[0]])
    d = GRID.centers_m() - 32.0
    inside = (np.abs(d @ along) <= length_m / 2) & (np.abs(d @ across) <= width_m / 2)
    return inside.reshape(GRID.shape)


def _seen_fraction(mask: np.ndarray, waypoints: np.ndarray, side_m: float = SIDE_M) -> float:
    cov = CoverageMask.empty(GRID)
    for x, y in waypoints:
        cov = cov.mark(Footprint(center_x_m=float(x), center_y_m=float(y), side_m=side_m))
    return cov.seen_fraction(mask)


def _inside(mask: np.ndarray, waypoints: np.ndarray) -> bool:
    iy, ix = GRID.cell_of(waypoints)
    return bool(mask[iy, ix].all())


def test_rectangle_is_covered_by_alternating_lanes_along_its_long_axis():
    mask = np.zeros(GRID.shape, dtype=bool)
    mask[20:52, 8:120] = True  # 56 m east-west by 16 m north-south
    wp = lawnmower_waypoints(GRID, mask, footprint_side_m=SIDE_M, start_m=np.array([0.0, 0.0]))
    assert _inside(mask, wp)
    assert _seen_fraction(mask, wp) >= 0.95
    lanes_y = np.unique(np.round(wp[:, 1], 6))
    assert lanes_y.size == 4  # ceil(16 / 4.15) lanes, each running east-west
    np.testing.assert_allclose(np.diff(lanes_y), SIDE_M)
    # First frame half a footprint inside the south-west corner, the nearest lane end to (0, 0).
    np.testing.assert_allclose(wp[0], [4.0 + SIDE_M / 2, 10.0 + (16.0 - 4 * SIDE_M) / 2 + SIDE_M / 2])
    first_lane = wp[np.isclose(wp[:, 1], lanes_y[0])]
    second_lane = wp[np.isclose(wp[:, 1], lanes_y[1])]
    assert np.all(np.diff(first_lane[:, 0]) > 0) and np.all(np.diff(second_lane[:, 0]) < 0)
    assert np.all(np.diff(first_lane[:, 0]) <= SIDE_M + 1e-9)
    assert first_lane[-1, 0] == pytest.approx(60.0 - SIDE_M / 2)


@pytest.mark.parametrize("angle_deg", [42.0, 17.0, 90.0])
def test_rotated_strip_is_covered_and_waypoints_stay_inside(angle_deg):
    mask = _strip(angle_deg)
    wp = lawnmower_waypoints(GRID, mask, footprint_side_m=SIDE_M, start_m=np.array([64.0, 64.0]))
    assert _inside(mask, wp)
    assert _seen_fraction(mask, wp) >= 0.95
    # Consecutive frames within a lane step along the long axis.
    t = np.radians(angle_deg)
    steps = np.diff(wp, axis=0)
    along = np.abs(steps @ np.array([np.cos(t), np.sin(t)]))
    across = np.abs(steps @ np.array([-np.sin(t), np.cos(t)]))
    assert np.mean(along > 3 * across) > 0.7
    # The route starts at the lane end nearest the start point.
    ends = np.linalg.norm(wp - [64.0, 64.0], axis=1)
    assert ends[0] <= ends[-1]


def test_literal_spacing_uses_fewer_frames_but_leaves_gaps_on_a_tilted_field():
    mask = _strip(42.0)
    wp = lawnmower_waypoints(GRID, mask, footprint_side_m=SIDE_M)
    literal = lawnmower_waypoints(GRID, mask, footprint_side_m=SIDE_M, literal_spacing=True)
    assert literal.shape[0] < wp.shape[0]
    assert _inside(mask, literal)
    assert _seen_fraction(mask, literal) < _seen_fraction(mask, wp)
    rect = np.zeros(GRID.shape, dtype=bool)
    rect[10:40, 10:100] = True
    np.testing.assert_allclose(
        lawnmower_waypoints(GRID, rect, footprint_side_m=SIDE_M, literal_spacing=True),
        lawnmower_waypoints(GRID, rect, footprint_side_m=SIDE_M),
    )


def test_overlap_narrows_the_lane_spacing():
    mask = np.zeros(GRID.shape, dtype=bool)
    mask[20:52, 8:120] = True
    wp = lawnmower_waypoints(GRID, mask, footprint_side_m=SIDE_M, overlap=0.5)
    lanes_y = np.unique(np.round(wp[:, 1], 6))
    np.testing.assert_allclose(np.diff(lanes_y), SIDE_M / 2)
    assert lanes_y.size == 8


def test_small_field_and_errors():
    mask = np.zeros(GRID.shape, dtype=bool)
    mask[60:62, 60:62] = True  # 1 m square: one frame in its middle
    np.testing.assert_allclose(lawnmower_waypoints(GRID, mask, footprint_side_m=SIDE_M), [[30.5, 30.5]])
    with pytest.raises(ValueError, match="overlap"):
        lawnmower_waypoints(GRID, mask, footprint_side_m=SIDE_M, overlap=1.0)
    with pytest.raises(ValueError, match="footprint_side_m"):
        lawnmower_waypoints(GRID, mask, footprint_side_m=0.0)
    with pytest.raises(ValueError, match="empty"):
        lawnmower_waypoints(GRID, np.zeros(GRID.shape, dtype=bool), footprint_side_m=SIDE_M)
    with pytest.raises(ValueError, match="field_mask of shape"):
        lawnmower_waypoints(GRID, np.ones((4, 4), bool), footprint_side_m=SIDE_M)
