"""The simulator's ground truth and the figures measured against it: weed and map coverage of the
frames so far, the RMSE of the posterior mean on fixed random points.

Coverage is counted at the ground truth's own resolution (pixels), so it is exact. Only a
simulated world has a truth: the composition root (``agent.app``) gives a mission flown over one
a ``TruthEvaluator`` (an ``agent.metrics.Evaluator``); a real flight records the figures that need
none (variance, distance, time).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from scipy.ndimage import map_coordinates

from agent.camera.frame import Footprint
from agent.mapping.grid import Grid
from agent.metrics import GOOD_RECALL_PCT, StepMetrics
from sim.prescription import EXPORT_ZONES, Prescription, Yardstick, ZoneRule


@dataclass(frozen=True)
class GroundTruth:
    """What the metrics need of a simulated field.

    ``weed_px`` and ``field_px`` are bool masks at the truth's resolution; ``footprint_px`` maps a
    footprint to the ``(rows, cols)`` slices it covers there. ``eval_points_m`` are the fixed random
    points of the RMSE and ``eval_truth`` the true weed fraction at each of them.
    """

    weed_px: np.ndarray
    field_px: np.ndarray
    footprint_px: Callable[[Footprint], tuple[slice, slice]]
    eval_points_m: np.ndarray
    eval_truth: np.ndarray
    gsd_m: float | None = None  # the pixels' side; None: no yardstick (cell RMSE, prescription) kept


class CoverageTally:
    """Which truth pixels some footprint has seen, with running counts of weed and field pixels.

    Map coverage counts every frame. Weed coverage counts a weed pixel only once a frame from at
    or below ``detect_alt_m`` has seen it (a footprint of unknown altitude counts as such): a
    frame from higher up informs the map, but at its coarser ground sample distance finds no
    weed. ``detect_alt_m`` None: every frame finds weed."""

    def __init__(self, truth: GroundTruth, *, detect_alt_m: float | None = None) -> None:
        self._truth = truth
        self._detect_alt_m = detect_alt_m
        self._seen = np.zeros(truth.weed_px.shape, dtype=bool)
        self._found = np.zeros(truth.weed_px.shape, dtype=bool)  # seen from detection altitude
        self._weed_total = int(np.count_nonzero(truth.weed_px))
        self._field_total = int(np.count_nonzero(truth.field_px))
        self._weed_seen = 0
        self._field_seen = 0

    def add(self, footprint: Footprint) -> None:
        rows, cols = self._truth.footprint_px(footprint)
        fresh = ~self._seen[rows, cols]
        self._field_seen += int(np.count_nonzero(fresh & self._truth.field_px[rows, cols]))
        self._seen[rows, cols] = True
        if footprint.finds_weed(self._detect_alt_m):
            new = ~self._found[rows, cols]
            self._weed_seen += int(np.count_nonzero(new & self._truth.weed_px[rows, cols]))
            self._found[rows, cols] = True

    @property
    def weed_coverage_pct(self) -> float:
        return 100.0 * self._weed_seen / self._weed_total if self._weed_total else 100.0

    @property
    def map_coverage_pct(self) -> float:
        return 100.0 * self._field_seen / self._field_total if self._field_total else 100.0


def sample_grid(grid: Grid, values: np.ndarray, points_m: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of a grid map (``grid.shape``) at ``(n, 2)`` points in field metres."""
    x0, y0 = grid.origin_m
    cols = (points_m[:, 0] - x0) / grid.cell_m - 0.5
    rows = (points_m[:, 1] - y0) / grid.cell_m - 0.5
    return map_coordinates(np.asarray(values, float), [rows, cols], order=1, mode="nearest")


def rmse(estimate: np.ndarray, truth: np.ndarray) -> float:
    """Root-mean-square error between two arrays of the same shape."""
    if estimate.shape != truth.shape:
        raise ValueError(f"expected matching shapes, got {estimate.shape} and {truth.shape}")
    return float(np.sqrt(np.mean((np.asarray(estimate) - np.asarray(truth)) ** 2)))


