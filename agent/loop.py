"""The mission: capture → observe → GP update → representation → plan → goto, until the budget ends.

One ``asyncio.TaskGroup`` owns a mission. Compute runs in a worker thread so that the event loop
keeps serving the backend (telemetry, heartbeats) while the agent thinks. The budget is charged with
the vehicle's clock (travel) and, by the mission's ``accounting``, with compute time:
``serial`` charges all of it (the paper), ``overlapped`` plans the next leg while flying this one
and charges only the part that outlasts the flight. Over MAVLink the clock is the autopilot's
``time_boot_ms``: compute time passes on it by itself while the vehicle hovers.

Everything said to the vehicle goes through ``agent.failsafe.Commander``: every waypoint passes
the geofence there, just before it is sent, and the failsafes act there too (a lost link or a
pilot in charge stops all commands until the policy says to resume or to end; the return is
commanded only while the agent has the vehicle). A blocked waypoint takes its ground off the
planner's candidates; the battery reserve ends the mission like the budget does. The loop plans
from the waypoint the vehicle arrived at, so telemetry's centimetre noise does not steer the plan.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from agent.area import MissionArea
from agent.autopilot.base import Autopilot, VehicleState
from agent.camera.frame import Camera, Footprint, Frame, FrameError, footprint_side_m
from agent.camera.noise import NoiseModel
from agent.camera.segmentation import validate_frame
from agent.config import ConfigError, MissionConfig
from agent.failsafe import (
    Commander,
    FailsafePolicy,
    Leg,
    MissionEvent,
    MissionOver,
    exclude_around,
    mission_fence,
)
from agent.geo import Geofence
from agent.journal import Journal
from agent.mapping.nuts import precompile_nuts
from agent.mapping.representations.base import Partition
from agent.mapping.threads import compute_threads
from agent.metrics import (
    CoverageTally,
    GroundTruth,
    StepMetrics,
    mean_variance,
    rmse,
    sample_grid,
)
from agent.pipeline import (
    MapState,
    Thought,
    adopt_refit,
    refit_due,
    think,
    timed_refit,
    update,
)
from agent.planning.lawnmower import lawnmower_waypoints
from agent.planning.oracle import ORACLE_NEEDS_SIMULATOR, OracleWaypoints
from agent.planning.random_waypoints import RandomWaypoints

log = logging.getLogger(__name__)

CAPTURE_TIMEOUT_S = 10.0
MAP_COMPLETE = "map complete"  # the planner found no field cell left unseen
MAP_CERTAIN = "map certain"  # the mean posterior variance reached stop_when.mean_variance_below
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
    events: list[MissionEvent] = field(default_factory=list)


class _Budget:
    """Mission-clock accounting: ``used_s`` is the vehicle clock since the start."""

    def __init__(self, budget_s: float, t0_s: float) -> None:
        self.budget_s = budget_s
        self.t0_s = t0_s

    def used_s(self, now_s: float) -> float:
        return now_s - self.t0_s

    def left_s(self, now_s: float) -> float:
        return self.budget_s - self.used_s(now_s)


class WaypointSource(Protocol):
    """Where a baseline flies next: the lawnmower's route, random field cells, the oracle.

    ``observed`` hears every frame as it is taken; ``next_waypoint`` is asked from where the
    vehicle is (None: the route is done, the mission ends with ``stop_reason``); ``leg_done``
    hears how the leg to that waypoint went (``moved`` False: the geofence blocked it).
    ``charges_compute``: the time of these calls is the step's planning time, charged to the
    budget like the other stages (False for a route computed before take-off).
    """

    stop_reason: str
    charges_compute: bool

    def observed(self, footprint: Footprint) -> None: ...

    def next_waypoint(self, here_m: tuple[float, float]) -> tuple[float, float] | None: ...

    def leg_done(self, target_m: tuple[float, float], *, arrived: bool, moved: bool) -> None: ...


class WaypointList:
    """A route computed before take-off, flown in order: an interrupted leg is flown again, a
    blocked waypoint skipped."""

    charges_compute = False

    def __init__(self, waypoints_m: np.ndarray, *, stop_reason: str) -> None:
        self.waypoints_m = np.asarray(waypoints_m, dtype=float).reshape(-1, 2)
        self.stop_reason = stop_reason
        self._k = 0

    def observed(self, footprint: Footprint) -> None:
        pass

    def next_waypoint(self, here_m: tuple[float, float]) -> tuple[float, float] | None:
        if self._k >= len(self.waypoints_m):
            return None
        return (float(self.waypoints_m[self._k][0]), float(self.waypoints_m[self._k][1]))

    def leg_done(self, target_m: tuple[float, float], *, arrived: bool, moved: bool) -> None:
        if arrived or not moved:
            self._k += 1


BASELINES = ("lawnmower", "random", "oracle")
ORACLE_NEEDS_TRUTH = (
    "planner.kind: 'oracle' flies to the weed it knows from the simulator's ground truth, "
    "and this mission has none (truth=None)"
)


def baseline_source(mission: MissionConfig, area: MissionArea, truth: GroundTruth | None) -> WaypointSource:
    """The waypoint source of the mission's baseline planner (``planner.kind`` in ``BASELINES``).

    The oracle needs the simulator's ground truth: without it (or with ``autopilot.connect``
    set) it is a ``ConfigError``."""
    kind = mission.planner.kind
    side_m = footprint_side_m(mission.vehicle.alt_m, mission.camera.fov_deg)
    if kind == "lawnmower":
        route = lawnmower_waypoints(
            area.grid,
            area.field_mask,
            footprint_side_m=side_m,
            overlap=mission.planner.lawnmower.overlap,
            start_m=np.asarray(area.start_m),
        )
        return WaypointList(route, stop_reason="lawnmower complete")
    if kind == "random":
        return RandomWaypoints(area.grid, area.field_mask, seed=mission.seed)
    if kind == "oracle":
        if mission.autopilot.connect is not None:
            raise ConfigError([ORACLE_NEEDS_SIMULATOR])
        if truth is None:
            raise ConfigError([ORACLE_NEEDS_TRUTH])
        return OracleWaypoints(
            truth,
            gsd_m=area.width_m / truth.weed_px.shape[1],
            footprint_side_m=side_m,
            speed_m_s=mission.vehicle.speed_m_s,
            allowed=area.contains,
        )
    raise ValueError(f"planner.kind {kind!r} is not a baseline (one of {', '.join(BASELINES)})")


def samples_per_side(mission: MissionConfig, footprint: Footprint) -> int:
    """Samples per side of a frame: ``camera.cells_per_side`` at the lowest altitude, and as many
    more as a higher footprint is wider (a frame from 3× as high gives 3× as many a side), so that
    every sample stands for about as much ground whatever the altitude."""
    k = mission.cells_per_side
    if footprint.alt_m is None or len(mission.vehicle.levels_m) == 1:
        return k
    return k * max(1, round(footprint.alt_m / mission.vehicle.inspect_alt_m))


class _BackgroundRefit:
    """Hyperparameter refits in a worker thread while the loop flies on with the last ones.

    A refit starts from a snapshot of the map; when it is done, the observations gathered since
    are added on top of it (``adopt_refit``) and the loop carries on with the new map.
    """

    def __init__(self, mission: MissionConfig, tg: asyncio.TaskGroup) -> None:
        self._mission = mission
        self._tg = tg
        self._task: asyncio.Task[tuple[MapState, float]] | None = None

    def start_if_due(self, state: MapState) -> None:
        if self._task is None and refit_due(state, self._mission):
            self._task = self._tg.create_task(asyncio.to_thread(timed_refit, state, self._mission))

    def collect(self, current: MapState) -> tuple[MapState, float]:
        """``current`` with a finished refit adopted, and that refit's compute seconds."""
        if self._task is None or not self._task.done():
            return current, 0.0
        refitted, seconds = self._task.result()
        self._task = None
        return adopt_refit(refitted, current), seconds


