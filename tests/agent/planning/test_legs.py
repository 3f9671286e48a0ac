import numpy as np
import pytest

from agent.mapping import threads
from agent.mapping.grid import Grid
from agent.planning.ipp import ROUTE_MAX_TILES, WeedObjective, weed_plan
from agent.planning.legs import MAX_SAMPLES, SAMPLES_PER_TILE, along_legs
from agent.planning.weed_gain import GainMap, WeedGainSettings, rate, tile_centres, tile_counts

GRID = Grid(origin_m=(0.0, 0.0), cell_m=1.0, shape=(20, 20))  # 5 x 5 tiles of 4 m


def test_a_leg_counts_each_open_tile_it_crosses_once_and_starts_at_the_first():
    tiles = tile_centres(GRID, 4.0)
    gain = np.arange(tiles.shape[0], dtype=float)
    is_open = np.ones(tiles.shape[0], bool)
    is_open[1] = False  # the tile east of the start has been seen
    start = np.array([2.0, 2.0])  # tile 0
    goals = np.array([[18.0, 2.0], [2.0, 18.0], [18.0, 18.0]])
    leg = along_legs(start, goals, gain, is_open, GRID, 4.0)
    assert leg.gain.tolist() == [2 + 3 + 4, 5 + 10 + 15 + 20, 6 + 12 + 18 + 24]  # tile 0 is open too
    assert leg.gain[0] == pytest.approx(9.0)
    assert leg.n_tiles.tolist() == [4, 5, 5]
    assert leg.first.tolist() == [0, 0, 0]
    is_open[0] = False  # the vehicle's own tile is not a goal
    leg = along_legs(start, goals, gain, is_open, GRID, 4.0)
    assert leg.first.tolist() == [2, 5, 6] and leg.n_tiles.tolist() == [3, 4, 4]
    assert along_legs(start, np.zeros((0, 2)), gain, is_open, GRID, 4.0).gain.shape == (0,)
    with pytest.raises(ValueError, match="one shape"):
        along_legs(start, goals, gain, is_open[:3], GRID, 4.0)


def test_a_far_rich_stretch_beyond_the_route_is_reached_as_a_leg_that_frames_the_way_there():
    """A strip of 200 tiles: the route holds the 192 nearest, the weed lies in the last few.
    A hop straight there gains less per second than the route's first tiles; flown as a leg that
    frames every tile on the way it gains more, and the vehicle goes to the first of them."""
    grid = Grid(origin_m=(0.0, 0.0), cell_m=1.0, shape=(4, 800))
    mean = np.zeros(grid.shape)
    mean[:, 772:] = 1.0  # 16 m² of weed in each of the last 7 tiles
    settings = WeedGainSettings(kappa=0.0, floor=0.01, frame_s=1.0)
    g = GainMap.build(grid, mean, np.zeros(grid.shape), np.ones(grid.shape, bool), settings)
    weed = WeedObjective(gain=g, footprint_side_m=4.0, speed_m_s=2.0, settings=settings, grid=grid, tile_m=4.0)
    here = np.array([2.0, 2.0])
    plan = weed_plan(here, np.zeros((0, 2)), np.zeros((0, 4), dtype=int), 0, weed)
    assert plan.route_m.shape == (ROUTE_MAX_TILES, 2)
    assert np.allclose(plan.path_m, [here, (6.0, 2.0), plan.path_m[-1]])
    assert plan.path_m[-1][0] > 4.0 * ROUTE_MAX_TILES  # the goal lies beyond the route's tiles
    n = int(plan.path_m[-1][0] // 4.0)  # tiles 1 .. n framed on the way
    gain = 7 * 16.0 * 1.01 + (n - 7) * 0.16
    assert plan.gain_m2 == pytest.approx(gain)
    assert plan.utility == pytest.approx(rate(gain, plan.path_m[-1][0] - 2.0, n, 2.0, 1.0))


def _legs_by_samples(start, goals, tile_gain, is_open, grid, pitch_m):
    """The legs read the plain way: every sample's column and row ``floor(a + s·b)`` (``a`` the
    start, ``b`` the leg, in tiles from the grid's corner), -1 off the tiles, a tile counted where
    the sampled tile changes (the reference ``along_legs`` must equal, to the bit)."""
    pitch = np.broadcast_to(np.asarray(pitch_m, dtype=float), (2,))
    side = float(np.min(pitch))
    longest = float(np.max(np.hypot(*(goals - start).T)))
    k = int(np.clip(np.ceil(longest / side * SAMPLES_PER_TILE), 1, MAX_SAMPLES)) + 1
    s = np.linspace(0.0, 1.0, k)
    nx, ny = tile_counts(grid, pitch_m)
    a = (start - np.asarray(grid.origin_m)) / pitch
    b = (goals - start) / pitch
    cr = np.floor(a + s[None, :, None] * b[:, None, :])
    cr[:, -1] = np.floor(a + b)
    inside = (cr[..., 0] >= 0) & (cr[..., 0] < nx) & (cr[..., 1] >= 0) & (cr[..., 1] < ny)
    idx = np.where(inside, cr[..., 1] * nx + cr[..., 0], -1).astype(np.intp)
    fresh = np.ones(idx.shape, dtype=bool)
    fresh[:, 1:] = idx[:, 1:] != idx[:, :-1]
    safe = np.where(idx >= 0, idx, 0)
    take = fresh & (idx >= 0) & is_open[safe]
    rows = np.arange(goals.shape[0])
    at = np.argmax(take, axis=1)
    first = np.where(take[rows, at], idx[rows, at], -1)
    return np.where(take, tile_gain[safe], 0.0).sum(axis=1), take.sum(axis=1), first


@pytest.mark.parametrize("seed", range(40))
def test_legs_equal_the_tiles_read_sample_by_sample_on_random_fields(seed):
    rng = np.random.default_rng(seed)
    cell = rng.uniform(0.3, 2.0)
    grid = Grid(origin_m=tuple(rng.uniform(-50, 50, 2)), cell_m=cell, shape=tuple(rng.integers(5, 80, 2)))
    pitch = tuple(rng.uniform(1.0, 6.0, 2)) if seed % 2 else float(rng.uniform(1.0, 6.0))
    tiles = tile_centres(grid, pitch)
    gain = rng.uniform(0.0, 3.0, tiles.shape[0])
    is_open = rng.random(tiles.shape[0]) < 0.7
    low = np.asarray(grid.origin_m) - 10.0
    high = low + np.array([grid.nx, grid.ny]) * cell + 20.0
    start = rng.uniform(low, high)  # on the tiles or off them
    n = int(rng.integers(1, 600))  # more goals than one block
    goals = tiles[rng.integers(0, tiles.shape[0], n)] if seed % 3 else rng.uniform(low, high, (n, 2))
    leg = along_legs(start, goals, gain, is_open, grid, pitch)
    gain_ref, count_ref, first_ref = _legs_by_samples(start, goals, gain, is_open, grid, pitch)
    assert np.array_equal(leg.gain, gain_ref)
    assert np.array_equal(leg.n_tiles, count_ref)
    assert np.array_equal(leg.first, first_ref)
    with threads.compute_threads(2):  # the blocks of legs over two threads: the same legs
        two = along_legs(start, goals, gain, is_open, grid, pitch)
    assert np.array_equal(two.gain, leg.gain) and np.array_equal(two.n_tiles, leg.n_tiles)
    assert np.array_equal(two.first, leg.first)
