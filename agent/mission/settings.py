"""What a flight needs to know of the mission, built once before take-off and frozen.

``FlightSettings.from_mission`` is the one place the mission file is read for the flight: the
machine's ``StepSettings``, the compute's ``ComputeSettings`` (holding the one refit schedule
both use) and the failsafe policy. Neither the machine (``agent.mission.step``) nor the compute
(``agent.compute``) ever sees ``MissionConfig``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from agent.area import MissionArea
from agent.autopilot.base import ReturnProfile
from agent.camera.frame import Footprint, footprint_side_m
from agent.camera.noise import NoiseModel
from agent.compute.schedule import RefitSchedule
from agent.compute.settings import (
    ComputeSettings,
    GPSettings,
    HyperFit,
    NutsFit,
    RepresentationChoice,
    WeedSeeking,
)
from agent.config import ConfigError, FailsafeConfig, GPConfig, MissionConfig
from agent.mapping.representations.base import RepresentationError
from agent.mapping.representations.quadtree import QuadtreeSettings
from agent.mapping.representations.registry import make_settings
from agent.mission.policy import FailsafePolicy
from agent.planning.baselines import BASELINES
from agent.planning.ipp import PlannerSettings
from agent.planning.weed_gain import WeedGainSettings

Schedule = Literal["serial", "overlapped", "baseline"]


@dataclass(frozen=True)
class StepSettings:
    """The budget, the schedule, the vehicle's numbers and how frames become samples.

    ``schedule``: ``serial`` thinks while the vehicle hovers and charges all of it (the paper);
    ``overlapped`` thinks about the next leg while flying this one and charges only what outlasts
    the flight; ``baseline`` flies a waypoint source (lawnmower, random, oracle), charging like
    ``serial``. ``charge_background``: a background refit's seconds are charged too (serial
    accounting). ``policy``: the failsafe policy the machine applies (``agent.mission.policy``).
    ``return_profile``: how the autopilot returns and lands, for the return reserve (the
    autopilot's own, read at connect, where it says)."""

    area: MissionArea
    budget_s: float
    schedule: Schedule
    charge_background: bool
    background_refit: bool
    refit: RefitSchedule
    speed_m_s: float
    climb_m_s: float
    takeoff_alt_m: float
    top_alt_m: float
    inspect_alt_m: float
    detect_alt_m: float
    several_levels: bool
    fov_deg: float
    footprint_m: float  # the side of a frame from the lowest altitude
    cells_per_side: int
    noise: NoiseModel
    policy: FailsafePolicy
    mean_variance_below: float | None
    return_profile: ReturnProfile = ReturnProfile()
    fence_margin_m: float = 5.0  # how far beyond the area's boundary legs may go (around its no-fly zones)
    max_failed_frames: int = 10  # captures in a row with no frame that end the mission (the camera failed)

    @classmethod
    def from_config(
        cls, mission: MissionConfig, area: MissionArea, failsafe: FailsafePolicy | None = None
    ) -> StepSettings:
        """The machine's settings of ``mission`` over ``area`` (``FlightSettings.from_mission``'s)."""
        return FlightSettings.from_mission(mission, area, failsafe).step

    def legs_m(self, a_xy_m: tuple[float, float], b_xy_m: tuple[float, float]) -> list[float]:
        """The lengths of the legs flown from ``a_xy_m`` to ``b_xy_m``: around the area's no-fly
        zones where it has them (``AreaGeometry.legs_m``), else the straight one."""
        g = self.area.geometry
        if g is None:
            return [math.dist(a_xy_m, b_xy_m)]
        return g.legs_m(a_xy_m, b_xy_m, self.fence_margin_m)

    def samples_per_side(self, footprint: Footprint) -> int:
        """Samples per side of a frame: ``cells_per_side`` at the lowest altitude, and as many
        more as a higher footprint is wider (a frame from 3× as high gives 3× as many a side), so
        that every sample stands for about as much ground whatever the altitude."""
        if footprint.alt_m is None or not self.several_levels:
            return self.cells_per_side
        return samples_per_side(self.cells_per_side, footprint.alt_m, self.inspect_alt_m)

    def noise_scale(self, footprint: Footprint) -> float:
        """The factor on the noise variance of a frame's samples (1 with one altitude)."""
        if footprint.alt_m is None or not self.several_levels:
            return 1.0
        return self.noise.scale(footprint.alt_m)

    def footprint_at(self, xy_m: tuple[float, float], alt_m: float) -> Footprint:
        """The footprint of a frame taken at ``xy_m`` from ``alt_m``."""
        return Footprint(xy_m[0], xy_m[1], footprint_side_m(alt_m, self.fov_deg), alt_m=alt_m)

    def left_s(self, t0_s: float, now_s: float) -> float:
        """Budget seconds left at ``now_s`` for a mission whose budget started at ``t0_s``."""
        return self.budget_s - (now_s - t0_s)


@dataclass(frozen=True)
class FlightSettings:
    """A flight's frozen settings: the machine's (``step``), the compute's (``compute``, whose
    refit schedule is the machine's too) and the failsafe policy (``policy``)."""

    step: StepSettings
    compute: ComputeSettings
    policy: FailsafePolicy

    @classmethod
    def from_mission(
        cls,
        mission: MissionConfig,
        area: MissionArea,
        failsafe: FailsafePolicy | None = None,
        *,
        map_budget_bytes: int | None = None,
    ) -> FlightSettings:
        """The settings of ``mission`` over ``area``, once per flight; ``failsafe`` (default: the
        mission file's) is the policy the machine applies; ``map_budget_bytes`` the memory the
        map may take (``agent.memory_estimate.map_budget_bytes`` of ``gp.max_memory_mb``; None: no
        cap). ``ConfigError`` if the representation's section is bad."""
        policy = failsafe if failsafe is not None else failsafe_policy(mission.failsafe)
        compute = compute_settings(mission, area, map_budget_bytes=map_budget_bytes)
        v, n = mission.vehicle, mission.camera.noise_model
        schedule: Schedule = "baseline" if mission.planner.kind in BASELINES else mission.accounting
        step = StepSettings(
            area=area,
            budget_s=mission.budget_s,
            schedule=schedule,
            charge_background=mission.accounting == "serial",
            background_refit=mission.gp.hyper.background,
            refit=compute.refit,
            speed_m_s=v.speed_m_s,
            climb_m_s=v.climb_m_s,
            takeoff_alt_m=v.alt_m,
            top_alt_m=max(v.levels_m),
            inspect_alt_m=v.inspect_alt_m,
            detect_alt_m=mission.detect_alt_m,
            several_levels=len(v.levels_m) > 1,
            fov_deg=mission.camera.fov_deg,
            footprint_m=compute.footprint_m,
            cells_per_side=mission.cells_per_side,
            noise=NoiseModel(kind=n.kind, ref_alt_m=n.ref_alt_m, slope=n.slope, rate_per_m=n.rate_per_m),
            policy=policy,
            mean_variance_below=mission.stop_when.mean_variance_below,
            fence_margin_m=mission.failsafe.geofence_margin_m,
            max_failed_frames=mission.camera.max_failed_frames,
        )
        return cls(step=step, compute=compute, policy=policy)


def failsafe_policy(cfg: FailsafeConfig) -> FailsafePolicy:
    """The failsafe policy of the mission file's ``failsafe`` section."""
    return FailsafePolicy(cfg.link_lost_give_up_s, cfg.on_pilot_override, cfg.battery_reserve_pct)


def refit_schedule(gp: GPConfig) -> RefitSchedule:
    """The refit schedule of the mission file's ``gp`` section (``tol`` only when adaptive)."""
    adaptive = gp.refit_schedule == "adaptive"
    tol = gp.refit_tol if adaptive else 0.0
    return RefitSchedule(gp.refit_every, adaptive, gp.refit_growth, gp.refit_surprise, tol, gp.sparse_refit_growth)


def samples_per_side(cells_per_side: int, alt_m: float, inspect_alt_m: float) -> int:
    """Samples per side of a frame from ``alt_m``: ``cells_per_side`` from ``inspect_alt_m``, as
    many more a side as the footprint is wider (``StepSettings.samples_per_side``)."""
    return cells_per_side * max(1, round(alt_m / inspect_alt_m))


def samples_per_frame_max(mission: MissionConfig) -> int:
    """The most samples one frame adds to the map: those of a frame from the highest altitude."""
    v = mission.vehicle
    per_side = mission.cells_per_side
    if len(v.levels_m) > 1:
        per_side = samples_per_side(per_side, max(v.levels_m), v.inspect_alt_m)
    return per_side * per_side


def compute_settings(
    mission: MissionConfig, area: MissionArea, *, map_budget_bytes: int | None = None
) -> ComputeSettings:
    """The compute's settings of ``mission`` over ``area`` (``FlightSettings.from_mission``'s)."""
    v, p, g = mission.vehicle, mission.planner, mission.gp
    h = g.hyper
    footprint_m = footprint_side_m(v.inspect_alt_m, mission.camera.fov_deg)
    w = p.weed
    weed = None
    if p.objective == "weed":
        gain = WeedGainSettings(kappa=w.kappa, floor=w.floor, frame_s=w.frame_s)
        weed = WeedSeeking(gain, w.survey_weight, w.tile_overlap_m, w.local, w.hop_margin)
    rep = mission.representation
    return ComputeSettings(
        seed=mission.seed,
        refit=refit_schedule(g),
        hyper=HyperFit(
            method=h.method,
            max_iter=h.max_iter,
            max_points=h.max_points,
            nuts=NutsFit(**h.nuts.model_dump()),  # the same names
        ),
        gp=GPSettings(
            jitter=g.jitter,
            sparse_above=g.sparse_above,
            sparse_update_budget_s=g.sparse_update_budget_s,
            sparse_by_cost=g.sparse_by_cost,
            sparse_spacing_per_lengthscale=g.sparse_spacing_per_lengthscale,
            max_map_bytes=map_budget_bytes,
            refit_lookahead_n=samples_per_frame_max(mission) * g.refit_every,
        ),
        representation=RepresentationChoice(
            kind=rep.kind,
            settings=representation_settings(mission, area, footprint_m),
            fallback_samples=rep.fallback_samples,
            fallback_cells_per_side=rep.fallback_cells_per_side,
        ),
        planner=PlannerSettings(
            horizon=p.horizon,
            lambda_cost=p.lambda_cost,
            lambda_visit=p.lambda_visit,
            max_paths=p.max_paths,
            candidate_spacing_m=p.candidate_spacing_m or footprint_m / 2.0,
        ),
        weed=weed,
        levels_m=tuple(v.levels_m),
        takeoff_alt_m=v.alt_m,
        detect_alt_m=mission.detect_alt_m,
        fov_deg=mission.camera.fov_deg,
        speed_m_s=v.speed_m_s,
        climb_m_s=v.climb_m_s,
        fence_margin_m=mission.failsafe.geofence_margin_m,
    )


def representation_settings(mission: MissionConfig, area: MissionArea, footprint_m: float) -> Any:
    """The settings object of the mission's representation; ``ConfigError`` if its section is bad."""
    rep = mission.representation
    if rep.kind == "quadtree":
        q = rep.quadtree
        depth = quadtree_depth(area, q.min_leaf_m or footprint_m, q.max_depth)
        return QuadtreeSettings(max_depth=depth, mean_tol=q.mean_tol, var_tol=q.var_tol)
    try:
        return make_settings(rep.kind, getattr(rep, rep.kind))
    except (RepresentationError, ValueError) as exc:
        raise ConfigError([f"representation.{rep.kind}: {exc}"]) from None


def quadtree_depth(area: MissionArea, leaf_m: float, max_depth: int) -> int:
    """The deepest quadtree level whose leaves are about ``leaf_m`` (the footprint) on a side.

    Leaves are candidate viewpoints: much smaller than a footprint, every path of a few steps
    stays inside ground already seen and the revisit penalty leaves the planner nowhere to go.
    """
    side_m = area.grid.cell_m * area.grid.nx
    depth = int(round(np.log2(max(side_m / leaf_m, 1.0))))
    return int(np.clip(depth, 1, max_depth))