class Mission:
    """A mission in progress: the vehicle, the camera, the map, the record.

    ``fence`` defaults to the mission's own (``agent.failsafe.mission_fence``); ``failsafe`` to the
    mission file's ``failsafe`` section; ``on_event`` hears every failsafe event as it happens.
    """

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
        fence: Geofence | None = None,
        failsafe: FailsafePolicy | None = None,
        on_event: Callable[[MissionEvent], None] | None = None,
    ) -> None:
        self.cfg = mission
        self.autopilot = autopilot
        self.camera = camera
        self.area = area
        self.plan_area = area  # the area less the ground around blocked waypoints
        self.truth = truth
        self.journal = journal
        self.on_step = on_step
        self.commander = Commander(
            autopilot,
            fence=fence if fence is not None else mission_fence(mission, area),
            policy=failsafe if failsafe is not None else FailsafePolicy.from_config(mission.failsafe),
            alt_m=mission.vehicle.alt_m,
            speed_m_s=mission.vehicle.speed_m_s,
            climb_m_s=mission.vehicle.climb_m_s,
            journal=journal,
            on_event=on_event,
        )
        self.state = MapState.initial(area, mission)
        self.tally = CoverageTally(truth, detect_alt_m=mission.detect_alt_m) if truth is not None else None
        n = mission.camera.noise_model
        self.noise = NoiseModel(kind=n.kind, ref_alt_m=n.ref_alt_m, slope=n.slope, rate_per_m=n.rate_per_m)
        self.steps: list[StepMetrics] = []
        self.trajectory: list[tuple[float, float]] = []
        self.partition: Partition | None = None
        self.refitter: _BackgroundRefit | None = None
        self.distance_m = 0.0
        self.footprint_m = footprint_side_m(mission.vehicle.inspect_alt_m, mission.camera.fov_deg)
        self._last_frame_xy: tuple[float, float] | None = None
        self.waypoints = baseline_source(mission, area, truth) if mission.planner.kind in BASELINES else None
        self._source_s = 0.0  # compute of the waypoint source since the last step

    # -- the outside world -------------------------------------------------------------------

    async def _position(self) -> tuple[float, float]:
        return await self.commander.position()

    async def _now_s(self) -> float:
        return await self.commander.now_s()

    async def _capture(self) -> Frame | None:
        try:
            async with asyncio.timeout(CAPTURE_TIMEOUT_S):
                frame = await self.camera.capture()
            validate_frame(frame)
        except (FrameError, TimeoutError) as exc:
            log.warning("frame skipped: %s", exc)
            return None
        self._last_frame_xy = frame.footprint.center_m
        if self.waypoints is not None:
            t0 = time.perf_counter()
            self.waypoints.observed(frame.footprint)
            if self.waypoints.charges_compute:
                self._source_s += time.perf_counter() - t0
        return frame

    async def _goto(self, budget: _Budget, target_m: tuple[float, float], alt_m: float | None = None) -> Leg:
        """Fly to a waypoint (at ``alt_m``, None: the last altitude) through the commander
        (geofence, failsafes); a blocked waypoint takes its ground off the plan, so the planner
        moves on."""
        leg = await self.commander.goto(
            target_m, alt_m=alt_m, budget_left_s=budget.left_s, in_passing=lambda s: self._observe_in_passing(budget, s)
        )
        if leg.blocked is not None:
            area = exclude_around(self.plan_area, target_m, self.footprint_m)
            if area is None:
                raise MissionOver("no admissible waypoint", "every candidate viewpoint lies outside the geofence")
            self.plan_area = area
        self.distance_m += leg.distance_m
        return leg

    async def _observe_in_passing(self, budget: _Budget, s: VehicleState) -> None:
        """While someone else flies: a frame whenever the vehicle has moved a footprint's side."""
        if not s.in_air or (
            self._last_frame_xy is not None and math.dist(self._last_frame_xy, s.xy_m) < self.footprint_m
        ):
            return
        frame = await self._capture()
        if frame is not None:
            gp_s, samples = self._observe(frame)
            self._record(
                budget,
                await self._now_s(),
                s.xy_m,
                frame,
                samples,
                gp_s,
                None,
                0.0,
                0.0,
                None,
                note="observed while not in control",
            )

    async def _stop_reason(
        self, budget: _Budget, now_s: float, here_m: tuple[float, float], target_m: tuple[float, float] | None
    ) -> str | None:
        """Why the mission must end before flying to ``target_m``, or None to fly on."""
        if budget.left_s(now_s) <= 0:
            return "budget"
        if target_m is not None and not self._reserve_ok(budget, now_s, here_m, target_m):
            return "return reserve"
        if await self.commander.battery_reserve_reached():
            return "battery reserve"
        threshold = self.cfg.stop_when.mean_variance_below
        if threshold is not None and mean_variance(self.state.var_map(self.area), self.area.field_mask) <= threshold:
            return MAP_CERTAIN
        return None

    async def _think(self, here_m: tuple[float, float], **kwargs: Any) -> Thought:
        adopted_s = 0.0
        if self.refitter is not None:
            self.state, adopted_s = self.refitter.collect(self.state)
            self.refitter.start_if_due(self.state)
            kwargs["refit_here"] = False
        kwargs.setdefault("alt_m", self.commander.leg_alt_m)
        thought = await asyncio.to_thread(think, self.state, self.plan_area, self.cfg, position_m=here_m, **kwargs)
        return replace(thought, background_refit_s=adopted_s)

    # -- bookkeeping -------------------------------------------------------------------------

    def _reserve_ok(
        self, budget: _Budget, now_s: float, here_m: tuple[float, float], target_m: tuple[float, float]
    ) -> bool:
        """Whether flying to ``target_m`` still leaves the time to think there once more (the longest
        hover of the last ``refit_every`` steps: a refit may come next), return to the start and land."""
        v = self.cfg.vehicle
        leg_s = math.dist(here_m, target_m) / v.speed_m_s
        home_s = math.dist(target_m, self.area.start_m) / v.speed_m_s + max(v.levels_m) / v.climb_m_s  # and descend
        hover_s = max((s.charged_compute_s for s in self.steps[-self.cfg.gp.refit_every :]), default=0.0)
        return leg_s + hover_s + home_s <= budget.left_s(now_s)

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
        note: str | None = None,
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
            gp_s=gp_s + (thought.refit_s + thought.background_refit_s if thought else 0.0),
            representation_s=thought.representation_s if thought else 0.0,
            planning_s=thought.planning_s if thought else 0.0,
            charged_compute_s=charged_s,
            travel_s=travel_s,
            alt_m=frame.footprint.alt_m if frame is not None else None,
            refit_s=(thought.refit_s + thought.background_refit_s) if thought else 0.0,
        )
        self.steps.append(metrics)
        self.trajectory.append(position)
        if self.journal is not None:
            record: dict = {"kind": "step", **metrics.as_dict()}
            if samples is not None:
                record["observations"] = {"xy_m": samples[0], "weed_fraction": samples[1]}
            if note is not None:
                record["note"] = note
            elif frame is None:
                record["frame_skipped"] = True
            record["hyper"] = {
                "signal_var": state.gp.hyper.signal_var,
                "lengthscale": state.gp.hyper.lengthscale,
                "noise_var": state.gp.hyper.noise_var,
            }
            if thought is not None and thought.plan is not None:
                p = thought.plan
                record["plan"] = {
                    "waypoint_m": p.waypoint_m,
                    "utility": p.utility,
                    "information": p.information,
                    "cost_m": p.cost_m,
                    "revisit": p.revisit,
                    "n_candidates": p.n_candidates,
                    "n_paths": p.n_paths,
                    "gain_m2": p.gain_m2,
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
        alt = frame.footprint.alt_m
        self.state, xy_m, weed = update(
            self.state,
            frame,
            cells_per_side=samples_per_side(self.cfg, frame.footprint),
            noise_scale=self.noise.scale(alt) if alt is not None and len(self.cfg.vehicle.levels_m) > 1 else 1.0,
            finds_weed=frame.footprint.finds_weed(self.cfg.detect_alt_m),
        )
        return time.perf_counter() - t0, (xy_m, weed)

    def _pending_footprint(self, target_m: tuple[float, float], alt_m: float | None) -> Footprint:
        alt = self.commander.leg_alt_m if alt_m is None else alt_m
        return Footprint(target_m[0], target_m[1], footprint_side_m(alt, self.cfg.camera.fov_deg), alt_m=alt)

    # -- the mission -------------------------------------------------------------------------

    async def run(self) -> MissionResult:
        wall0 = time.perf_counter()
        try:
            await self.commander.connect()
            h = self.cfg.gp.hyper
            if h.method == "nuts":  # compile the sampler on the ground, before the budget starts
                await asyncio.to_thread(
                    precompile_nuts,
                    num_warmup=h.nuts.num_warmup,
                    num_samples=h.nuts.num_samples,
                    warm_warmup=h.nuts.warm_warmup,
                    max_tree_depth=h.nuts.max_tree_depth,
                )
            budget = _Budget(self.cfg.budget_s, await self.commander.take_off())
            reason = "error"
            try:
                async with asyncio.TaskGroup() as tg:
                    flight = tg.create_task(self._fly(budget, tg))
                reason = flight.result()
            finally:
                await self.commander.finish(reason, timeout_s=COMMAND_TIMEOUT_S + self.cfg.budget_s)
            self.trajectory.append(await self._position())
            now_s = await self._now_s()
        finally:
            await self.autopilot.close()
        return MissionResult(
            steps=self.steps,
            trajectory_m=np.asarray(self.trajectory, dtype=float),
            stop_reason=reason,
            state=self.state,
            partition=self.partition,
            budget_used_s=budget.used_s(now_s),
            wall_s=time.perf_counter() - wall0,
            events=self.commander.events,
        )

    async def _fly(self, budget: _Budget, tg: asyncio.TaskGroup) -> str:
        if self.cfg.gp.hyper.background:
            self.refitter = _BackgroundRefit(self.cfg, tg)
        try:
            if self.waypoints is not None:
                return await self._fly_baseline(budget, self.waypoints)
            if self.cfg.accounting == "overlapped":
                return await self._fly_overlapped(budget, tg)
            return await self._fly_serial(budget)
        except MissionOver as over:
            return over.reason

    @staticmethod
    def _waypoint(thought: Thought) -> tuple[float, float] | None:
        """Where the plan goes next; None when the planner found nothing left to see."""
        if thought.plan is None:
            return None
        return (float(thought.plan.waypoint_m[0]), float(thought.plan.waypoint_m[1]))

    @staticmethod
    def _altitude(thought: Thought) -> float | None:
        """The altitude the plan flies at next (None: the one it flies at)."""
        return None if thought.plan is None else thought.plan.alt_m

    async def _ending(
        self, budget: _Budget, now_s: float, here_m: tuple[float, float], target_m: tuple[float, float] | None
    ) -> str | None:
        """Why the mission ends before flying to the planned ``target_m``, or None to fly on."""
        if target_m is None:
            return MAP_COMPLETE
        return await self._stop_reason(budget, now_s, here_m, target_m)

    async def _fly_serial(self, budget: _Budget) -> str:
        travel_s, note = 0.0, None
        at: tuple[float, float] | None = None  # the waypoint the vehicle arrived at, if it did
        frame = await self._capture()
        while True:
            t0 = await self._now_s()
            gp_s, samples = self._observe(frame)
            here = await self._position()
            thought = await self._think(at or here)
            self.state, self.partition = thought.state, thought.partition
            await self.autopilot.charge_compute(
                gp_s + thought.refit_s + thought.background_refit_s + thought.representation_s + thought.planning_s
            )
            now_s = await self._now_s()
            target = self._waypoint(thought)
            stop = await self._ending(budget, now_s, at or here, target)
            self._record(
                budget, now_s, here, frame, samples, gp_s, thought, now_s - t0, travel_s, None if stop else target, note
            )
            if stop or target is None:
                return stop or MAP_COMPLETE
            leg = await self._goto(budget, target, self._altitude(thought))
            travel_s, note = leg.travel_s, leg.note
            if leg.moved:
                at = target if leg.arrived else None
            frame = await self._capture() if leg.moved else None

    async def _fly_overlapped(self, budget: _Budget, tg: asyncio.TaskGroup) -> str:
        t0 = await self._now_s()
        frame = await self._capture()
        gp_s, samples = self._observe(frame)
        here = await self._position()
        thought = await self._think(here)
        self.state, self.partition = thought.state, thought.partition
        await self.autopilot.charge_compute(gp_s + thought.refit_s + thought.representation_s + thought.planning_s)
        travel_s, note = 0.0, None
        while True:
            now_s = await self._now_s()
            target = self._waypoint(thought)
            stop = await self._ending(budget, now_s, here, target)
            self._record(
                budget, now_s, here, frame, samples, gp_s, thought, now_s - t0, travel_s, None if stop else target, note
            )
            if stop or target is None:
                return stop or MAP_COMPLETE
            # Fly this leg while planning the next one from where this leg ends.
            alt = self._altitude(thought)
            ahead = tg.create_task(
                self._think(
                    target,
                    pending=self._pending_footprint(target, alt),
                    alt_m=self.commander.leg_alt_m if alt is None else alt,
                )
            )
            leg = await self._goto(budget, target, alt)
            t0 = await self._now_s()  # from here on the vehicle hovers until the next leg
            planned = await ahead
            travel_s, note = leg.travel_s, leg.note
            frame = await self._capture() if leg.moved else None
            # Nothing was folded in during the flight, so a refit made meanwhile applies as it is.
            self.state = planned.state
            gp_s, samples = self._observe(frame)
            here = await self._position()
            if leg.arrived:
                thought = planned
                overrun_s = thought.refit_s + thought.representation_s + thought.planning_s - travel_s
                compute_s = gp_s + max(0.0, overrun_s)
            else:  # blocked or interrupted: that plan started from the wrong place; plan from here
                thought = await self._think(here)
                self.state = thought.state
                compute_s = gp_s + thought.refit_s + thought.representation_s + thought.planning_s
            self.partition = thought.partition
            await self.autopilot.charge_compute(compute_s)

    async def _fly_baseline(self, budget: _Budget, source: WaypointSource) -> str:
        """The baselines' loop (lawnmower, random, oracle): a frame at each waypoint the source
        gives, the GP updated (and refitted) every frame for the map's figures, no planning on it."""
        travel_s, note = 0.0, None
        frame = await self._capture()
        while True:
            t0 = await self._now_s()
            gp_s, samples = self._observe(frame)
            here = await self._position()
            thought = await self._think(here, plan=False)
            self.state = thought.state
            background_s = thought.background_refit_s if self.cfg.accounting == "serial" else 0.0
            p0 = time.perf_counter()
            target = source.next_waypoint(here)
            if source.charges_compute:
                thought = replace(thought, planning_s=self._source_s + time.perf_counter() - p0)
                self._source_s = 0.0
            await self.autopilot.charge_compute(gp_s + thought.refit_s + background_s + thought.planning_s)
            now_s = await self._now_s()
            stop = None if target is None else await self._stop_reason(budget, now_s, here, target)
            self._record(
                budget, now_s, here, frame, samples, gp_s, thought, now_s - t0, travel_s, None if stop else target, note
            )
            if target is None:
                return source.stop_reason
            if stop:
                return stop
            leg = await self._goto(budget, target)
            source.leg_done(target, arrived=leg.arrived, moved=leg.moved)
            travel_s, note = leg.travel_s, leg.note
            frame = await self._capture() if leg.moved else None


async def fly_mission(
    mission: MissionConfig,
    *,
    autopilot: Autopilot,
    camera: Camera,
    area: MissionArea,
    truth: GroundTruth | None = None,
    journal: Journal | None = None,
    on_step: Callable[[StepMetrics], None] | None = None,
    fence: Geofence | None = None,
    failsafe: FailsafePolicy | None = None,
    on_event: Callable[[MissionEvent], None] | None = None,
) -> MissionResult:
    """Fly one mission and return its result; each step and failsafe event is journaled as it
    happens. ``fence`` and ``failsafe`` default to the mission file's own. The map's compute
    runs under ``compute_threads`` (BLAS in one thread, grid passes over the cores)."""
    with compute_threads():
        return await Mission(
            mission,
            autopilot=autopilot,
            camera=camera,
            area=area,
            truth=truth,
            journal=journal,
            on_step=on_step,
            fence=fence,
            failsafe=failsafe,
            on_event=on_event,
        ).run()