class TruthEvaluator:
    """The ground-truth figures of each step (simulation only): weed and map coverage of the
    frames so far, the RMSE of the posterior mean on the fixed random points (``rmse``: the truth
    there is the weed share of a sample's window, which depends on the samples a frame gives),
    and, where the truth knows its pixel size and ``cells`` are given, the common yardstick of
    ``sim.prescription``: the RMSE over the grid's cells (``cell_rmse``) and the prescription the
    map's treatment zones make (``zone_recall_pct``, ``sprayed_pct``; redrawn only when the cells
    above the threshold change). ``figures`` has the truth's own prescription on that grid."""

    def __init__(
        self,
        truth: GroundTruth,
        grid: Grid,
        *,
        detect_alt_m: float | None = None,
        cells: np.ndarray | None = None,
        zones: ZoneRule = EXPORT_ZONES,
    ) -> None:
        self._truth = truth
        self._grid = grid
        self._tally = CoverageTally(truth, detect_alt_m=detect_alt_m)
        self._zones = zones
        self._yardstick = None
        if truth.gsd_m is not None and cells is not None:
            self._yardstick = Yardstick.build(truth.weed_px, truth.field_px, truth.gsd_m, grid, cells)
        self._above: np.ndarray | None = None
        self._prescription: Prescription | None = None

    def figures(self) -> dict[str, float]:
        """The run's figures that do not change from step to step: the truth's own prescription,
        and the least area a perfect map's zones spray to hold ``GOOD_RECALL_PCT`` of the weed
        (a good prescription is possible only where that is at most ``GOOD_SPRAY_RATIO`` times
        the truth's own zones)."""
        if self._yardstick is None:
            return {}
        z = self._zones  # the truth's zones at treat_above: what a perfect map sprays at the agronomic threshold
        oracle = self._yardstick.oracle(treat_above=z.treat_above, buffer_m=z.buffer_m, min_area_m2=z.min_area_m2)
        # the least a perfect map sprays to hold a good prescription's share of the weed
        best = self._yardstick.oracle_holding(
            GOOD_RECALL_PCT, treat_above=z.treat_above, buffer_m=z.buffer_m, min_area_m2=z.min_area_m2
        )
        return {
            "oracle_zone_recall_pct": oracle.recall_pct,
            "oracle_sprayed_pct": oracle.sprayed_pct,
            "perfect_map_good_recall_pct": best.recall_pct,
            "perfect_map_good_sprayed_pct": best.sprayed_pct,
        }

    def _prescribe(self, mean_map: np.ndarray) -> Prescription:
        assert self._yardstick is not None
        z = self._zones
        mean_map = np.asarray(mean_map)
        threshold = z.threshold(mean_map[self._yardstick.cells])
        above = mean_map > threshold
        if self._prescription is None or self._above is None or not np.array_equal(above, self._above):
            self._prescription = self._yardstick.prescription(
                mean_map, treat_above=threshold, buffer_m=z.buffer_m, min_area_m2=z.min_area_m2
            )
            self._above = above
        return self._prescription

    def seen(self, footprint: Footprint) -> None:
        """Count a footprint an earlier flight saw."""
        self._tally.add(footprint)

    def evaluate(
        self,
        metrics: StepMetrics,
        mean_map: np.ndarray,
        footprint: Footprint | None,
        zones_map: np.ndarray | None = None,
    ) -> StepMetrics:
        """``metrics`` with the truth's figures after the frame over ``footprint`` (None: no
        frame): the RMSEs of ``mean_map``, the prescription of the zones ``zones_map`` draws
        (None, or zones not drawn from the frames: ``mean_map``'s)."""
        if footprint is not None:
            self._tally.add(footprint)
        estimate = sample_grid(self._grid, mean_map, self._truth.eval_points_m)
        out = replace(
            metrics,
            weed_coverage_pct=self._tally.weed_coverage_pct,
            map_coverage_pct=self._tally.map_coverage_pct,
            rmse=rmse(estimate, self._truth.eval_truth),
        )
        if self._yardstick is None:
            return out
        zones = self._prescribe(mean_map if zones_map is None or not self._zones.from_frames else zones_map)
        return replace(
            out,
            cell_rmse=self._yardstick.rmse(mean_map),
            zone_recall_pct=zones.recall_pct,
            sprayed_pct=zones.sprayed_pct,
        )
