"""Per-step mission figures: weed and map coverage, RMSE, mean posterior variance, distance, time.

The figures that need the simulator's ground truth (coverage, RMSE) come from an ``Evaluator``
the composition root supplies for a simulated world (``sim.truth.TruthEvaluator``); over a real
vehicle there is none, and those figures stay ``None``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Protocol

import numpy as np

from agent.camera.frame import Footprint

# a prescription is good once its zones hold this share of the weed, spraying at most this many
# times the area the truth's own zones spray
GOOD_RECALL_PCT = 95.0
GOOD_SPRAY_RATIO = 1.2


def is_good_prescription(recall_pct: float, sprayed_pct: float, oracle_sprayed_pct: float) -> bool:
    """Whether zones holding ``recall_pct`` of the weed and spraying ``sprayed_pct`` of the field
    are a good prescription, against the truth's own zones' ``oracle_sprayed_pct``."""
    return recall_pct >= GOOD_RECALL_PCT and sprayed_pct <= GOOD_SPRAY_RATIO * oracle_sprayed_pct


def mean_variance(var_map: np.ndarray, field_mask: np.ndarray) -> float:
    """Mean posterior variance over the field cells."""
    return float(np.mean(var_map[field_mask]))


@dataclass(frozen=True)
class StepMetrics:
    """The figures recorded after each step. Coverage and RMSE are ``None`` without ground truth."""

    step: int
    time_s: float
    budget_used_s: float
    n_observations: int
    x_m: float
    y_m: float
    distance_m: float
    weed_coverage_pct: float | None
    map_coverage_pct: float | None
    rmse: float | None
    mean_variance: float
    gp_s: float
    representation_s: float
    planning_s: float
    charged_compute_s: float
    travel_s: float
    alt_m: float | None = None  # the altitude of this step's frame (None: no frame, or not known)
    refit_s: float = 0.0  # the part of gp_s spent refitting hyperparameters at this step
    # the common yardstick (sim.prescription), None without a truth: the RMSE over the posterior
    # grid's field cells, and the share of the weed inside the map's treatment zones and of the
    # field they spray
    cell_rmse: float | None = None
    zone_recall_pct: float | None = None
    sprayed_pct: float | None = None

    def as_dict(self) -> dict[str, float | int | None]:
        return asdict(self)


class Evaluator(Protocol):
    """Fills a step's figures from what the agent does not know (a simulated world's truth).

    ``seen`` hears a footprint an earlier flight of the run saw (a resumed mission);
    ``evaluate`` is given each step's metrics, the posterior mean map, the step's frame
    footprint (None: no frame) and the map the treatment zones are drawn from (None: the mean
    map) and returns the metrics with its figures filled in."""

    def seen(self, footprint: Footprint) -> None: ...

    def figures(self) -> dict[str, float]:
        """The run's figures that do not change from step to step (for the summary)."""
        ...

    def evaluate(
        self,
        metrics: StepMetrics,
        mean_map: np.ndarray,
        footprint: Footprint | None,
        zones_map: np.ndarray | None = None,
    ) -> StepMetrics: ...
