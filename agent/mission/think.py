"""The compute of one mission step, pure: map state in, new map state and a decision out.

``update`` folds a frame into the map (GP and coverage mask); ``think`` refits hyperparameters
when due, builds the representation and plans the next waypoint. The mission machine
(``agent.mission.step``) decides when each runs and which of their measured time is charged to
the budget; the driver runs them in a worker thread.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Any

import numpy as np
from scipy.ndimage import binary_dilation

from agent.area import MissionArea
from agent.camera.frame import Footprint, Frame, footprint_side_m
from agent.camera.segmentation import observations
from agent.config import ConfigError, GPConfig, MissionConfig
from agent.mapping.gp import CrossSolve, GPMap, Hyperparameters, UnitFrame
from agent.mapping.grid import Grid
from agent.mapping.hyper import fit_map
from agent.mapping.nuts import NutsWarmState, fit_nuts, subsample_indices
from agent.mapping.representations.base import Partition, RepresentationError
from agent.mapping.representations.quadtree import QuadtreeSettings, build_quadtree
from agent.mapping.representations.registry import build_representation, make_settings
from agent.mapping.representations.sparse_grid import build_sparse_grid
from agent.mapping.representations.voronoi import build_voronoi
from agent.mapping.scalable import ScalableGP, make_gp, rebase
from agent.planning.coverage import CoverageMask
from agent.planning.ipp import (
    AltitudeLevel,
    Candidates,
    NothingLeftToSee,
    Plan,
    PlannerSettings,
    WeedObjective,
    plan_next,
)
from agent.planning.weed_gain import GainMap, WeedGainSettings, fine_factor, fine_grid, fitted_pitch_m

MIN_STEP_FRACTION = 0.5  # of the candidate spacing: a shorter step counts as no move

INDUCING_MARGIN_CELLS = 3  # the sparse GP's inducing points reach this far past the field edge


def inspect_footprint_m(mission: MissionConfig) -> float:
    """The side of a frame's footprint from the mission's lowest altitude (m)."""
    return footprint_side_m(mission.vehicle.inspect_alt_m, mission.camera.fov_deg)


@dataclass(frozen=True, eq=False)
class FineCoverage:
    """The ground the frames have seen on a raster ``factor`` times finer than the planner grid
    (cells of about a 24th of the footprint). A cell counts as seen once its centre lies inside
    a footprint: frames at tile centres overlap their neighbours, and every cell of the field
    lies within the tile whose frame holds it whole, so "nothing left unseen" means every pixel
    of the field was in a frame."""

    mask: CoverageMask
    factor: int

    @classmethod
    def empty(cls, grid: Grid, footprint_side_m: float) -> FineCoverage:
        k = fine_factor(grid, footprint_side_m)
        return cls(mask=CoverageMask.empty(fine_grid(grid, k)), factor=k)

    def mark(self, footprint: Footprint) -> FineCoverage:
        return FineCoverage(mask=self.mask.mark(footprint), factor=self.factor)


@dataclass(frozen=True)
class MapState:
    """Everything the agent has learnt so far. ``frames`` counts frames folded in."""

    gp: ScalableGP
    coverage: CoverageMask
    unit: UnitFrame
    frames: int = 0
    frames_at_refit: int = 0
    rep_settings: Any = None
    nuts_warm: NutsWarmState | None = None
    fine: FineCoverage | None = None  # what the weed objective counts as seen (from detection altitude)
    surveyed: FineCoverage | None = None  # ... and what any frame has seen (with altitudes above it)
    voronoi_seeds_px: np.ndarray | None = None  # the last Voronoi build's seeds, to warm-start the next
    weed_route_m: np.ndarray | None = None  # the weed objective's last route, to start the next from
    candidates: Candidates | None = None  # the last plan's candidates and graph, reused while they hold
    cross: CrossSolve | None = None  # the exact map solved against the last plan's points (PointCovariance)
    # The squared standardised residuals of the observations as they came in (their sum and how
    # many), and both as they were at the last refit: how much the data surprise the current fit.
    surprise: tuple[float, int] = (0.0, 0)
    surprise_at_refit: tuple[float, int] = (0.0, 0)
    # The seconds of the last exact map updates (``gp.sparse_update_budget_s`` judges their median).
    update_s: tuple[float, ...] = ()

    @classmethod
    def initial(cls, area: MissionArea, mission: MissionConfig) -> MapState:
        unit = UnitFrame.for_extent(area.width_m, area.height_m)
        grid_unit = unit.to_unit(area.grid.centers_m())
        gp = make_gp(
            grid_unit,
            Hyperparameters.prior_median(),
            jitter=mission.gp.jitter,
            sparse_above=mission.gp.sparse_above,
            grid_shape=area.grid.shape,
            inducing_region=binary_dilation(area.field_mask, iterations=INDUCING_MARGIN_CELLS),
            update_budget_s=mission.gp.sparse_update_budget_s,
        )
        side_m = inspect_footprint_m(mission)
        weed = mission.planner.objective == "weed"
        surveys = any(alt > mission.detect_alt_m for alt in mission.vehicle.levels_m)
        return cls(
            gp=gp,
            coverage=CoverageMask.empty(area.grid),
            unit=unit,
            rep_settings=representation_settings(area, mission),
            fine=FineCoverage.empty(area.grid, side_m) if weed else None,
            surveyed=FineCoverage.empty(area.grid, side_m) if weed and surveys else None,
        )

    def mean_map(self, area: MissionArea) -> np.ndarray:
        return np.asarray(self.gp.grid_mean).reshape(area.grid.shape)

    def var_map(self, area: MissionArea) -> np.ndarray:
        return np.asarray(self.gp.grid_var).reshape(area.grid.shape)


@dataclass(frozen=True)
class Thought:
    """What ``think`` decided, with the time each stage took (seconds of compute)."""

    state: MapState
    partition: Partition | None
    plan: Plan | None
    refit_s: float
    representation_s: float
    planning_s: float
    background_refit_s: float = 0.0  # a refit made off the loop, adopted at this step


def update(
    state: MapState,
    frame: Frame,
    *,
    cells_per_side: int,
    noise_scale: float = 1.0,
    finds_weed: bool = True,
) -> tuple[MapState, np.ndarray, np.ndarray]:
    """Fold one frame into the map: its samples with noise variance ``σn² · noise_scale``; its
    footprint counts as seen by the weed objective only if the frame ``finds_weed`` (taken from
    detection altitude). Returns the new state and the samples taken from the frame."""
    xy_m, weed = observations(frame, cells_per_side)
    return fold_samples(state, frame.footprint, xy_m, weed, noise_scale=noise_scale, finds_weed=finds_weed), xy_m, weed


def fold_samples(
    state: MapState,
    footprint: Footprint,
    xy_m: np.ndarray,
    weed_fraction: np.ndarray,
    *,
    noise_scale: float = 1.0,
    finds_weed: bool = True,
) -> MapState:
    """Fold one frame's samples (taken over ``footprint``) into the map; see ``update``."""
    n = weed_fraction.shape[0]
    z2 = _standardised_residuals2(state, xy_m, weed_fraction, noise_scale)
    t0 = time.perf_counter()
    gp = state.gp.add(
        state.unit.to_unit(xy_m), weed_fraction, np.full(n, float(noise_scale)), update_s=update_median_s(state)
    )
    update_s = state.update_s
    if not state.gp.is_sparse and n:
        update_s = (*update_s, time.perf_counter() - t0)[-UPDATE_TIMES_KEPT:]
    surprise = (state.surprise[0] + float(z2.sum()), state.surprise[1] + n)
    return mark_seen(replace(state, gp=gp, surprise=surprise, update_s=update_s), footprint, finds_weed=finds_weed)


