"""The ground truth's figures: coverage counted once per pixel, the map sampled at points, RMSE."""

import numpy as np
import pytest

from agent.camera.frame import Footprint
from agent.mapping.grid import Grid
from agent.metrics import StepMetrics
from sim.prescription import ZoneRule
from sim.truth import CoverageTally, GroundTruth, TruthEvaluator, rmse, sample_grid


def truth_10x10() -> GroundTruth:
    weed = np.zeros((10, 10), dtype=bool)
    weed[0:2, 0:2] = True  # 4 weed pixels in the south-west corner
    weed[8, 8] = True
    field = np.ones((10, 10), dtype=bool)
    field[:, 9] = False

    def footprint_px(fp: Footprint) -> tuple[slice, slice]:  # 1 m pixels
        x0, x1, y0, y1 = fp.bounds_m
        return slice(max(int(y0), 0), max(int(y1), 0)), slice(max(int(x0), 0), max(int(x1), 0))

    return GroundTruth(weed, field, footprint_px, np.zeros((1, 2)), np.zeros(1))


def test_coverage_counts_each_pixel_once():
    tally = CoverageTally(truth_10x10())
    assert tally.weed_coverage_pct == 0.0 and tally.map_coverage_pct == 0.0
    tally.add(Footprint(1.0, 1.0, 2.0))  # pixels [0:2, 0:2]
    assert tally.weed_coverage_pct == pytest.approx(80.0)
    assert tally.map_coverage_pct == pytest.approx(100 * 4 / 90)
    tally.add(Footprint(1.0, 1.0, 2.0))  # the same again: nothing new
    assert tally.weed_coverage_pct == pytest.approx(80.0)
    tally.add(Footprint(9.0, 9.0, 2.0))  # pixels [8:10, 8:10]; column 9 is outside the field
    assert tally.weed_coverage_pct == pytest.approx(100.0)
    assert tally.map_coverage_pct == pytest.approx(100 * 6 / 90)


def test_a_weed_pixel_seen_only_from_above_detection_altitude_does_not_count():
    tally = CoverageTally(truth_10x10(), detect_alt_m=7.0)
    high = Footprint(1.0, 1.0, 2.0, alt_m=21.0)
    assert not high.finds_weed(7.0) and high.finds_weed(None) and Footprint(0, 0, 1).finds_weed(7.0)
    tally.add(high)  # pixels [0:2, 0:2]: 4 of the 5 weed pixels, seen from 21 m
    assert tally.weed_coverage_pct == 0.0
    assert tally.map_coverage_pct == pytest.approx(100 * 4 / 90)  # it did inform the map
    tally.add(Footprint(1.0, 1.0, 2.0, alt_m=7.0))  # the same ground from 7 m finds them
    assert tally.weed_coverage_pct == pytest.approx(80.0)
    assert tally.map_coverage_pct == pytest.approx(100 * 4 / 90)
    tally.add(Footprint(9.0, 9.0, 2.0))  # a footprint of unknown altitude counts as detection
    assert tally.weed_coverage_pct == pytest.approx(100.0)


def test_sample_grid_is_exact_at_centres_and_bilinear_between():
    grid = Grid(origin_m=(0.0, 0.0), cell_m=2.0, shape=(2, 2))
    values = np.array([[0.0, 1.0], [2.0, 3.0]])  # [iy, ix]
    centres = grid.centers_m()
    assert np.allclose(sample_grid(grid, values, centres), values.ravel())
    assert sample_grid(grid, values, np.array([[2.0, 2.0]]))[0] == pytest.approx(1.5)


def test_rmse():
    assert rmse(np.array([0.0, 2.0]), np.array([0.0, 0.0])) == pytest.approx(np.sqrt(2.0))
    with pytest.raises(ValueError):
        rmse(np.zeros(2), np.zeros(3))


