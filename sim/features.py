"""Field features of the paper's correlation study (Table 4) and its guidance (Table 5).

The paper names the features but not how it measured them; the definitions here are ours:

* ``weed_coverage_pct``: weed pixels / field-mask pixels × 100.
* Patches: weed plants less than about ``patch_join_m`` apart belong to one patch. The weed
  mask is pooled to ``work_gsd_m`` cells (a cell is weed when any of its pixels is), dilated by
  a disc of radius ``patch_join_m / 2`` and split into 8-connected components; a patch's size
  is the number of weed pixels of the label image inside it (so sizes are in image pixels, as
  in the paper). ``n_patches``, ``largest_patch_pct`` (largest size / all weed pixels × 100),
  ``mean_patch_px`` and ``std_patch_px``.
* DBSCAN (Ester et al. 1996) over the centres of the ``dbscan_gsd_m`` cells that hold weed, with
  radius ``dbscan_eps_m`` and ``dbscan_min_samples`` (counting the point itself):
  ``dbscan_n_clusters`` and ``dbscan_mean_cluster_px`` (mean weed pixels per cluster).

``recommend`` turns the features into the paper's Table 5 advice; see its docstring.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from sim.field import Field


@dataclass(frozen=True)
class FeatureSettings:
    """Scales of the feature definitions (documented defaults; the paper gives none)."""

    work_gsd_m: float = 0.05
    patch_join_m: float = 0.3
    dbscan_gsd_m: float = 0.1
    dbscan_eps_m: float = 0.5
    dbscan_min_samples: int = 8

    def __post_init__(self) -> None:
        for name in ("work_gsd_m", "patch_join_m", "dbscan_gsd_m", "dbscan_eps_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"expected {name} > 0, got {getattr(self, name)}")
        if self.dbscan_min_samples < 1:
            raise ValueError(f"expected dbscan_min_samples >= 1, got {self.dbscan_min_samples}")


@dataclass(frozen=True)
class FieldFeatures:
    """The paper's seven field features (definitions in the module docstring)."""

    weed_coverage_pct: float
    n_patches: int
    largest_patch_pct: float
    mean_patch_px: float
    std_patch_px: float
    dbscan_n_clusters: int
    dbscan_mean_cluster_px: float
    field_area_m2: float
    gsd_m: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)

    @property
    def patch_cv(self) -> float:
        """Coefficient of variation of the patch sizes (0 with fewer than two patches)."""
        return self.std_patch_px / self.mean_patch_px if self.mean_patch_px > 0 else 0.0

    @property
    def mean_patch_m2(self) -> float:
        return self.mean_patch_px * self.gsd_m**2

    @property
    def clusters_per_ha(self) -> float:
        return self.dbscan_n_clusters / (self.field_area_m2 / 1e4) if self.field_area_m2 > 0 else 0.0


def field_features(field: Field, settings: FeatureSettings = FeatureSettings()) -> FieldFeatures:
    """The features of ``field``'s label image."""
    weed = field.weed_mask
    n_weed = field.n_weed_px
    mask_px = int(np.count_nonzero(field.field_mask))
    coverage = 100.0 * n_weed / mask_px if mask_px else 0.0
    sizes = _patch_sizes(weed, field.gsd_m, settings)
    clusters = _dbscan_cluster_sizes(weed, field.gsd_m, settings)
    return FieldFeatures(
        weed_coverage_pct=coverage,
        n_patches=int(sizes.size),
        largest_patch_pct=100.0 * float(sizes.max()) / n_weed if sizes.size else 0.0,
        mean_patch_px=float(sizes.mean()) if sizes.size else 0.0,
        std_patch_px=float(sizes.std()) if sizes.size else 0.0,
        dbscan_n_clusters=int(clusters.size),
        dbscan_mean_cluster_px=float(clusters.mean()) if clusters.size else 0.0,
        field_area_m2=field.field_area_m2,
        gsd_m=field.gsd_m,
    )


