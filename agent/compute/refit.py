"""Refitting the hyperparameters on every observation so far: the fit the settings ask for
(MAP or NUTS), the GP refactored under it unless the schedule keeps the factor, and a refit made
off the loop brought up to the map that went on meanwhile."""

from __future__ import annotations

import time
from dataclasses import asdict, replace

import numpy as np

from agent.compute.map_state import MapState, update_median_s
from agent.compute.settings import ComputeSettings
from agent.mapping.gp import Hyperparameters
from agent.mapping.hyper import fit_map
from agent.mapping.nuts import NutsWarmState, fit_nuts, subsample_indices
from agent.mapping.scalable import rebase


def fit_hyperparameters(state: MapState, settings: ComputeSettings) -> tuple[Hyperparameters, NutsWarmState | None]:
    """The settings' hyperparameter fit on every observation so far, and the chain to continue."""
    h = settings.hyper
    if h.method == "nuts":
        fit = fit_nuts(
            state.gp.X_unit,
            state.gp.y,
            **asdict(h.nuts),  # the sampler's numbers, by their names
            warm=state.nuts_warm,
            seed=settings.seed + state.frames,
            jitter=settings.gp.jitter,
            noise_scale=state.gp.noise_scale,
        )
        return fit.hyper, fit.warm_state
    idx = subsample_indices(state.gp.n, h.max_points)
    hyper = fit_map(
        np.asarray(state.gp.X_unit)[idx],
        np.asarray(state.gp.y)[idx],
        init=state.gp.hyper,
        max_iter=h.max_iter,
        jitter=settings.gp.jitter,
        noise_scale=np.asarray(state.gp.noise_scale)[idx],
    )
    return hyper, None


def refit(state: MapState, settings: ComputeSettings) -> MapState:
    """Re-estimate the hyperparameters on all observations and refactor the GP (unless the
    schedule keeps the factor: the new hyperparameters within its tolerance of the old); with
    ``gp.sparse_by_cost``, sparse once that is the cheaper map (``RefitSchedule.sparse_cheaper``)
    and from then on."""
    hyper, warm = fit_hyperparameters(state, settings)
    done = replace(state, frames_at_refit=state.frames, nuts_warm=warm, surprise_at_refit=state.surprise)
    schedule, gp = settings.refit, state.gp
    if schedule.keeps(gp.hyper, hyper) or schedule.keeps_posterior(gp, hyper):
        return done
    sparse = sparse_by_cost(state, gp.n, hyper, settings)
    return replace(done, gp=gp.refit(hyper, update_s=update_median_s(state), sparse=sparse))


def sparse_by_cost(state: MapState, n: int, hyper: Hyperparameters, settings: ComputeSettings) -> bool:
    """Whether ``gp.sparse_by_cost`` asks for the map of ``n`` observations after ``state``'s
    frames to be sparse under ``hyper``: once it is sparse, or where the sparse map is the
    cheaper (``RefitSchedule.sparse_cheaper``)."""
    gp = state.gp
    return settings.gp.sparse_by_cost and (
        gp.is_sparse or settings.refit.sparse_cheaper(n, state.frames, gp.inducing_count(hyper))
    )


def timed_refit(state: MapState, settings: ComputeSettings) -> tuple[MapState, float]:
    """``refit`` and the seconds it took (for a worker thread)."""
    t0 = time.perf_counter()
    refitted = refit(state, settings)
    return refitted, time.perf_counter() - t0


def adopt_refit(refitted: MapState, current: MapState) -> MapState:
    """A refit made off the loop from an earlier state, with what ``current`` observed since."""
    return replace(
        current,
        gp=rebase(refitted.gp, current.gp),
        frames_at_refit=refitted.frames_at_refit,
        nuts_warm=refitted.nuts_warm,
        surprise_at_refit=refitted.surprise_at_refit,
    )


def timed_adopt_refit(refitted: MapState, current: MapState) -> tuple[MapState, float]:
    """``adopt_refit`` and the seconds it took (for a worker thread)."""
    t0 = time.perf_counter()
    adopted = adopt_refit(refitted, current)
    return adopted, time.perf_counter() - t0