def _metrics() -> StepMetrics:
    return StepMetrics(0, 0.0, 0.0, 0, 0.0, 0.0, 0.0, None, None, None, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def test_the_evaluator_scores_the_map_on_the_grids_cells_and_its_zones():
    base = truth_10x10()
    truth = GroundTruth(base.weed_px, base.field_px, base.footprint_px, base.eval_points_m, base.eval_truth, gsd_m=1.0)
    grid = Grid((0.0, 0.0), 2.0, (5, 5))
    cells = np.ones((5, 5), dtype=bool)
    evaluator = TruthEvaluator(
        truth, grid, cells=cells, zones=ZoneRule(treat_above=0.05, buffer_m=0.0, min_area_m2=0.0)
    )
    oracle = evaluator.figures()
    # the truth's cells: (0, 0) all weed, (4, 4) a quarter: both above 5 %, so its zones hold all the weed
    # and spray their field pixels (4, and 2 of (4, 4)'s, column 9 being outside the field)
    # a perfect map holds 95 % only with both cells: it sprays what the truth's zones spray
    assert oracle == {
        "oracle_zone_recall_pct": pytest.approx(100.0),
        "oracle_sprayed_pct": pytest.approx(600 / 90),
        "perfect_map_good_recall_pct": pytest.approx(100.0),
        "perfect_map_good_sprayed_pct": pytest.approx(600 / 90),
    }
    flat = evaluator.evaluate(_metrics(), np.zeros((5, 5)), None)
    assert flat.cell_rmse == pytest.approx(np.sqrt((1.0 + 0.25**2) / 25))
    assert flat.zone_recall_pct == 0.0 and flat.sprayed_pct == 0.0
    mean = np.zeros((5, 5))
    mean[0, 0] = 1.0
    found = evaluator.evaluate(_metrics(), mean, None)
    assert found.zone_recall_pct == pytest.approx(80.0) and found.sprayed_pct == pytest.approx(400 / 90)
    assert found.cell_rmse == pytest.approx(0.25 / 5)


def test_with_a_treat_share_the_zones_follow_each_maps_threshold_and_the_truths_stay_at_treat_above():
    base = truth_10x10()
    truth = GroundTruth(base.weed_px, base.field_px, base.footprint_px, base.eval_points_m, base.eval_truth, gsd_m=1.0)
    grid = Grid((0.0, 0.0), 2.0, (5, 5))
    cells = np.ones((5, 5), dtype=bool)
    rule = ZoneRule(treat_above=0.5, buffer_m=0.0, min_area_m2=0.0, treat_share=0.9)
    evaluator = TruthEvaluator(truth, grid, cells=cells, zones=rule)
    # the truth's cells: (0, 0) all weed (0.8 of it), (4, 4) a quarter: at 0.5 only (0, 0) is above
    assert evaluator.figures()["oracle_zone_recall_pct"] == pytest.approx(80.0)
    mean = np.zeros((5, 5))
    mean[0, 0], mean[4, 4] = 0.8, 0.2
    found = evaluator.evaluate(_metrics(), mean, None)  # 0.9 of the map's weed: the threshold drops below 0.2
    assert found.zone_recall_pct == pytest.approx(100.0)
    plain = TruthEvaluator(truth, grid, cells=cells, zones=ZoneRule(treat_above=0.5, buffer_m=0.0, min_area_m2=0.0))
    assert plain.evaluate(_metrics(), mean, None).zone_recall_pct == pytest.approx(80.0)


def test_the_zones_come_from_the_zones_map_unless_the_rule_draws_them_from_the_map_alone():
    base = truth_10x10()
    truth = GroundTruth(base.weed_px, base.field_px, base.footprint_px, base.eval_points_m, base.eval_truth, gsd_m=1.0)
    grid = Grid((0.0, 0.0), 2.0, (5, 5))
    cells = np.ones((5, 5), dtype=bool)
    mean, seen = np.zeros((5, 5)), np.zeros((5, 5))
    seen[0, 0] = 1.0  # the frames saw the weed of (0, 0); the mean holds none
    for from_frames, recall in ((True, 80.0), (False, 0.0)):
        rule = ZoneRule(treat_above=0.05, buffer_m=0.0, min_area_m2=0.0, from_frames=from_frames)
        evaluator = TruthEvaluator(truth, grid, cells=cells, zones=rule)
        m = evaluator.evaluate(_metrics(), mean, None, seen)
        assert m.zone_recall_pct == pytest.approx(recall)
        assert m.cell_rmse == pytest.approx(np.sqrt((1.0 + 0.25**2) / 25))  # the mean's, either way


def test_without_a_pixel_size_the_evaluator_keeps_to_the_window_figures():
    evaluator = TruthEvaluator(truth_10x10(), Grid((0.0, 0.0), 2.0, (5, 5)), cells=np.ones((5, 5), dtype=bool))
    m = evaluator.evaluate(_metrics(), np.zeros((5, 5)), None)
    assert m.rmse is not None and m.cell_rmse is None and m.zone_recall_pct is None
    assert evaluator.figures() == {}
