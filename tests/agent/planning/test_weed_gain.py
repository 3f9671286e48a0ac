from dataclasses import replace

import flights
import numpy as np
import pytest

from agent.camera.frame import Footprint
from agent.config import parse_mission
from agent.mapping import threads
from agent.mapping.grid import Grid
from agent.planning.coverage import CoverageMask
from agent.planning.ipp import ROUTE_MAX_TILES, AltitudeLevel, NothingLeftToSee, WeedObjective, weed_plan
from agent.planning.weed_gain import (
    GainMap,
    WeedGainSettings,
    fitted_pitch_m,
    in_tile,
    rate,
    snap_to_tiles,
    tile_centres,
    tile_index,
)
from agent.stop_reason import StopReason

GRID = Grid(origin_m=(0.0, 0.0), cell_m=1.0, shape=(20, 20))
SETTINGS = WeedGainSettings(kappa=0.0, floor=0.0, frame_s=1.0)


def gain_map(mean, unseen, settings=SETTINGS, var=None):
    return GainMap.build(GRID, mean, np.zeros(GRID.shape) if var is None else var, unseen, settings)


def test_a_footprint_gains_the_expected_weed_on_its_unseen_cells_and_nothing_once_seen():
    rng = np.random.default_rng(0)
    mean = rng.uniform(-0.1, 0.5, GRID.shape)
    unseen = np.ones(GRID.shape, bool)
    unseen[:, :10] = False  # the west half has been seen
    g = gain_map(mean, unseen)
    # a 4 m footprint at (12, 7) covers the cells whose centres lie in [10, 14] x [5, 9]
    expected = np.maximum(mean[5:9, 10:14], 0).sum()
    assert g.footprint_gain(np.array([[12.0, 7.0]]), 4.0)[0] == pytest.approx(expected)
    assert g.footprint_gain(np.array([[5.0, 7.0]]), 4.0)[0] == 0.0  # entirely seen: exactly 0
    assert g.footprint_gain(np.array([[10.0, 7.0]]), 4.0)[0] == pytest.approx(np.maximum(mean[5:9, 10:12], 0).sum())


def test_the_floor_and_the_std_value_ground_no_weed_has_been_seen_on():
    unseen = np.ones(GRID.shape, bool)
    g = gain_map(np.zeros(GRID.shape), unseen, WeedGainSettings(kappa=2.0, floor=0.5), var=np.full(GRID.shape, 0.04))
    assert g.footprint_gain(np.array([[10.0, 10.0]]), 4.0)[0] == pytest.approx(16 * (2.0 * 0.2 + 0.5))


def test_a_path_counts_shared_ground_once():
    g = gain_map(np.full(GRID.shape, 0.1), np.ones(GRID.shape, bool))
    one = g.footprint_gain(np.array([[10.0, 10.0]]), 4.0)[0]
    same = g.path_gain(np.array([[[10.0, 10.0], [10.0, 10.0]]]), 4.0)[0]
    half = g.path_gain(np.array([[[10.0, 10.0], [12.0, 10.0]]]), 4.0)[0]
    apart = g.path_gain(np.array([[[4.0, 4.0], [14.0, 14.0]]]), 4.0)[0]
    assert same == pytest.approx(one)
    assert half == pytest.approx(1.5 * one)
    assert apart == pytest.approx(2 * one)


def test_tiles_cover_the_grid_and_points_snap_to_their_tile():
    tiles = tile_centres(GRID, 3.9)
    assert tiles.shape == (36, 2)  # ceil(20 / 3.9) = 6 per side
    assert np.allclose(tiles[0], (1.95, 1.95)) and tiles.max() > 20 - 3.9
    snapped = snap_to_tiles(np.array([[0.1, 0.1], [4.0, 7.7], [19.9, 0.0]]), GRID, 3.9)
    assert np.allclose(snapped, [[1.95, 1.95], [5.85, 5.85], [21.45, 1.95]])
    # footprints a little larger than a tile, at neighbouring tile centres: every cell whose
    # centre lies in either tile is seen, and nothing beyond the footprints
    seen = CoverageMask.empty(GRID)
    for centre in ((5.85, 5.85), (9.75, 5.85)):
        seen = seen.mark(Footprint(centre[0], centre[1], 3.9 + 0.1))
    assert seen.seen[4:8, 4:12].all() and int(seen.seen.sum()) == 4 * 8


