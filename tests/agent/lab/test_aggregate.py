import math

import numpy as np

from agent.lab import aggregate as agg


def test_a_curve_is_the_last_value_at_or_before_each_time_and_holds_after_the_end():
    steps = [
        {"budget_used_s": 0.0, "x": 1.0},
        {"budget_used_s": 10.0, "x": 3.0},
        {"budget_used_s": 20.0, "x": None},
        {"budget_used_s": 25.0, "x": 7.0},
    ]
    got = agg.curve_on(np.array([0.0, 5.0, 10.0, 22.0, 25.0, 100.0]), steps, "x")
    assert got.tolist() == [1.0, 1.0, 3.0, 3.0, 7.0, 7.0]
    assert np.isnan(agg.curve_on(np.array([0.0]), [{"budget_used_s": 0.0, "x": None}], "x")).all()


def test_stat_counts_the_runs_that_gave_a_value():
    s = agg.stat([100.0, 200.0, None, float("nan")])
    assert (s.mean, s.n, s.of) == (150.0, 2, 4)
    assert math.isclose(s.std, math.sqrt(5000.0))
    assert s.show() == "150 ± 71 (2/4)"
    assert agg.stat([]).show() == "–"
    assert agg.stat([3.0]).show(".1f") == "3.0"


def test_ratios_are_paired_on_field_start_and_seed():
    a = [
        {"field": "f", "start_x_m": 1, "start_y_m": 2, "seed": 0, "t80_s": 100.0},
        {"field": "f", "start_x_m": 5, "start_y_m": 2, "seed": 0, "t80_s": 300.0},
        {"field": "f", "start_x_m": 9, "start_y_m": 9, "seed": 0, "t80_s": 50.0},
    ]
    b = [
        {"field": "f", "start_x_m": 5, "start_y_m": 2, "seed": 0, "t80_s": 150.0},
        {"field": "f", "start_x_m": 1, "start_y_m": 2, "seed": 0, "t80_s": 200.0},
    ]
    r = agg.paired_ratio(a, b, "t80_s")
    assert (r.n, r.of) == (2, 2)
    assert math.isclose(r.mean, (0.5 + 2.0) / 2)


def test_groups_split_by_field_and_pool_only_when_there_are_several():
    rows = [
        {"status": "ok", "field": "a", "method": "ipp"},
        {"status": "ok", "field": "b", "method": "ipp"},
        {"status": "failed", "field": "b", "method": "lawnmower"},
        {"status": "ok", "field": "b", "method": "lawnmower"},
    ]
    g = agg.groups(rows)
    assert list(g) == ["a", "b", agg.POOLED]
    assert len(g[agg.POOLED]["ipp"]) == 2 and len(g["b"]["lawnmower"]) == 1
    assert list(agg.groups(rows[:1])) == ["a"]
    assert agg.reference(["ipp/quadtree", "lawnmower", "oracle"], "oracle") == "oracle"
    assert agg.reference(["ipp/quadtree"], "lawnmower") is None


def test_mean_and_std_over_runs():
    mean, std = agg.mean_std([np.array([1.0, 2.0]), np.array([3.0, 6.0])])
    assert mean.tolist() == [2.0, 4.0]
    assert np.allclose(std, [math.sqrt(2.0), math.sqrt(8.0)])
    assert agg.mean_std([np.array([1.0])])[1].tolist() == [0.0]