UPDATE_TIMES_KEPT = 9  # the exact map's last updates whose median the sparse switch judges


def update_median_s(state: MapState) -> float | None:
    """The median seconds of the exact map's last ``UPDATE_TIMES_KEPT`` updates (None before
    that many): what ``gp.sparse_update_budget_s`` is compared with."""
    if len(state.update_s) < UPDATE_TIMES_KEPT:
        return None
    return float(np.median(state.update_s))


def _standardised_residuals2(state: MapState, xy_m: np.ndarray, y: np.ndarray, noise_scale: float) -> np.ndarray:
    """``(y − μ)² / (σ² + σn²·r)`` of new samples under the current posterior, read from the grid
    posterior at the samples' cells (no solve: the grid posterior is kept up to date anyway),
    clipped at ``SURPRISE_CLIP`` (3σ)."""
    grid = state.coverage.grid
    iy, ix = grid.cell_of(np.asarray(xy_m, dtype=float))
    k = iy * grid.nx + ix
    mean = np.asarray(state.gp.grid_mean)[k]
    var = np.asarray(state.gp.grid_var)[k] + state.gp.hyper.noise_var * noise_scale
    z2 = (np.asarray(y, dtype=float) - mean) ** 2 / np.maximum(var, 1e-12)
    return np.minimum(z2, SURPRISE_CLIP)  # a weed patch's edge is one outlier, not a wrong fit