def objective(gain, local="route"):
    return WeedObjective(
        gain=gain, footprint_side_m=4.0, speed_m_s=2.0, settings=SETTINGS, grid=GRID, tile_m=4.0, local=local
    )


@pytest.mark.parametrize("local", ["route", "paths"])
def test_when_the_neighbourhood_is_seen_the_plan_hops_to_the_best_ground_anywhere(local):
    mean = np.zeros(GRID.shape)
    mean[16:19, 16:19] = 0.3  # weed far to the north-east
    unseen = np.zeros(GRID.shape, bool)
    unseen[14:, 14:] = True
    nodes = np.array([[3.0, 3.0], [5.0, 3.0], [3.0, 5.0]])  # the local graph: all on seen ground
    plan = weed_plan(
        np.array([2.0, 2.0]), nodes, np.array([[1, 2], [2, 1]]), 3, objective(gain_map(mean, unseen), local)
    )
    assert np.allclose(plan.waypoint_m, (18.0, 18.0))  # the tile over the weed
    assert plan.gain_m2 > 0 and plan.utility == pytest.approx(rate(plan.gain_m2, plan.cost_m, 1, 2.0, 1.0))


def test_nothing_left_unseen_is_a_planning_error():
    unseen = np.zeros(GRID.shape, bool)
    nodes = np.array([[3.0, 3.0], [5.0, 3.0]])
    with pytest.raises(NothingLeftToSee, match="nothing left"):
        weed_plan(np.array([3.0, 3.0]), nodes, np.array([[1]]), 2, objective(gain_map(np.ones(GRID.shape), unseen)))


def test_a_sparse_field_is_mapped_whole_and_the_mission_ends_itself():
    mission = parse_mission(
        {
            "budget_s": 900.0,
            "field": {"synthetic": {"seed": 3, "size_m": [30.0, 24.0], "regime": "sparse"}},
            "gp": {"grid_cells": 32},
            "planner": {"objective": "weed"},
        }
    )
    result = flights.fly(mission).result
    assert result.stop_reason is StopReason.MAP_COMPLETE
    assert result.steps[-1].map_coverage_pct >= 99.5
    assert result.steps[-1].weed_coverage_pct >= 99.5
    assert result.budget_used_s < 600.0


def test_a_survey_altitude_is_chosen_with_its_climb_priced_in():
    """With a higher level whose footprint sees far more unseen ground, the plan goes up there
    when the gain per second, climb included, beats the low tiles; with a slow climb it stays."""
    unseen = np.ones(GRID.shape, bool)
    low = gain_map(np.zeros(GRID.shape), unseen, WeedGainSettings(kappa=0.0, floor=0.1, frame_s=1.0))
    high = AltitudeLevel(alt_m=21.0, footprint_side_m=12.0, tile_m=12.0, gain=low)
    nodes = np.array([[6.0, 6.0], [10.0, 6.0]])

    def plan(climb_m_s):
        weed = WeedObjective(
            gain=low,
            footprint_side_m=4.0,
            speed_m_s=2.0,
            settings=low_settings,
            grid=GRID,
            tile_m=4.0,
            alt_m=7.0,
            here_alt_m=7.0,
            climb_m_s=climb_m_s,
            levels=(high,),
        )
        return weed_plan(np.array([2.0, 2.0]), nodes, np.array([[0, 1]]), 2, weed)

    low_settings = WeedGainSettings(kappa=0.0, floor=0.1, frame_s=1.0)
    up = plan(climb_m_s=5.0)
    assert up.alt_m == 21.0 and np.allclose(up.waypoint_m, (6.0, 6.0))  # the first 12 m tile
    climb_s = 14.0 / 5.0
    assert up.utility == pytest.approx(up.gain_m2 / (up.cost_m / 2.0 + climb_s + 1.0))
    stay = plan(climb_m_s=0.05)  # 280 s to climb 14 m
    assert stay.alt_m == 7.0


