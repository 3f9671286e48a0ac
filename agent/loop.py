"""The mission: capture → observe → GP update → representation → plan → goto, until the budget ends.

One ``asyncio.TaskGroup`` owns a mission. Compute runs in a worker thread so that the event loop
keeps serving the backend (telemetry, heartbeats) while the agent thinks. The budget is charged with
the vehicle's clock (travel) and, by the mission's ``accounting``, with compute time:
``serial`` charges all of it (the paper), ``overlapped`` plans the next leg while flying this one
and charges only the part that outlasts the flight.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from agent.area import MissionArea
from agent.autopilot.base import Autopilot
from agent.camera.frame import Camera, Footprint, Frame, FrameError, footprint_side_m
from agent.camera.segmentation import validate_frame
from agent.config import MissionConfig
from agent.journal import Journal
from agent.mapping.representations.base import Partition
from agent.metrics import CoverageTally, GroundTruth, StepMetrics, mean_variance, rmse, sample_grid
from agent.pipeline import MapState, Thought, think, update
from agent.planning.lawnmower import lawnmower_waypoints

log = logging.getLogger(__name__)

CAPTURE_TIMEOUT_S = 10.0
COMMAND_TIMEOUT_S = 120.0


@dataclass(frozen=True)
class MissionResult:
    """The outcome of a mission: every step's figures, the path flown and the final map."""

    steps: list[StepMetrics]
    trajectory_m: np.ndarray
    stop_reason: str
    state: MapState
    partition: Partition | None
    budget_used_s: float
    wall_s: float


class _Budget:
    """Mission-clock accounting: ``used_s`` is the vehicle clock since the start."""

    def __init__(self, budget_s: float, t0_s: float) -> None:
        self.budget_s = budget_s
        self.t0_s = t0_s

    def used_s(self, now_s: float) -> float:
        return now_s - self.t0_s

    def left_s(self, now_s: float) -> float:
        return self.budget_s - self.used_s(now_s)