def mark_seen(state: MapState, footprint: Footprint, *, finds_weed: bool = True) -> MapState:
    """The map with one more frame's ground counted as seen (the GP left as it is)."""
    coverage = state.coverage.mark(footprint)
    fine = state.fine.mark(footprint) if state.fine is not None and finds_weed else state.fine
    surveyed = None if state.surveyed is None else state.surveyed.mark(footprint)
    return replace(state, coverage=coverage, fine=fine, surveyed=surveyed, frames=state.frames + 1)


SURPRISE_MIN_SAMPLES = 16  # the adaptive schedule judges surprise on at least this many samples
POSTERIOR_CHECK_CELLS = 256  # grid cells the posterior change of a refit is measured on first
SURPRISE_CLIP = 9.0  # squared standardised residuals count up to 3σ (their mean is then 0.97 under the fit)


@dataclass(frozen=True)
class RefitSchedule:
    """When the hyperparameters are refitted (``gp.refit_schedule``; see ``GPConfig``)."""

    every: int = 10
    adaptive: bool = False
    growth: float = 1.5
    surprise: float = 2.5
    tol: float = 0.0

    @classmethod
    def from_config(cls, gp: GPConfig) -> RefitSchedule:
        adaptive = gp.refit_schedule == "adaptive"
        return cls(gp.refit_every, adaptive, gp.refit_growth, gp.refit_surprise, gp.refit_tol if adaptive else 0.0)

    def due(self, state: MapState) -> bool:
        """Whether to refit now (there must be data, and ``every`` frames since the last refit)."""
        if state.gp.n < 2 or state.frames - state.frames_at_refit < self.every:
            return False
        if not self.adaptive or state.frames_at_refit == 0:
            return True
        if state.frames >= self.growth * state.frames_at_refit:
            return True
        total, count = state.surprise[0] - state.surprise_at_refit[0], state.surprise[1] - state.surprise_at_refit[1]
        if count < SURPRISE_MIN_SAMPLES:
            return False
        return total / count > self.surprise  # residuals wider than the fit allows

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


def fit_hyperparameters(state: MapState, mission: MissionConfig) -> tuple[Hyperparameters, NutsWarmState | None]:
    """The mission's hyperparameter fit on every observation so far, and the chain to continue."""
    h = mission.gp.hyper
    if h.method == "nuts":
        fit = fit_nuts(
            state.gp.X_unit,
            state.gp.y,
            num_warmup=h.nuts.num_warmup,
            num_samples=h.nuts.num_samples,
            warm_warmup=h.nuts.warm_warmup,
            summary=h.nuts.summary,
            max_tree_depth=h.nuts.max_tree_depth,
            max_points=h.nuts.max_points,
            warm=state.nuts_warm,
            seed=mission.seed + state.frames,
            jitter=mission.gp.jitter,
            noise_scale=state.gp.noise_scale,
        )
        return fit.hyper, fit.warm_state
    idx = subsample_indices(state.gp.n, h.max_points)
    hyper = fit_map(
        np.asarray(state.gp.X_unit)[idx],
        np.asarray(state.gp.y)[idx],
        init=state.gp.hyper,
        max_iter=h.max_iter,
        jitter=mission.gp.jitter,
        noise_scale=np.asarray(state.gp.noise_scale)[idx],
    )
    return hyper, None


def refit(state: MapState, mission: MissionConfig) -> MapState:
    """Re-estimate the hyperparameters on all observations and refactor the GP (unless the
    schedule keeps the factor: the new hyperparameters within its tolerance of the old)."""
    hyper, warm = fit_hyperparameters(state, mission)
    done = replace(state, frames_at_refit=state.frames, nuts_warm=warm, surprise_at_refit=state.surprise)
    schedule = RefitSchedule.from_config(mission.gp)
    if schedule.keeps(state.gp.hyper, hyper) or schedule.keeps_posterior(state.gp, hyper):
        return done
    return replace(done, gp=state.gp.refit(hyper, update_s=update_median_s(state)))


def timed_refit(state: MapState, mission: MissionConfig) -> tuple[MapState, float]:
    """``refit`` and the seconds it took (for a worker thread)."""
    t0 = time.perf_counter()
    refitted = refit(state, mission)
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