def test_from_above_the_tile_below_is_a_goal_and_a_seen_field_is_still_complete():
    unseen = np.zeros(GRID.shape, bool)
    unseen[0:4, 0:4] = True  # only the ground under the vehicle is left
    g = gain_map(np.full(GRID.shape, 0.2), unseen)
    weed = WeedObjective(
        gain=g,
        footprint_side_m=4.0,
        speed_m_s=2.0,
        settings=SETTINGS,
        grid=GRID,
        tile_m=4.0,
        alt_m=7.0,
        here_alt_m=21.0,
        levels=(AltitudeLevel(21.0, 12.0, 12.0, g),),
    )
    nodes = np.array([[2.0, 2.0], [6.0, 2.0]])
    down = weed_plan(np.array([2.0, 2.0]), nodes, np.array([[1]]), 2, weed)
    assert down.alt_m == 7.0 and np.allclose(down.waypoint_m, (2.0, 2.0))  # straight down
    none = gain_map(np.full(GRID.shape, 0.2), np.zeros(GRID.shape, bool))
    seen = WeedObjective(
        gain=none,
        footprint_side_m=4.0,
        speed_m_s=2.0,
        settings=SETTINGS,
        grid=GRID,
        tile_m=4.0,
        alt_m=7.0,
        here_alt_m=21.0,
        levels=(AltitudeLevel(21.0, 12.0, 12.0, none),),
    )
    with pytest.raises(NothingLeftToSee):
        weed_plan(np.array([2.0, 2.0]), nodes, np.array([[1]]), 2, seen)


def altitudes_mission(budget_s: float, size_m: list[float]):
    """[7, 21] m offered over a patchy field of ``size_m``, the survey weighed 3 times."""
    return parse_mission(
        {
            "budget_s": budget_s,
            "field": {"synthetic": {"seed": 3, "size_m": size_m, "regime": "patchy"}},
            "gp": {"grid_cells": 32},
            "vehicle": {"alt_m": 7.0, "altitudes_m": [7.0, 21.0]},
            "planner": {"weed": {"survey_weight": 3.0}},
        }
    )


def test_survey_then_inspect_mission_flies_both_altitudes_and_finds_weed_only_low():
    """A mission with altitudes [7, 21] over more ground than its battery frames from 7 m: frames
    from 21 m go into the GP with their noise scale (3 under the default linear model), move the
    vehicle's altitude and never count towards weed coverage."""
    mission = altitudes_mission(240.0, [60.0, 60.0])
    altitudes = []
    result = flights.fly(mission, on_step=lambda s: altitudes.append(s.alt_m)).result
    assert {7.0, 21.0} <= set(altitudes)
    high = [i for i, s in enumerate(result.steps) if s.alt_m == 21.0]
    scales = result.state.gp.noise_scale
    assert np.isin(scales, (1.0, 3.0)).all() and (scales == 3.0).sum() >= 9 * len(high)  # 3 x 3 samples a frame
    # a frame from 21 m adds map coverage but no weed coverage
    for i in high:
        if i > 0:
            assert result.steps[i].weed_coverage_pct == result.steps[i - 1].weed_coverage_pct
    assert result.steps[-1].weed_coverage_pct > 0.0


def test_with_altitudes_offered_a_field_the_battery_frames_from_low_is_never_surveyed():
    """[7, 21] over a 30 x 24 m field and 900 s, which 7 m frames cover a few times over: a survey
    would only delay the frames that find weed, so the vehicle never climbs, even with the
    survey weighed 3 times, and the mission maps every weed pixel from 7 m and ends itself."""
    mission = altitudes_mission(900.0, [30.0, 24.0])
    altitudes = []
    result = flights.fly(mission, on_step=lambda s: altitudes.append(s.alt_m)).result
    assert set(altitudes) == {7.0}
    assert result.stop_reason is StopReason.MAP_COMPLETE
    assert result.steps[-1].weed_coverage_pct >= 99.5


def test_the_gain_from_coarse_blocks_equals_the_gain_of_the_upsampled_maps():
    rng = np.random.default_rng(4)
    k, coarse = 4, (5, 6)
    fine = Grid(origin_m=(0.0, 0.0), cell_m=0.25, shape=(coarse[0] * k, coarse[1] * k))
    mean, var = rng.uniform(-0.1, 0.4, coarse), rng.uniform(0.0, 0.05, coarse)
    ground = rng.random(coarse) > 0.2
    seen = rng.random(fine.shape) > 0.6
    settings = WeedGainSettings(kappa=0.5, floor=0.02)
    up = lambda a: np.repeat(np.repeat(a, k, axis=0), k, axis=1)  # noqa: E731
    ref = GainMap.build(fine, up(mean), up(var), up(ground) & ~seen, settings)
    blocks = GainMap.from_blocks(fine, k, mean, var, ground, seen, settings)
    np.testing.assert_allclose(blocks.table, ref.table, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="whole 4 x 4 blocks"):
        GainMap.from_blocks(Grid((0.0, 0.0), 0.25, (21, 24)), k, mean, var, ground, seen[:21], settings)


