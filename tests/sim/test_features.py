"""Field features against hand counts and a textbook DBSCAN; the Table 5 guidance rules."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from sim.features import (
    FeatureSettings,
    FieldFeatures,
    GuidanceThresholds,
    dbscan_labels,
    field_features,
    recommend_for_features,
)
from sim.field import Field


def _field(labels: np.ndarray, gsd_m: float = 0.01) -> Field:
    return Field(labels=labels, field_mask=np.ones(labels.shape, bool), gsd_m=gsd_m, name="test")


def test_features_of_three_square_patches() -> None:
    labels = np.ones((400, 600), np.uint8)  # crop everywhere
    labels[10:40, 10:40] = 2  # 900 px
    labels[200:260, 300:360] = 2  # 3600 px
    labels[340:380, 500:540] = 2  # 1600 px
    f = field_features(_field(labels))
    assert f.weed_coverage_pct == pytest.approx(100 * 6100 / 240000)
    assert f.n_patches == 3
    assert f.largest_patch_pct == pytest.approx(100 * 3600 / 6100)
    assert f.mean_patch_px == pytest.approx(6100 / 3)
    assert f.std_patch_px == pytest.approx(np.std([900, 3600, 1600]))
    assert f.dbscan_n_clusters == 3 and f.dbscan_mean_cluster_px == pytest.approx(6100 / 3)
    assert f.field_area_m2 == pytest.approx(24.0)


def test_plants_closer_than_the_join_distance_form_one_patch() -> None:
    labels = np.zeros((300, 300), np.uint8)
    for x in range(20, 120, 15):  # plants 15 cm apart in a row: one patch
        labels[50:54, x : x + 4] = 2
    labels[250:254, 250:254] = 2  # a lone plant 2 m away
    f = field_features(_field(labels), FeatureSettings(patch_join_m=0.3))
    assert f.n_patches == 2
    assert f.largest_patch_pct == pytest.approx(100 * 7 * 16 / (8 * 16))


def _textbook_dbscan(pts: np.ndarray, eps: float, min_samples: int) -> np.ndarray:
    n = len(pts)
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    nb = [np.flatnonzero(d[i] <= eps) for i in range(n)]
    labels = np.full(n, -2)  # -2 unvisited
    k = 0
    for i in range(n):
        if labels[i] != -2:
            continue
        if len(nb[i]) < min_samples:
            labels[i] = -1
            continue
        labels[i] = k
        queue = list(nb[i])
        while queue:
            j = queue.pop()
            if labels[j] == -1:
                labels[j] = k
            if labels[j] != -2:
                continue
            labels[j] = k
            if len(nb[j]) >= min_samples:
                queue.extend(nb[j])
        k += 1
    return labels


def test_dbscan_matches_the_textbook_algorithm_on_core_points_and_noise() -> None:
    rng = np.random.default_rng(0)
    pts = np.concatenate(
        [rng.normal(c, 0.3, size=(60, 2)) for c in ((0, 0), (3, 0), (0, 4))] + [rng.uniform(-2, 6, size=(40, 2))]
    )
    eps, m = 0.4, 5
    got = dbscan_labels(pts, eps, m)
    ref = _textbook_dbscan(pts, eps, m)
    np.testing.assert_array_equal(got == -1, ref == -1)
    core = (np.linalg.norm(pts[:, None] - pts[None], axis=-1) <= eps).sum(1) >= m
    pairs = np.unique(np.stack([got[core], ref[core]], 1), axis=0)
    assert pairs.shape[0] == np.unique(ref[core]).size == np.unique(got[core]).size >= 3


def _features(**kw: Any) -> FieldFeatures:
    base: dict[str, Any] = dict(
        weed_coverage_pct=3.0,
        n_patches=100,
        largest_patch_pct=10.0,
        mean_patch_px=500.0,
        std_patch_px=1000.0,
        dbscan_n_clusters=10,
        dbscan_mean_cluster_px=5000.0,
        field_area_m2=10000.0,
        gsd_m=0.01,
    )
    base.update(kw)
    return FieldFeatures(**base)


def test_guidance_follows_table_5() -> None:
    t = GuidanceThresholds()
    none = recommend_for_features(_features())
    assert none.representation == "quadtree" and none.conditions == () and none.avoid == ()
    dominant = recommend_for_features(_features(largest_patch_pct=80.0))
    assert dominant.representation == "voronoi" and dominant.alternative == "bsp_region"
    assert "one dominant patch" in dominant.reason
    high = recommend_for_features(_features(weed_coverage_pct=t.high_coverage_pct + 1))
    assert high.representation == "quadtree" and high.avoid == ("bsp_lse",)
    fragmented = recommend_for_features(_features(dbscan_n_clusters=500))  # 500 per ha
    assert fragmented.representation == "quadtree" and fragmented.avoid == ("hexagon",)
    large = recommend_for_features(_features(mean_patch_px=2e4))  # 2 m² at 1 cm
    assert large.representation == "quadtree" and "bsp_lse" in large.avoid
    variable = recommend_for_features(_features(std_patch_px=500.0 * 12))
    assert variable.representation == "voronoi"
    both = recommend_for_features(_features(largest_patch_pct=80.0, weed_coverage_pct=30.0))
    assert both.representation == "voronoi" and both.avoid == ("bsp_lse",)
    assert both.conditions == ("one dominant patch", "high overall coverage")