POINTS_KEPT = 4  # a cross solve holding this many times the points asked for starts afresh


class PointCovariance:
    """The planner's ``covariance(points_m)`` of the exact map, from the cross solve the last
    step left (``MapState.cross``): extended by the observations added since, with the points it
    lacks solved and added (the planner's points change by a few a step), so a step costs
    O(k·N·q) for the solve instead of O(N²·q). ``cross`` is what the next step starts from.
    The sparse map's covariance is asked directly."""

    def __init__(self, gp: ScalableGP, unit: UnitFrame, last: CrossSolve | None) -> None:
        self.gp, self.unit, self.cross = gp, unit, last

    def __call__(self, points_m: np.ndarray) -> np.ndarray:
        q = self.unit.to_unit(np.asarray(points_m, dtype=float))
        exact = self.gp.impl
        if not isinstance(exact, GPMap):
            return self.gp.covariance(q)
        last = self.cross
        if last is None or not exact.extends(last) or last.q_unit.shape[0] > POINTS_KEPT * max(1, q.shape[0]):
            self.cross = exact.cross_solve(q)
            return exact.covariance_of(self.cross, np.arange(q.shape[0]))
        cross = exact.cross_solve(last.q_unit, last)
        held = {row.tobytes(): i for i, row in enumerate(cross.q_unit)}
        idx = np.array([held.get(row.tobytes(), -1) for row in q], dtype=np.intp)
        missing = np.flatnonzero(idx < 0)
        if missing.size:
            fresh = np.unique(q[missing], axis=0)
            base = cross.q_unit.shape[0]
            cross = cross.with_points(exact.cross_solve(fresh))
            held.update({row.tobytes(): base + i for i, row in enumerate(fresh)})
            idx = np.array([held[row.tobytes()] for row in q], dtype=np.intp)
        self.cross = cross
        return exact.covariance_of(cross, idx)


def timed_adopt_refit(refitted: MapState, current: MapState) -> tuple[MapState, float]:
    """``adopt_refit`` and the seconds it took (for a worker thread)."""
    t0 = time.perf_counter()
    adopted = adopt_refit(refitted, current)
    return adopted, time.perf_counter() - t0


def representation_settings(area: MissionArea, mission: MissionConfig) -> Any:
    """The settings object of the mission's representation; ``ConfigError`` if its section is bad."""
    rep = mission.representation
    if rep.kind == "quadtree":
        q = rep.quadtree
        return QuadtreeSettings(max_depth=quadtree_depth(area, mission), mean_tol=q.mean_tol, var_tol=q.var_tol)
    try:
        return make_settings(rep.kind, getattr(rep, rep.kind))
    except (RepresentationError, ValueError) as exc:
        raise ConfigError([f"representation.{rep.kind}: {exc}"]) from None


def represent(state: MapState, area: MissionArea, mission: MissionConfig) -> Partition:
    """The discrete representation of the current posterior (the sparse grid while it is young)."""
    rep = mission.representation
    mean, var = state.mean_map(area), state.var_map(area)
    if state.frames < rep.fallback_samples:
        return build_sparse_grid(area.grid, mean, var, cells_per_side=rep.fallback_cells_per_side)
    settings = state.rep_settings if state.rep_settings is not None else representation_settings(area, mission)
    if rep.kind == "quadtree":
        return build_quadtree(area.grid, mean, var, settings)
    if rep.kind == "voronoi":
        return build_voronoi(area.grid, mean, var, settings, warm_seeds_px=state.voronoi_seeds_px)
    return build_representation(rep.kind, area.grid, mean, var, settings)


def planner_settings(mission: MissionConfig) -> PlannerSettings:
    p = mission.planner
    spacing_m = p.candidate_spacing_m or inspect_footprint_m(mission) / 2.0
    return PlannerSettings(
        horizon=p.horizon,
        lambda_cost=p.lambda_cost,
        lambda_visit=p.lambda_visit,
        max_paths=p.max_paths,
        candidate_spacing_m=spacing_m,
    )