def test_fitted_tiles_split_the_extent_into_as_few_tiles_as_the_footprint_allows():
    px, py = fitted_pitch_m((60.0, 40.3), side_m=4.147, overlap_m=0.1)
    assert (round(60.0 / px), round(40.3 / py)) == (15, 10)  # as many as a 4.147 m lawnmower's frames
    assert px <= 4.047 and py <= 4.047 and px == pytest.approx(4.0)
    tiles = tile_centres(GRID, (4.0, 5.0))
    assert tiles.shape == (20, 2) and np.allclose(tiles[0], (2.0, 2.5))
    assert in_tile(np.array([[3.9, 4.9], [4.1, 2.5]]), np.array([2.0, 2.5]), (4.0, 5.0)).tolist() == [True, False]
    with pytest.raises(ValueError, match="below the footprint side"):
        fitted_pitch_m((60.0, 40.0), side_m=4.0, overlap_m=4.0)


def test_tile_index_finds_each_point_s_tile_among_the_centres():
    pitch = (4.0, 5.0)
    tiles = tile_centres(GRID, pitch)
    points = np.array([[0.1, 0.1], [7.9, 12.0], [19.9, 19.9], [-0.1, 3.0], [3.0, 20.1]])
    k = tile_index(points, GRID, pitch)
    assert k.tolist()[3:] == [-1, -1]  # beyond the tiles
    assert np.allclose(tiles[k[:3]], snap_to_tiles(points[:3], GRID, pitch))
    assert np.array_equal(tile_index(tiles, GRID, pitch), np.arange(tiles.shape[0]))


@pytest.mark.parametrize("local", ["route", "paths"])
def test_a_path_whose_first_frame_sees_nothing_new_is_not_taken(local):
    """Crossing a seen tile to reach three unseen ones would gain more per second than the hop to
    the first of them, but re-planned from that seen tile such a path can lead straight back: the
    plan hops instead, and every frame it takes sees something new."""
    unseen = np.zeros(GRID.shape, bool)
    unseen[0:4, 8:20] = True  # the tiles at (10, 2), (14, 2) and (18, 2)
    g = gain_map(np.full(GRID.shape, 0.2), unseen)
    nodes = np.array([[2.0, 2.0], [6.0, 2.0], [10.0, 2.0], [14.0, 2.0], [18.0, 2.0]])
    plan = weed_plan(np.array([2.0, 2.0]), nodes, np.array([[1, 2, 3, 4]]), 5, objective(g, local))
    assert g.footprint_gain(plan.waypoint_m[None, :], 4.0)[0] > 0
    assert np.allclose(plan.waypoint_m, (10.0, 2.0))


def test_the_route_covers_a_flat_field_without_leaving_pockets_and_starts_from_the_last_route():
    """On a flat posterior the route through the 25 open tiles flies as far as a lawnmower's
    (every hop one tile) and a plan started from the last route keeps its order."""
    unseen = np.ones(GRID.shape, bool)
    g = gain_map(np.zeros(GRID.shape), unseen, WeedGainSettings(kappa=0.0, floor=0.1, frame_s=1.0))
    weed = WeedObjective(gain=g, footprint_side_m=4.0, speed_m_s=2.0, settings=g_settings, grid=GRID, tile_m=4.0)
    first = weed_plan(np.array([2.0, 2.0]), np.zeros((0, 2)), np.zeros((0, 4), dtype=int), 0, weed)
    assert first.route_m.shape == (24, 2)  # every tile but the vehicle's own
    legs = np.hypot(*np.diff(np.vstack([[2.0, 2.0], first.route_m]), axis=0).T)
    assert np.allclose(legs, 4.0)  # one tile at a time: no pocket to come back to
    again = weed_plan(
        np.array([2.0, 2.0]), np.zeros((0, 2)), np.zeros((0, 4), dtype=int), 0, replace(weed, route_m=first.route_m)
    )
    assert np.array_equal(again.route_m, first.route_m)


