"""A step's thinking, pure: refit when the machine says so, build the representation and plan
the next waypoint (``think``)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
from scipy.ndimage import binary_dilation

from agent.area import MissionArea
from agent.camera.frame import Footprint
from agent.compute.covariance import PointCovariance
from agent.compute.map_state import MapState
from agent.compute.refit import refit as refit_map
from agent.compute.settings import ComputeSettings
from agent.mapping.representations.base import Partition
from agent.mapping.representations.quadtree import build_quadtree
from agent.mapping.representations.registry import build_representation
from agent.mapping.representations.sparse_grid import build_sparse_grid
from agent.mapping.representations.voronoi import build_voronoi
from agent.planning.ipp import AltitudeLevel, Candidates, NothingLeftToSee, Plan, WeedObjective, plan_next
from agent.planning.survey import survey_share
from agent.planning.weed_gain import GainMap, fitted_pitch_m

MIN_STEP_FRACTION = 0.5  # of the candidate spacing: a shorter step counts as no move
WAYPOINT_CLEARANCE_M = 0.5  # a frame's waypoint this far from any no-fly zone: the backends' arrival tolerance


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


def represent(state: MapState, area: MissionArea, settings: ComputeSettings) -> Partition:
    """The discrete representation of the current posterior (the sparse grid while it is young)."""
    rep = settings.representation
    mean, var = state.mean_map(area), state.var_map(area)
    if state.frames < rep.fallback_samples:
        return build_sparse_grid(area.grid, mean, var, cells_per_side=rep.fallback_cells_per_side)
    if rep.kind == "quadtree":
        return build_quadtree(area.grid, mean, var, rep.settings)
    if rep.kind == "voronoi":
        return build_voronoi(area.grid, mean, var, rep.settings, warm_seeds_px=state.voronoi_seeds_px)
    return build_representation(rep.kind, area.grid, mean, var, rep.settings)


def weed_objective(
    state: MapState,
    area: MissionArea,
    settings: ComputeSettings,
    pending: Footprint | None,
    alt_m: float | None = None,
    left_s: float | None = None,
) -> WeedObjective | None:
    """The weed-seeking objective's inputs when the mission plans with it, else None: the gain
    map on the fine coverage raster (``pending`` counted as seen), the footprint and the tiles,
    at each altitude the mission may fly (the vehicle at ``alt_m``, None: the take-off altitude;
    ``left_s`` the budget seconds left, None: not known).

    A frame from detection altitude gains the weed it is expected to find; one from higher up
    finds none, so it gains what the map does not know yet, ``A·(κ·σ + β)`` on ground no frame
    has seen: the survey that tells the inspection where to look. It is weighed by
    ``survey_weight`` times ``survey_share`` of the unseen ground and of what the budget left can
    still frame from the lowest altitude: no survey where the battery can see the ground anyway."""
    w = settings.weed
    if w is None or state.fine is None:
        return None
    fine = state.fine if pending is None or not pending.finds_weed(settings.detect_alt_m) else state.fine.mark(pending)
    gain_settings = w.gain
    k = fine.factor
    # The ground to see: every cell holding field ground (of the area as planned: less any ground
    # the geofence refused); where the area does not say, the ring of cells around the mask too,
    # as the field's edge cells hold field ground beyond their centres.
    ground = area.ground_mask if area.ground_mask is not None else _ground(area.field_mask)
    if ground.shape not in (area.grid.shape, fine.mask.grid.shape):  # another raster's: by its cells
        ground = _ground(area.field_mask)
    mean, var = state.mean_map(area), state.var_map(area)
    gain = GainMap.from_blocks(fine.mask.grid, k, mean, var, ground, fine.mask.seen, gain_settings)
    extent_m = (area.grid.nx * area.grid.cell_m, area.grid.ny * area.grid.cell_m)
    side = settings.side_m
    levels_m = settings.levels_m

    levels = []
    if len(levels_m) > 1:
        survey_gain = None
        if state.surveyed is not None:
            surveyed = state.surveyed if pending is None else state.surveyed.mark(pending)
            unseen = _unseen_ground(ground, fine.mask.seen | surveyed.mask.seen, k)
            unseen_m2 = float(unseen) * fine.mask.grid.cell_m**2
            sw = w.survey_weight * survey_share(
                unseen_m2, left_s, side(settings.inspect_alt_m), settings.speed_m_s, gain_settings.frame_s
            )
            if sw > 0.0:
                survey = replace(gain_settings, kappa=sw * gain_settings.kappa, floor=sw * gain_settings.floor)
                survey_gain = GainMap.from_blocks(
                    fine.mask.grid, k, np.zeros_like(mean), var, ground, fine.mask.seen | surveyed.mask.seen, survey
                )
        for alt in levels_m[1:]:
            level_gain = gain if alt <= settings.detect_alt_m else survey_gain
            if level_gain is None:  # no survey can pay here: the altitude is not offered
                continue
            levels.append(
                AltitudeLevel(
                    alt_m=alt,
                    footprint_side_m=side(alt),
                    tile_m=fitted_pitch_m(extent_m, side(alt), w.tile_overlap_m),
                    gain=level_gain,
                )
            )
    lowest = settings.inspect_alt_m
    several = len(levels_m) > 1
    return WeedObjective(
        gain=gain,
        footprint_side_m=side(lowest),
        speed_m_s=settings.speed_m_s,
        settings=gain_settings,
        grid=area.grid,
        tile_m=fitted_pitch_m(extent_m, side(lowest), w.tile_overlap_m),
        alt_m=lowest if several else None,
        here_alt_m=(alt_m if alt_m is not None else settings.takeoff_alt_m) if several else None,
        climb_m_s=settings.climb_m_s,
        levels=tuple(levels),
        local=w.local,
        hop_margin=w.hop_margin,
        route_m=state.weed_route_m,
        admits=admission(area, settings.fence_margin_m),
        lengths_m=flown_lengths(area, settings.fence_margin_m),
    )


def _unseen_ground(ground: np.ndarray, seen: np.ndarray, factor: int) -> int:
    """How many fine cells of ``ground`` (given on the fine raster or ``factor`` times coarser)
    ``seen`` does not hold."""
    g, open_fine = np.asarray(ground, bool), ~np.asarray(seen, bool)
    if g.shape == open_fine.shape:
        return int(np.count_nonzero(g & open_fine))
    cy, cx = g.shape  # the open fine cells of each coarse cell, counted where it is ground
    per_cell = open_fine.reshape(cy, factor, cx, factor).sum(axis=(1, 3))
    return int(per_cell[g].sum())


def flown_lengths(area: MissionArea, fence_margin_m: float) -> Callable[[np.ndarray, np.ndarray], np.ndarray] | None:
    """The flown length from a point to each of several, around the area's no-fly zones (None
    where the area has no geometry: straight)."""
    geometry = area.geometry
    if geometry is None or not geometry.exclusions_m:
        return None
    free = geometry.free_space(fence_margin_m)
    return lambda a_m, bs_m: np.asarray(free.lengths_m(a_m, bs_m, unreachable=np.inf), dtype=float)


def admission(area: MissionArea, fence_margin_m: float) -> Callable[[np.ndarray], np.ndarray] | None:
    """Which points the planner may propose: ``WAYPOINT_CLEARANCE_M`` or more from every no-fly
    zone, so that a vehicle arriving within its tolerance is still outside it, and within the
    fence (None where the area has no geometry: its field mask already says)."""
    geometry = area.geometry
    if geometry is None:
        return None
    return lambda xy_m: geometry.admits(xy_m, fence_margin_m, WAYPOINT_CLEARANCE_M)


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


def think(
    state: MapState,
    area: MissionArea,
    settings: ComputeSettings,
    *,
    position_m: tuple[float, float],
    alt_m: float | None = None,
    pending: Footprint | None = None,
    plan: bool = True,
    refit: bool = False,
    left_s: float | None = None,
) -> Thought:
    """Refit (when ``refit``: the mission machine found one due), build the representation and
    plan from ``position_m``.

    ``alt_m`` is the vehicle's altitude there (None: the take-off altitude). ``pending`` is a
    footprint the vehicle is about to see (overlapped accounting plans the next
    leg while flying this one); the planner treats it as covered. ``plan=False`` (the lawnmower)
    only refits. ``left_s``: the budget seconds left (what weighs a survey, None: not known).
    """
    t0 = time.perf_counter()
    if refit:
        state = refit_map(state, settings)
        t1 = time.perf_counter()
    else:
        t0 = t1 = time.perf_counter()  # no refit: none of this step's compute is a refit's
    if not plan:
        return Thought(state, None, None, t1 - t0, 0.0, 0.0)
    partition = represent(state, area, settings)
    descriptor = partition.descriptor or {}
    if settings.representation.kind == "voronoi" and "seeds" in descriptor:
        state = replace(state, voronoi_seeds_px=descriptor["seeds"])
    t2 = time.perf_counter()
    coverage = state.coverage if pending is None else state.coverage.mark(pending)
    planner = settings.planner
    gp, unit = state.gp, state.unit
    here = np.asarray(position_m, dtype=float)

    covariance = PointCovariance(gp, unit, state.cross)

    here_alt_m = alt_m if alt_m is not None else settings.takeoff_alt_m
    weed = weed_objective(state, area, settings, pending, here_alt_m, left_s)
    admits = admission(area, settings.fence_margin_m)

    def plan_over(partition: Partition, last: Candidates | None) -> Plan:
        noise_var = gp.hyper.noise_var
        return plan_next(
            here, partition, area.field_mask, covariance, noise_var, coverage, planner, weed=weed, last=last,
            admits=admits,
        )  # fmt: skip

    try:
        decision = plan_over(partition, state.candidates)
    except NothingLeftToSee:
        return Thought(state, partition, None, t1 - t0, t2 - t1, time.perf_counter() - t2)
    climbs = decision.alt_m is not None and decision.alt_m != here_alt_m
    spacing_m = planner.candidate_spacing_m
    assert spacing_m is not None  # the settings always give one
    if not climbs and np.hypot(*(decision.waypoint_m - here)) < MIN_STEP_FRACTION * spacing_m:
        # The representation offers no move (one leaf over a smooth map, say): the sparse grid does.
        partition = build_sparse_grid(
            area.grid,
            state.mean_map(area),
            state.var_map(area),
            cells_per_side=settings.representation.fallback_cells_per_side,
        )
        decision = plan_over(partition, decision.candidates or state.candidates)
    if decision.route_m is not None:
        state = replace(state, weed_route_m=decision.route_m)
    if decision.candidates is not None:
        state = replace(state, candidates=decision.candidates)
    state = replace(state, cross=covariance.cross)
    t3 = time.perf_counter()
    return Thought(state, partition, decision, t1 - t0, t2 - t1, t3 - t2)