def weed_objective(
    state: MapState,
    area: MissionArea,
    mission: MissionConfig,
    pending: Footprint | None,
    alt_m: float | None = None,
) -> WeedObjective | None:
    """The weed-seeking objective's inputs when the mission plans with it, else None: the gain
    map on the fine coverage raster (``pending`` counted as seen), the footprint and the tiles,
    at each altitude the mission may fly (the vehicle at ``alt_m``, None: the take-off altitude).

    A frame from detection altitude gains the weed it is expected to find; one from higher up
    finds none, so it gains what the map does not know yet, ``A·(κ·σ + β)`` on ground no frame
    has seen: the survey that tells the inspection where to look."""
    p, v = mission.planner, mission.vehicle
    if p.objective != "weed" or state.fine is None:
        return None
    fine = state.fine if pending is None or not pending.finds_weed(mission.detect_alt_m) else state.fine.mark(pending)
    settings = WeedGainSettings(kappa=p.weed.kappa, floor=p.weed.floor, frame_s=p.weed.frame_s)
    k = fine.factor
    # The ground to see: every cell holding field ground (of the area as planned: less any ground
    # the geofence refused); where the area does not say, the ring of cells around the mask too,
    # as the field's edge cells hold field ground beyond their centres.
    ground = area.ground_mask if area.ground_mask is not None else _ground(area.field_mask)
    if ground.shape not in (area.grid.shape, fine.mask.grid.shape):  # another raster's: by its cells
        ground = _ground(area.field_mask)
    mean, var = state.mean_map(area), state.var_map(area)
    gain = GainMap.from_blocks(fine.mask.grid, k, mean, var, ground, fine.mask.seen, settings)
    extent_m = (area.grid.nx * area.grid.cell_m, area.grid.ny * area.grid.cell_m)

    def side(alt: float) -> float:
        return footprint_side_m(alt, mission.camera.fov_deg)

    levels = []
    if len(v.levels_m) > 1:
        survey_gain = None
        if state.surveyed is not None:
            surveyed = state.surveyed if pending is None else state.surveyed.mark(pending)
            w = p.weed.survey_weight
            survey = replace(settings, kappa=w * settings.kappa, floor=w * settings.floor)
            survey_gain = GainMap.from_blocks(
                fine.mask.grid, k, np.zeros_like(mean), var, ground, fine.mask.seen | surveyed.mask.seen, survey
            )
        for alt in v.levels_m[1:]:
            level_gain = gain if alt <= mission.detect_alt_m else survey_gain
            assert level_gain is not None  # a survey altitude has its raster (MapState.initial)
            levels.append(
                AltitudeLevel(
                    alt_m=alt,
                    footprint_side_m=side(alt),
                    tile_m=fitted_pitch_m(extent_m, side(alt), p.weed.tile_overlap_m),
                    gain=level_gain,
                )
            )
    lowest = v.inspect_alt_m
    several = len(v.levels_m) > 1
    return WeedObjective(
        gain=gain,
        footprint_side_m=side(lowest),
        speed_m_s=v.speed_m_s,
        settings=settings,
        grid=area.grid,
        tile_m=fitted_pitch_m(extent_m, side(lowest), p.weed.tile_overlap_m),
        alt_m=lowest if several else None,
        here_alt_m=(alt_m if alt_m is not None else v.alt_m) if several else None,
        climb_m_s=v.climb_m_s,
        levels=tuple(levels),
        local=p.weed.local,
        hop_margin=p.weed.hop_margin,
        route_m=state.weed_route_m,
        admits=admission(area, mission),
        lengths_m=flown_lengths(area, mission),
    )


def flown_lengths(area: MissionArea, mission: MissionConfig) -> Callable[[np.ndarray, np.ndarray], np.ndarray] | None:
    """The flown length from a point to each of several, around the area's no-fly zones (None
    where the area has no geometry: straight)."""
    geometry = area.geometry
    if geometry is None or not geometry.exclusions_m:
        return None
    free = geometry.free_space(mission.failsafe.geofence_margin_m)
    return lambda a_m, bs_m: np.asarray(free.lengths_m(a_m, bs_m, unreachable=np.inf), dtype=float)


WAYPOINT_CLEARANCE_M = 0.5  # a frame's waypoint this far from any no-fly zone: the backends' arrival tolerance


def admission(area: MissionArea, mission: MissionConfig) -> Callable[[np.ndarray], np.ndarray] | None:
    """Which points the planner may propose: ``WAYPOINT_CLEARANCE_M`` or more from every no-fly
    zone, so that a vehicle arriving within its tolerance is still outside it, and within the
    fence (None where the area has no geometry: its field mask already says)."""
    geometry = area.geometry
    if geometry is None:
        return None
    margin_m = mission.failsafe.geofence_margin_m
    return lambda xy_m: geometry.admits(xy_m, margin_m, WAYPOINT_CLEARANCE_M)