def _pool_counts(weed: np.ndarray, factor: int) -> np.ndarray:
    """Weed pixels per ``factor × factor`` block (the image padded with background)."""
    rows, cols = weed.shape
    pr, pc = -rows % factor, -cols % factor
    padded = np.pad(weed.view(np.uint8), ((0, pr), (0, pc)))
    r, c = padded.shape
    return padded.reshape(r // factor, factor, c // factor, factor).sum(axis=(1, 3), dtype=np.int64)


def _patch_sizes(weed: np.ndarray, gsd_m: float, settings: FeatureSettings) -> np.ndarray:
    """Weed pixels per patch, ``(n_patches,)``."""
    factor = max(1, round(settings.work_gsd_m / gsd_m))
    counts = _pool_counts(weed, factor)
    present = (counts > 0).astype(np.uint8)
    # plants whose gap is at most patch_join_m touch once grown by half of it
    r_px = max(1, round(settings.patch_join_m / 2.0 / (factor * gsd_m)))
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r_px + 1, 2 * r_px + 1))
    closed = cv2.dilate(present, disc)
    n, labels = cv2.connectedComponents(closed, connectivity=8)
    sizes = np.bincount(labels.ravel(), weights=counts.ravel(), minlength=n)[1:]
    return sizes[sizes > 0]


def _dbscan_cluster_sizes(weed: np.ndarray, gsd_m: float, settings: FeatureSettings) -> np.ndarray:
    """Weed pixels per DBSCAN cluster, ``(n_clusters,)``; noise points belong to none."""
    factor = max(1, round(settings.dbscan_gsd_m / gsd_m))
    counts = _pool_counts(weed, factor)
    r, c = np.nonzero(counts)
    if r.size == 0:
        return np.zeros(0)
    pts = np.stack([c, r], axis=1) * (factor * gsd_m)
    labels = dbscan_labels(pts, settings.dbscan_eps_m, settings.dbscan_min_samples)
    member = labels >= 0
    return np.bincount(labels[member], weights=counts[r, c][member])


def dbscan_labels(points: np.ndarray, eps: float, min_samples: int) -> np.ndarray:
    """DBSCAN cluster of every point ``(n, 2)``: ``0 … k-1``, or -1 for noise.

    A point is core when at least ``min_samples`` points (itself included) lie within ``eps``;
    clusters are the core points linked through core neighbours within ``eps``; a non-core
    point within ``eps`` of a core point joins that point's cluster (of several, the one whose
    core neighbour comes first in ``points``, like DBSCAN's expansion up to its visiting order).
    """
    n = points.shape[0]
    pairs = cKDTree(points).query_pairs(eps, output_type="ndarray")
    core = 1 + np.bincount(pairs.ravel(), minlength=n) >= min_samples
    both = core[pairs[:, 0]] & core[pairs[:, 1]]
    graph = coo_matrix((np.ones(int(both.sum())), (pairs[both, 0], pairs[both, 1])), shape=(n, n))
    comp = connected_components(graph, directed=False)[1]
    comp_core = np.unique(comp[core], return_inverse=True)[1]
    labels = np.full(n, -1)
    labels[core] = comp_core
    link = np.concatenate([pairs, pairs[:, ::-1]])  # (core?, other)
    link = link[core[link[:, 0]] & ~core[link[:, 1]]]
    link = link[np.lexsort((link[:, 0], link[:, 1]))[::-1]]  # per border point, first core last
    labels[link[:, 1]] = labels[link[:, 0]]
    return labels


# ------------------------------------------------------------------- guidance (Table 5)


@dataclass(frozen=True)
class GuidanceThresholds:
    """Where a feature counts as "high" for the paper's conditions (our documented defaults).

    The paper's Table 5 states conditions without numbers; these are ours, set against WeedMap
    field 000 and our synthetic regimes (``bench/representations.py``). Field 000 (5.8 % weed,
    largest patch 48 % of the weed, just under "dominant") meets two: many disjoint clusters
    (78 DBSCAN clusters, ≈ 500 per ha) and highly variable patch sizes (std/mean ≈ 12.5); see
    ``docs/representations.md`` for how the advice fares against our measurements.
    """

    high_coverage_pct: float = 15.0
    dominant_patch_pct: float = 50.0
    variable_patch_cv: float = 10.0
    many_clusters_per_ha: float = 300.0
    large_mean_patch_m2: float = 1.0