g_settings = WeedGainSettings(kappa=0.0, floor=0.1, frame_s=1.0)


def test_on_a_large_field_the_route_holds_the_nearest_tiles_and_a_richer_far_tile_is_a_hop():
    grid = Grid(origin_m=(0.0, 0.0), cell_m=1.0, shape=(80, 80))  # 400 tiles of 4 m
    mean = np.zeros(grid.shape)
    mean[76:80, 76:80] = 1.0  # a dense patch in the far corner
    settings = WeedGainSettings(kappa=0.0, floor=0.01, frame_s=1.0)  # 16 m² of weed there, 0.16 a tile here
    g = GainMap.build(grid, mean, np.zeros(grid.shape), np.ones(grid.shape, bool), settings)
    weed = WeedObjective(gain=g, footprint_side_m=4.0, speed_m_s=2.0, settings=settings, grid=grid, tile_m=4.0)
    plan = weed_plan(np.array([2.0, 2.0]), np.zeros((0, 2)), np.zeros((0, 4), dtype=int), 0, weed)
    assert plan.route_m.shape == (ROUTE_MAX_TILES, 2)
    assert np.allclose(plan.waypoint_m, (78.0, 78.0))


def test_with_a_hop_margin_a_rich_tile_the_route_leaves_for_later_is_taken_now():
    """A patch in the far corner: the least-latency route sweeps towards it tile by tile; with
    hop_margin 1 the plan hops straight there once that gains more per second than the route's
    first tiles, and with a margin the hop does not clear, it keeps to the route."""
    mean = np.zeros(GRID.shape)
    mean[16:20, 16:20] = 0.5
    g = gain_map(mean, np.ones(GRID.shape, bool), g_settings)
    weed = WeedObjective(gain=g, footprint_side_m=4.0, speed_m_s=2.0, settings=g_settings, grid=GRID, tile_m=4.0)
    here, none, no_paths = np.array([2.0, 2.0]), np.zeros((0, 2)), np.zeros((0, 4), dtype=int)
    routed = weed_plan(here, none, no_paths, 0, weed)
    assert not np.allclose(routed.waypoint_m, (18.0, 18.0))
    hop = weed_plan(here, none, no_paths, 0, replace(weed, hop_margin=1.0))
    assert np.allclose(hop.waypoint_m, (18.0, 18.0)) and hop.utility > routed.utility
    kept = weed_plan(here, none, no_paths, 0, replace(weed, hop_margin=2.0))
    assert np.array_equal(kept.waypoint_m, routed.waypoint_m)
    with pytest.raises(ValueError, match="hop_margin"):
        replace(weed, hop_margin=0.5)


@pytest.mark.parametrize("seed", range(6))
def test_the_gain_table_is_the_same_to_the_bit_summed_in_bands_over_two_threads_or_in_one(seed):
    rng = np.random.default_rng(seed)
    k, cy, cx = int(rng.integers(1, 7)), int(rng.integers(1, 120)), int(rng.integers(1, 120))
    fine = Grid((0.0, 0.0), 0.3, (cy * k, cx * k))
    mean, var = rng.normal(0.0, 0.1, (cy, cx)), rng.uniform(0.0, 0.01, (cy, cx))
    seen = rng.random(fine.shape) < 0.4
    ground = rng.random((cy, cx)) < 0.9 if seed % 2 else rng.random(fine.shape) < 0.9
    settings = WeedGainSettings()
    one = GainMap.from_blocks(fine, k, mean, var, ground, seen, settings).table
    with threads.compute_threads(2):
        two = GainMap.from_blocks(fine, k, mean, var, ground, seen, settings).table
    assert np.array_equal(one, two)
    # the plain sums, row by row along x then down the columns, as the table is formed
    g = np.where(~seen & (np.kron(ground, np.ones((k, k))) > 0 if ground.shape == (cy, cx) else ground), 1.0, 0.0)
    g *= np.kron(
        (np.maximum(mean, 0.0) + settings.kappa * np.sqrt(var) + settings.floor) * fine.cell_m**2, np.ones((k, k))
    )
    ref = np.zeros((fine.ny + 1, fine.nx + 1))
    ref[1:, 1:] = np.cumsum(g, axis=1)
    for i in range(1, fine.ny + 1):
        ref[i, 1:] += ref[i - 1, 1:]
    assert np.array_equal(one, ref)