@lru_cache(maxsize=8)
def _ground_cached(shape: tuple[int, int], mask_bytes: bytes) -> np.ndarray:
    mask = np.frombuffer(mask_bytes, dtype=bool).reshape(shape)
    out = binary_dilation(mask, iterations=1)
    out.flags.writeable = False
    return out


def _ground(field_mask: np.ndarray) -> np.ndarray:
    """The field mask grown by one cell (read-only), computed once per mask."""
    m = np.ascontiguousarray(field_mask, dtype=bool)
    return _ground_cached(m.shape, m.tobytes())


def quadtree_depth(area: MissionArea, mission: MissionConfig) -> int:
    """The deepest quadtree level whose leaves are about ``min_leaf_m`` (the footprint) on a side.

    Leaves are candidate viewpoints: much smaller than a footprint, every path of a few steps
    stays inside ground already seen and the revisit penalty leaves the planner nowhere to go.
    """
    q = mission.representation.quadtree
    leaf_m = q.min_leaf_m or inspect_footprint_m(mission)
    side_m = area.grid.cell_m * area.grid.nx
    depth = int(round(np.log2(max(side_m / leaf_m, 1.0))))
    return int(np.clip(depth, 1, q.max_depth))


def think(
    state: MapState,
    area: MissionArea,
    mission: MissionConfig,
    *,
    position_m: tuple[float, float],
    alt_m: float | None = None,
    pending: Footprint | None = None,
    plan: bool = True,
    refit_here: bool = True,
) -> Thought:
    """Refit when due, build the representation and plan from ``position_m``.

    ``alt_m`` is the vehicle's altitude there (None: the take-off altitude). ``pending`` is a
    footprint the vehicle is about to see (overlapped accounting plans the next
    leg while flying this one); the planner treats it as covered. ``plan=False`` (the lawnmower)
    only refits. ``refit_here=False`` leaves refits to a worker off the loop.
    """
    t0 = time.perf_counter()
    if refit_here and RefitSchedule.from_config(mission.gp).due(state):
        state = refit(state, mission)
        t1 = time.perf_counter()
    else:
        t0 = t1 = time.perf_counter()  # no refit: none of this step's compute is a refit's
    if not plan:
        return Thought(state, None, None, t1 - t0, 0.0, 0.0)
    partition = represent(state, area, mission)
    descriptor = partition.descriptor or {}
    if mission.representation.kind == "voronoi" and "seeds" in descriptor:
        state = replace(state, voronoi_seeds_px=descriptor["seeds"])
    t2 = time.perf_counter()
    coverage = state.coverage if pending is None else state.coverage.mark(pending)
    settings = planner_settings(mission)
    gp, unit = state.gp, state.unit
    here = np.asarray(position_m, dtype=float)

    covariance = PointCovariance(gp, unit, state.cross)

    here_alt_m = alt_m if alt_m is not None else mission.vehicle.alt_m
    weed = weed_objective(state, area, mission, pending, here_alt_m)
    try:
        decision = plan_next(
            here,
            partition,
            area.field_mask,
            covariance,
            gp.hyper.noise_var,
            coverage,
            settings,
            weed=weed,
            last=state.candidates,
            admits=admission(area, mission),
        )
    except NothingLeftToSee:
        return Thought(state, partition, None, t1 - t0, t2 - t1, time.perf_counter() - t2)
    climbs = decision.alt_m is not None and decision.alt_m != here_alt_m
    spacing_m = settings.candidate_spacing_m
    assert spacing_m is not None  # planner_settings always gives one
    if not climbs and np.hypot(*(decision.waypoint_m - here)) < MIN_STEP_FRACTION * spacing_m:
        # The representation offers no move (one leaf over a smooth map, say): the sparse grid does.
        partition = build_sparse_grid(
            area.grid,
            state.mean_map(area),
            state.var_map(area),
            cells_per_side=mission.representation.fallback_cells_per_side,
        )
        decision = plan_next(
            here,
            partition,
            area.field_mask,
            covariance,
            gp.hyper.noise_var,
            coverage,
            settings,
            weed=weed,
            last=decision.candidates or state.candidates,
            admits=admission(area, mission),
        )
    if decision.route_m is not None:
        state = replace(state, weed_route_m=decision.route_m)
    if decision.candidates is not None:
        state = replace(state, candidates=decision.candidates)
    state = replace(state, cross=covariance.cross)
    t3 = time.perf_counter()
    return Thought(state, partition, decision, t1 - t0, t2 - t1, t3 - t2)