class Mission:
    """A mission in progress: the vehicle, the camera, the map, the record."""

    def __init__(
        self,
        mission: MissionConfig,
        *,
        autopilot: Autopilot,
        camera: Camera,
        area: MissionArea,
        truth: GroundTruth | None = None,
        journal: Journal | None = None,
        on_step: Callable[[StepMetrics], None] | None = None,
    ) -> None:
        self.cfg = mission
        self.autopilot = autopilot
        self.camera = camera
        self.area = area
        self.truth = truth
        self.journal = journal
        self.on_step = on_step
        self.state = MapState.initial(area, mission)
        self.tally = CoverageTally(truth) if truth is not None else None
        self.steps: list[StepMetrics] = []
        self.trajectory: list[tuple[float, float]] = []
        self.partition: Partition | None = None
        self.distance_m = 0.0
        self.footprint_m = footprint_side_m(mission.vehicle.alt_m, mission.camera.fov_deg)

    # -- the outside world -------------------------------------------------------------------

    async def _position(self) -> tuple[float, float]:
        async with asyncio.timeout(COMMAND_TIMEOUT_S):
            s = await self.autopilot.state()
        return (s.x_m, s.y_m)

    async def _now_s(self) -> float:
        async with asyncio.timeout(COMMAND_TIMEOUT_S):
            return await self.autopilot.time_s()

    async def _capture(self) -> Frame | None:
        try:
            async with asyncio.timeout(CAPTURE_TIMEOUT_S):
                frame = await self.camera.capture()
            validate_frame(frame)
        except (FrameError, TimeoutError) as exc:
            log.warning("frame skipped: %s", exc)
            return None
        return frame

    async def _goto(self, target_m: tuple[float, float]) -> float:
        """Fly to ``target_m``; returns the leg's duration on the mission clock."""
        start = await self._position()
        t0 = await self._now_s()
        async with asyncio.timeout(COMMAND_TIMEOUT_S + math.dist(start, target_m) / self.cfg.vehicle.speed_m_s):
            await self.autopilot.goto(target_m[0], target_m[1], self.cfg.vehicle.alt_m)
        end = await self._position()
        self.distance_m += math.dist(start, end)
        return await self._now_s() - t0

    # -- bookkeeping -------------------------------------------------------------------------

    def _reserve_ok(self, budget: _Budget, now_s: float, here_m: tuple[float, float], target_m: tuple[float, float]) -> bool:
        """Whether flying to ``target_m`` still leaves the time to return to the start and land."""
        v = self.cfg.vehicle
        leg_s = math.dist(here_m, target_m) / v.speed_m_s
        home_s = math.dist(target_m, self.area.start_m) / v.speed_m_s + v.alt_m  # descent at ~1 m/s
        return leg_s + home_s <= budget.left_s(now_s)

    def _record(
        self,
        budget: _Budget,
        now_s: float,
        position: tuple[float, float],
        frame: Frame | None,
        samples: tuple[np.ndarray, np.ndarray] | None,
        gp_s: float,
        thought: Thought | None,
        charged_s: float,
        travel_s: float,
        waypoint: tuple[float, float] | None,
    ) -> StepMetrics:
        area, state = self.area, self.state
        var_map = state.var_map(area)
        weed_cov = map_cov = err = None
        if self.truth is not None and self.tally is not None:
            if frame is not None:
                self.tally.add(frame.footprint)
            weed_cov = self.tally.weed_coverage_pct
            map_cov = self.tally.map_coverage_pct
            estimate = sample_grid(area.grid, state.mean_map(area), self.truth.eval_points_m)
            err = rmse(estimate, self.truth.eval_truth)
        metrics = StepMetrics(
            step=len(self.steps),
            time_s=now_s,
            budget_used_s=budget.used_s(now_s),
            n_observations=state.gp.n,
            x_m=position[0],
            y_m=position[1],
            distance_m=self.distance_m,
            weed_coverage_pct=weed_cov,
            map_coverage_pct=map_cov,
            rmse=err,
            mean_variance=mean_variance(var_map, area.field_mask),
            gp_s=gp_s + (thought.refit_s if thought else 0.0),
            representation_s=thought.representation_s if thought else 0.0,
            planning_s=thought.planning_s if thought else 0.0,
            charged_compute_s=charged_s,
            travel_s=travel_s,
        )
        self.steps.append(metrics)
        self.trajectory.append(position)
        if self.journal is not None:
            record: dict = {"kind": "step", **metrics.as_dict()}
            if samples is not None:
                record["observations"] = {"xy_m": samples[0], "weed_fraction": samples[1]}
            if frame is None:
                record["frame_skipped"] = True
            record["hyper"] = {
                "signal_var": state.gp.hyper.signal_var,
                "lengthscale": state.gp.hyper.lengthscale,
                "noise_var": state.gp.hyper.noise_var,
            }
            if thought is not None and thought.plan is not None:
                p = thought.plan
                record["plan"] = {
                    "waypoint_m": p.waypoint_m, "utility": p.utility, "information": p.information,
                    "cost_m": p.cost_m, "revisit": p.revisit, "n_candidates": p.n_candidates,
                    "n_paths": p.n_paths,
                }
            if waypoint is not None:
                record["next_waypoint_m"] = waypoint
            self.journal.append(record)
        if self.on_step is not None:
            self.on_step(metrics)
        return metrics

    def _observe(self, frame: Frame | None) -> tuple[float, tuple[np.ndarray, np.ndarray] | None]:
        if frame is None:
            return 0.0, None
        t0 = time.perf_counter()
        self.state, xy_m, weed = update(self.state, frame, cells_per_side=self.cfg.camera.cells_per_side)
        return time.perf_counter() - t0, (xy_m, weed)

    def _pending_footprint(self, target_m: tuple[float, float]) -> Footprint:
        return Footprint(target_m[0], target_m[1], self.footprint_m)

    # -- the mission -------------------------------------------------------------------------

    async def run(self) -> MissionResult:
        wall0 = time.perf_counter()
        async with asyncio.timeout(COMMAND_TIMEOUT_S):
            await self.autopilot.connect()
        budget = _Budget(self.cfg.budget_s, await self._now_s())
        async with asyncio.timeout(COMMAND_TIMEOUT_S):
            await self.autopilot.takeoff(self.cfg.vehicle.alt_m)
        try:
            async with asyncio.TaskGroup() as tg:
                flight = tg.create_task(self._fly(budget, tg))
            reason = flight.result()
        finally:
            async with asyncio.timeout(COMMAND_TIMEOUT_S + self.cfg.budget_s):
                await self.autopilot.return_to_launch()
            await self.autopilot.close()
        self.trajectory.append(await self._position())
        now_s = await self._now_s()
        return MissionResult(
            steps=self.steps,
            trajectory_m=np.asarray(self.trajectory, dtype=float),
            stop_reason=reason,
            state=self.state,
            partition=self.partition,
            budget_used_s=budget.used_s(now_s),
            wall_s=time.perf_counter() - wall0,
        )

    async def _fly(self, budget: _Budget, tg: asyncio.TaskGroup) -> str:
        if self.cfg.planner.kind == "lawnmower":
            return await self._fly_lawnmower(budget)
        if self.cfg.accounting == "overlapped":
            return await self._fly_overlapped(budget, tg)
        return await self._fly_serial(budget)

    async def _fly_serial(self, budget: _Budget) -> str:
        travel_s = 0.0
        while True:
            frame = await self._capture()
            gp_s, samples = self._observe(frame)
            here = await self._position()
            thought = await asyncio.to_thread(think, self.state, self.area, self.cfg, position_m=here)
            self.state, self.partition = thought.state, thought.partition
            charged = gp_s + thought.refit_s + thought.representation_s + thought.planning_s
            await self.autopilot.charge_compute(charged)
            now_s = await self._now_s()
            target = (float(thought.plan.waypoint_m[0]), float(thought.plan.waypoint_m[1]))
            go = budget.left_s(now_s) > 0 and self._reserve_ok(budget, now_s, here, target)
            self._record(budget, now_s, here, frame, samples, gp_s, thought, charged, travel_s,
                         target if go else None)
            if not go:
                return "budget" if budget.left_s(now_s) <= 0 else "return reserve"
            travel_s = await self._goto(target)

    async def _fly_overlapped(self, budget: _Budget, tg: asyncio.TaskGroup) -> str:
        frame = await self._capture()
        gp_s, samples = self._observe(frame)
        here = await self._position()
        thought = await asyncio.to_thread(think, self.state, self.area, self.cfg, position_m=here)
        self.state, self.partition = thought.state, thought.partition
        charged = gp_s + thought.refit_s + thought.representation_s + thought.planning_s
        await self.autopilot.charge_compute(charged)
        travel_s = 0.0
        while True:
            now_s = await self._now_s()
            target = (float(thought.plan.waypoint_m[0]), float(thought.plan.waypoint_m[1]))
            go = budget.left_s(now_s) > 0 and self._reserve_ok(budget, now_s, here, target)
            self._record(budget, now_s, here, frame, samples, gp_s, thought, charged, travel_s,
                         target if go else None)
            if not go:
                return "budget" if budget.left_s(now_s) <= 0 else "return reserve"
            # Fly this leg while planning the next one from where this leg ends.
            state_now = self.state
            ahead = tg.create_task(asyncio.to_thread(
                think, state_now, self.area, self.cfg, position_m=target,
                pending=self._pending_footprint(target),
            ))
            travel_s = await self._goto(target)
            thought = await ahead
            overrun_s = thought.refit_s + thought.representation_s + thought.planning_s - travel_s
            frame = await self._capture()
            # Nothing was folded in during the flight, so a refit made meanwhile applies as it is.
            self.state = thought.state
            gp_s, samples = self._observe(frame)
            self.partition = thought.partition
            charged = gp_s + max(0.0, overrun_s)
            await self.autopilot.charge_compute(charged)
            here = target

    async def _fly_lawnmower(self, budget: _Budget) -> str:
        waypoints = lawnmower_waypoints(
            self.area.grid,
            self.area.field_mask,
            footprint_side_m=self.footprint_m,
            overlap=self.cfg.planner.lawnmower.overlap,
            start_m=np.asarray(self.area.start_m),
        )
        travel_s = 0.0
        for k in range(len(waypoints) + 1):
            frame = await self._capture()
            gp_s, samples = self._observe(frame)
            here = await self._position()
            thought = await asyncio.to_thread(think, self.state, self.area, self.cfg, position_m=here, plan=False)
            self.state = thought.state
            charged = gp_s + thought.refit_s
            await self.autopilot.charge_compute(charged)
            now_s = await self._now_s()
            target = None if k == len(waypoints) else (float(waypoints[k][0]), float(waypoints[k][1]))
            go = target is not None and budget.left_s(now_s) > 0 and self._reserve_ok(budget, now_s, here, target)
            self._record(budget, now_s, here, frame, samples, gp_s, thought, charged, travel_s,
                         target if go else None)
            if target is None:
                return "lawnmower complete"
            if not go:
                return "budget" if budget.left_s(now_s) <= 0 else "return reserve"
            travel_s = await self._goto(target)
        return "lawnmower complete"


async def fly_mission(
    mission: MissionConfig,
    *,
    autopilot: Autopilot,
    camera: Camera,
    area: MissionArea,
    truth: GroundTruth | None = None,
    journal: Journal | None = None,
    on_step: Callable[[StepMetrics], None] | None = None,
) -> MissionResult:
    """Fly one mission and return its result; each step is journaled as it happens."""
    return await Mission(
        mission, autopilot=autopilot, camera=camera, area=area, truth=truth, journal=journal, on_step=on_step
    ).run()
