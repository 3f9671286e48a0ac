"""What the agent has learnt so far (``MapState``: the GP, the ground seen and the weed the frames
saw there), and how a frame is folded into it (``update``, ``fold_samples``, ``fold_cells``,
``mark_seen``)."""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
from scipy.ndimage import binary_dilation

from agent.area import MissionArea
from agent.camera.frame import Footprint, Frame
from agent.camera.segmentation import observations
from agent.compute.map_memory import MAX_INDUCING, map_limits
from agent.compute.seen_shares import CellBlock, SeenShares, frame_cells
from agent.compute.settings import ComputeSettings
from agent.mapping.gp import CrossSolve, Hyperparameters, UnitFrame
from agent.mapping.grid import Grid
from agent.mapping.nuts import NutsWarmState
from agent.mapping.scalable import ScalableGP, make_gp
from agent.planning.coverage import CoverageMask
from agent.planning.ipp import Candidates
from agent.planning.weed_gain import fine_factor, fine_grid

INDUCING_MARGIN_CELLS = 3  # the sparse GP's inducing points reach this far past the field edge
UPDATE_TIMES_KEPT = 9  # the exact map's last updates whose median the sparse switch judges
GRID_DTYPE = np.float32  # the map's large matrix (N × M exact, m × M sparse)
GRID_BYTES = np.dtype(GRID_DTYPE).itemsize
SURPRISE_CLIP = 9.0  # squared standardised residuals count up to 3σ (their mean is then 0.97 under the fit)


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
    shares: SeenShares | None = None  # the weed the frames from detection altitude saw, per grid cell

    @classmethod
    def initial(cls, area: MissionArea, settings: ComputeSettings) -> MapState:
        unit = UnitFrame.for_extent(area.width_m, area.height_m)
        grid_unit = unit.to_unit(area.grid.centers_m())
        g = settings.gp
        limits = None
        if g.max_map_bytes is not None:
            limits = map_limits(g.max_map_bytes, cells=area.grid.size, grid_bytes=GRID_BYTES)
        gp = make_gp(
            grid_unit,
            Hyperparameters.prior_median(),
            jitter=g.jitter,
            sparse_above=g.sparse_above,
            grid_shape=area.grid.shape,
            inducing_region=binary_dilation(area.field_mask, iterations=INDUCING_MARGIN_CELLS),
            update_budget_s=g.sparse_update_budget_s,
            spacing_per_lengthscale=g.sparse_spacing_per_lengthscale,
            max_inducing=MAX_INDUCING if limits is None else max(1, limits.max_inducing),
            max_exact_n=None if limits is None else limits.max_exact_n,
            lookahead_n=g.refit_lookahead_n,
            grid_dtype=GRID_DTYPE,
        )
        side_m = settings.footprint_m
        weed = settings.weed is not None
        surveys = any(alt > settings.detect_alt_m for alt in settings.levels_m)
        return cls(
            gp=gp,
            coverage=CoverageMask.empty(area.grid),
            unit=unit,
            fine=FineCoverage.empty(area.grid, side_m) if weed else None,
            surveyed=FineCoverage.empty(area.grid, side_m) if weed and surveys else None,
            shares=SeenShares.empty(area.grid),
        )

    def mean_map(self, area: MissionArea) -> np.ndarray:
        return np.asarray(self.gp.grid_mean).reshape(area.grid.shape)

    def var_map(self, area: MissionArea) -> np.ndarray:
        return np.asarray(self.gp.grid_var).reshape(area.grid.shape)

    def zones_map(self, area: MissionArea) -> np.ndarray:
        """The weed fraction the treatment zones are drawn from: the frames' own weed share where
        they looked, the GP's mean elsewhere (``SeenShares.zones_map``)."""
        mean = self.mean_map(area)
        return mean if self.shares is None else self.shares.zones_map(mean)


def update(
    state: MapState,
    frame: Frame,
    *,
    cells_per_side: int,
    noise_scale: float = 1.0,
    finds_weed: bool = True,
) -> tuple[MapState, np.ndarray, np.ndarray, CellBlock | None]:
    """Fold one frame into the map: its samples with noise variance ``σn² · noise_scale``; its
    footprint counts as seen by the weed objective, and its pixels' weed as what was seen of each
    cell, only if the frame ``finds_weed`` (taken from detection altitude). Returns the new state,
    the samples taken from the frame and its block of cells (None: none folded)."""
    xy_m, weed = observations(frame, cells_per_side)
    state = fold_samples(state, frame.footprint, xy_m, weed, noise_scale=noise_scale, finds_weed=finds_weed)
    shares = state.shares
    block = frame_cells(frame, shares.grid, shares.covered) if finds_weed and shares is not None else None
    return fold_cells(state, block, frame.footprint), xy_m, weed, block


def fold_cells(state: MapState, block: CellBlock | None, footprint: Footprint) -> MapState:
    """The map with one frame's weed per cell (seen over ``footprint``) added to what the frames
    saw (None: as it is)."""
    if block is None or state.shares is None:
        return state
    return replace(state, shares=state.shares.add(block, footprint))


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
