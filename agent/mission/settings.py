"""What the mission machine needs to know of the mission, built once before take-off.

``StepSettings.from_config`` is the one place the mission file is read for the machine; the
machine itself (``agent.mission.step``) never sees ``MissionConfig``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from agent.area import MissionArea
from agent.autopilot.base import ReturnProfile
from agent.camera.frame import Footprint, footprint_side_m
from agent.camera.noise import NoiseModel
from agent.config import MissionConfig
from agent.failsafe import FailsafePolicy
from agent.mission.think import RefitSchedule, inspect_footprint_m
from agent.planning.baselines import BASELINES

Schedule = Literal["serial", "overlapped", "baseline"]


@dataclass(frozen=True)
class StepSettings:
    """The budget, the schedule, the vehicle's numbers and how frames become samples.

    ``schedule``: ``serial`` thinks while the vehicle hovers and charges all of it (the paper);
    ``overlapped`` thinks about the next leg while flying this one and charges only what outlasts
    the flight; ``baseline`` flies a waypoint source (lawnmower, random, oracle), charging like
    ``serial``. ``charge_background``: a background refit's seconds are charged too (serial
    accounting). The failsafe policy: give up a lost link after ``link_lost_give_up_s`` (the
    agent's clock), and ``resume`` or ``end`` when a pilot takes the vehicle. ``return_profile``:
    how the autopilot returns and lands, for the return reserve (the autopilot's own, read at
    connect, where it says)."""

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
    battery_reserve_pct: float
    mean_variance_below: float | None
    link_lost_give_up_s: float
    on_pilot_override: Literal["resume", "end"]
    return_profile: ReturnProfile = ReturnProfile()
    fence_margin_m: float = 5.0  # how far beyond the area's boundary legs may go (around its no-fly zones)
    max_failed_frames: int = 10  # captures in a row with no frame that end the mission (the camera failed)

    @classmethod
    def from_config(
        cls, mission: MissionConfig, area: MissionArea, failsafe: FailsafePolicy | None = None
    ) -> StepSettings:
        """The settings of ``mission`` over ``area``; ``failsafe`` (default: the mission file's)
        is the policy the machine applies."""
        v, n = mission.vehicle, mission.camera.noise_model
        policy = failsafe if failsafe is not None else FailsafePolicy.from_config(mission.failsafe)
        schedule: Schedule = "baseline" if mission.planner.kind in BASELINES else mission.accounting
        return cls(
            area=area,
            budget_s=mission.budget_s,
            schedule=schedule,
            charge_background=mission.accounting == "serial",
            background_refit=mission.gp.hyper.background,
            refit=RefitSchedule.from_config(mission.gp),
            speed_m_s=v.speed_m_s,
            climb_m_s=v.climb_m_s,
            takeoff_alt_m=v.alt_m,
            top_alt_m=max(v.levels_m),
            inspect_alt_m=v.inspect_alt_m,
            detect_alt_m=mission.detect_alt_m,
            several_levels=len(v.levels_m) > 1,
            fov_deg=mission.camera.fov_deg,
            footprint_m=inspect_footprint_m(mission),
            cells_per_side=mission.cells_per_side,
            noise=NoiseModel(kind=n.kind, ref_alt_m=n.ref_alt_m, slope=n.slope, rate_per_m=n.rate_per_m),
            battery_reserve_pct=policy.battery_reserve_pct,
            mean_variance_below=mission.stop_when.mean_variance_below,
            link_lost_give_up_s=policy.link_lost_give_up_s,
            on_pilot_override=policy.on_pilot_override,
            fence_margin_m=mission.failsafe.geofence_margin_m,
            max_failed_frames=mission.camera.max_failed_frames,
        )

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
        return self.cells_per_side * max(1, round(footprint.alt_m / self.inspect_alt_m))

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
