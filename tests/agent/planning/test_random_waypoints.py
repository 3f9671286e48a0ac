import numpy as np
import pytest

from agent.mapping.grid import Grid
from agent.planning.random_waypoints import RandomWaypoints, random_waypoints

GRID = Grid(origin_m=(0.0, 0.0), cell_m=1.0, shape=(40, 40))


def _disc() -> np.ndarray:
    c = GRID.centers_m().reshape(*GRID.shape, 2)
    return np.hypot(c[..., 0] - 20.0, c[..., 1] - 20.0) <= 15.0


def test_waypoints_are_field_cell_centres_spread_over_the_whole_field():
    mask = _disc()
    wp = random_waypoints(GRID, mask, seed=0, n=2000)
    iy, ix = GRID.cell_of(wp)
    assert mask[iy, ix].all()
    np.testing.assert_allclose(wp, GRID.centers_m().reshape(*GRID.shape, 2)[iy, ix])
    # Uniform over the field cells: each quadrant of the disc gets about a quarter.
    quadrant = (wp[:, 0] > 20.0).astype(int) * 2 + (wp[:, 1] > 20.0)
    assert np.all(np.abs(np.bincount(quadrant, minlength=4) / len(wp) - 0.25) < 0.05)


def test_the_route_depends_on_the_seed_and_on_nothing_else():
    mask = _disc()
    a = random_waypoints(GRID, mask, seed=1, n=50)
    np.testing.assert_array_equal(a, random_waypoints(GRID, mask, seed=1, n=50))
    assert not np.array_equal(a, random_waypoints(GRID, mask, seed=2, n=50))


def test_an_interrupted_leg_is_flown_again_and_a_blocked_cell_never_comes_back():
    mask = np.zeros(GRID.shape, dtype=bool)
    mask[10, 10:13] = True  # three cells
    source = RandomWaypoints(GRID, mask, seed=0)
    first = source.next_waypoint((0.0, 0.0))
    source.leg_done(first, arrived=False, moved=True)
    assert source.next_waypoint((5.0, 5.0)) == first
    source.leg_done(first, arrived=False, moved=False)
    later = set()
    for _ in range(100):
        wp = source.next_waypoint((0.0, 0.0))
        later.add(wp)
        source.leg_done(wp, arrived=True, moved=True)
    assert first not in later and len(later) == 2


def test_an_empty_mask_is_refused():
    with pytest.raises(ValueError, match="at least one cell"):
        RandomWaypoints(GRID, np.zeros(GRID.shape, dtype=bool), seed=0)