@dataclass(frozen=True)
class Recommendation:
    """The representation the paper's guidance suggests for a field, and why."""

    representation: str
    alternative: str
    avoid: tuple[str, ...]
    conditions: tuple[str, ...]
    reason: str
    features: FieldFeatures


def recommend_for_features(
    features: FieldFeatures, thresholds: GuidanceThresholds = GuidanceThresholds()
) -> Recommendation:
    """Table 5 applied to ``features``.

    The conditions are checked in the order of the strength of the paper's correlations
    (Table 4): one dominant patch (BSP region / Voronoi, ρ = −0.9), high coverage (quadtree /
    wedgelet, avoid BSP-LSE, ρ = +0.9 for BSP-LSE), many disjoint clusters (quadtree / wedgelet,
    avoid hexagon, ρ = +0.9 for H3), large patches on average (quadtree / wedgelet, avoid
    BSP-LSE), highly variable patch sizes (BSP region / Voronoi). The first condition that holds
    picks the family; every condition that holds adds its "avoid". Of a family we suggest the
    member the planner can use cheaply: quadtree (0.02 s in the paper) over wedgelet, and
    Voronoi (the paper flies it) over BSP region. With no condition, quadtree: the best on
    average in the paper's Table 2.
    """
    t = thresholds
    f = features
    checks = [
        (
            "one dominant patch",
            f.largest_patch_pct >= t.dominant_patch_pct,
            f"the largest patch holds {f.largest_patch_pct:.0f} % of the weed (≥ {t.dominant_patch_pct:g} %)",
            "region",
            (),
        ),
        (
            "high overall coverage",
            f.weed_coverage_pct >= t.high_coverage_pct,
            f"weed covers {f.weed_coverage_pct:.1f} % of the field (≥ {t.high_coverage_pct:g} %)",
            "tree",
            ("bsp_lse",),
        ),
        (
            "many disjoint weed clusters",
            f.clusters_per_ha >= t.many_clusters_per_ha,
            f"{f.dbscan_n_clusters} DBSCAN clusters, {f.clusters_per_ha:.0f} per ha (≥ {t.many_clusters_per_ha:g})",
            "tree",
            ("hexagon",),
        ),
        (
            "patches are large on average",
            f.mean_patch_m2 >= t.large_mean_patch_m2,
            f"mean patch {f.mean_patch_m2:.2f} m² (≥ {t.large_mean_patch_m2:g} m²)",
            "tree",
            ("bsp_lse",),
        ),
        (
            "highly variable patch size",
            f.patch_cv >= t.variable_patch_cv,
            f"patch size std/mean = {f.patch_cv:.1f} (≥ {t.variable_patch_cv:g})",
            "region",
            (),
        ),
    ]
    held = [c for c in checks if c[1]]
    avoid = tuple(sorted({a for c in held for a in c[4]}))
    if not held:
        return Recommendation(
            "quadtree",
            "wedgelet",
            avoid,
            (),
            (
                "no condition of the paper's Table 5 holds "
                f"(coverage {f.weed_coverage_pct:.1f} %, largest patch {f.largest_patch_pct:.0f} %, "
                f"{f.clusters_per_ha:.0f} clusters/ha, mean patch {f.mean_patch_m2:.2f} m², "
                f"size CV {f.patch_cv:.1f}); quadtree is the best on average (Table 2)"
            ),
            f,
        )
    family = held[0][3]
    pick, alt = ("voronoi", "bsp_region") if family == "region" else ("quadtree", "wedgelet")
    reason = "; ".join(f"{c[0]}: {c[2]}" for c in held)
    lead = {"region": "BSP region or Voronoi", "tree": "quadtree or wedgelet"}[family]
    reason = f"{lead} (Table 5, first condition: {held[0][0]}). {reason}"
    if avoid:
        reason += f". Avoid {', '.join(avoid)}"
    return Recommendation(pick, alt, avoid, tuple(c[0] for c in held), reason, f)


def recommend(field_path: str | Path, gsd_m: float) -> Recommendation:
    """Features of the label image at ``field_path`` (GSD ``gsd_m``) and the paper's advice."""
    field = Field.from_label_image(field_path, gsd_m)
    return recommend_for_features(field_features(field))
