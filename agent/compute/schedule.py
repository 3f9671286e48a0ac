"""When the hyperparameters are refitted: every so many frames, or adaptively (when the data
surprise the current fit), and whether a new fit changes the map enough to refactor it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from agent.mapping.gp import GPMap, Hyperparameters
from agent.mapping.scalable import ScalableGP

if TYPE_CHECKING:
    from agent.compute.map_state import MapState

SURPRISE_MIN_SAMPLES = 16  # the adaptive schedule judges surprise on at least this many samples
POSTERIOR_CHECK_CELLS = 256  # grid cells the posterior change of a refit is measured on first


@dataclass(frozen=True)
class RefitSchedule:
    """When the hyperparameters are refitted (``gp.refit_schedule``; see ``GPConfig``). Once the
    map is sparse, a refit is due only when the frames have also grown by ``sparse_growth``
    times since the last one (``gp.sparse_refit_growth``; 1: as for the exact map)."""

    every: int = 10
    adaptive: bool = False
    growth: float = 1.5
    surprise: float = 2.5
    tol: float = 0.0
    sparse_growth: float = 1.0

    def due(self, state: MapState) -> bool:
        """Whether to refit now (there must be data, and ``every`` frames since the last refit)."""
        if state.gp.n < 2 or state.frames - state.frames_at_refit < self.every:
            return False
        if state.gp.is_sparse and state.frames < self.sparse_growth * state.frames_at_refit:
            return False  # a sparse map's refactorisation costs O(n·m² + m²·M): only as the data grow
        if not self.adaptive or state.frames_at_refit == 0:
            return True
        if state.frames >= self.growth * state.frames_at_refit:
            return True
        total, count = state.surprise[0] - state.surprise_at_refit[0], state.surprise[1] - state.surprise_at_refit[1]
        if count < SURPRISE_MIN_SAMPLES:
            return False
        return total / count > self.surprise  # residuals wider than the fit allows

    def sparse_cheaper(self, n: int, frames: int, inducing: int) -> bool:
        """Whether a sparse map of ``inducing`` points costs less per frame than the exact map
        of ``n`` observations after ``frames`` frames, by the terms that grow with the grid's M
        cells (a step's update and the refits' refactorisations, amortised per frame):

            exact:  k·n + n² / every                            (refactorised every ``every`` frames)
            sparse: k·m + m² / max(every, (sparse_growth − 1)·frames)   (only as the frames grow)

        with ``k = n / frames`` observations a frame and ``m = inducing``. Deterministic: it
        follows the operation counts, not the clock."""
        if n < 1 or frames < 1 or inducing < 1:
            return False
        k = n / frames
        exact = k * n + n * n / self.every
        interval = max(float(self.every), (self.sparse_growth - 1.0) * frames)
        sparse = k * inducing + inducing * inducing / interval
        return exact > sparse

    def keeps(self, old: Hyperparameters, new: Hyperparameters) -> bool:
        """Whether ``new`` is close enough to ``old`` to keep the current factor (``tol``)."""
        if self.tol <= 0.0:
            return False
        pairs = ((old.signal_var, new.signal_var), (old.lengthscale, new.lengthscale), (old.noise_var, new.noise_var))
        return all(abs(np.log(b / a)) <= np.log1p(self.tol) for a, b in pairs)

    def keeps_posterior(self, gp: ScalableGP, new: Hyperparameters) -> bool:
        """Whether ``new`` changes the exact map's posterior by less than ``tol`` (of the prior
        standard deviation, mean and standard deviation alike) on ``POSTERIOR_CHECK_CELLS``
        cells spread over the grid, measured before the O(N²·M) rebuild would be paid."""
        impl = gp.impl
        if self.tol <= 0.0 or not isinstance(impl, GPMap) or impl.n == 0:
            return False
        m = impl.grid_unit.shape[0]
        idx = np.unique(np.linspace(0, m - 1, min(POSTERIOR_CHECK_CELLS, m)).astype(np.intp))
        after = impl.predict_refit(new, impl.grid_unit[idx])
        if after is None:
            return False
        mean, var = after
        scale = float(np.sqrt(impl.hyper.signal_var))
        d_mean = np.max(np.abs(mean - impl.grid_mean[idx]))
        d_sd = np.max(np.abs(np.sqrt(var) - np.sqrt(impl.grid_var[idx])))
        return bool(max(d_mean, d_sd) <= self.tol * scale)
