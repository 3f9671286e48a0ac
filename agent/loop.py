"""The mission: capture → observe → GP update → representation → plan → goto, until the budget ends.

One ``asyncio.TaskGroup`` owns a mission. Compute runs in a worker thread so that the event loop
keeps serving the backend (telemetry, heartbeats) while the agent thinks. The budget is charged with
the vehicle's clock (travel) and, by the mission's ``accounting``, with compute time:
``serial`` charges all of it (the paper), ``overlapped`` plans the next leg while flying this one
and charges only the part that outlasts the flight. Over MAVLink the clock is the autopilot's
``time_boot_ms``: compute time passes on it by itself while the vehicle hovers.

Every waypoint passes the geofence in ``_goto``, the one place waypoints are sent from, and the
failsafes (``agent.failsafe``) act there too: a lost link or a pilot in charge stops all commands
until the policy says to resume or to end; the battery reserve ends the mission like the budget
does. The end of a mission commands the return only while the agent is in control of the vehicle.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from agent.area import MissionArea
from agent.autopilot.base import Autopilot, AutopilotError, LinkLostError, OutsideGeofenceError, PilotOverrideError, VehicleState
from agent.camera.frame import Camera, Footprint, Frame, FrameError, footprint_side_m
from agent.camera.segmentation import validate_frame
from agent.config import MissionConfig
from agent.failsafe import FailsafePolicy, MissionEvent, MissionOver, exclude_around, mission_fence
from agent.geo import Geofence
from agent.journal import Journal
from agent.mapping.representations.base import Partition
from agent.metrics import CoverageTally, GroundTruth, StepMetrics, mean_variance, rmse, sample_grid
from agent.pipeline import MapState, Thought, think, update
from agent.planning.lawnmower import lawnmower_waypoints

log = logging.getLogger(__name__)

CAPTURE_TIMEOUT_S = 10.0
COMMAND_TIMEOUT_S = 120.0
CONNECT_TIMEOUT_S = 300.0  # the backends' own, shorter timeouts speak first, with their reasons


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


@dataclass(frozen=True)
class _Leg:
    """One commanded waypoint: vehicle seconds it took, whether the vehicle moved and arrived."""

    travel_s: float
    moved: bool
    arrived: bool
    note: str | None = None  # why it did not simply arrive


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
        self.on_event = on_event
        self.fence = fence if fence is not None else mission_fence(mission, area)
        self.policy = failsafe if failsafe is not None else FailsafePolicy.from_config(mission.failsafe)
        self.state = MapState.initial(area, mission)
        self.tally = CoverageTally(truth) if truth is not None else None
        self.steps: list[StepMetrics] = []
        self.trajectory: list[tuple[float, float]] = []
        self.events: list[MissionEvent] = []
        self.partition: Partition | None = None
        self.distance_m = 0.0
        self.footprint_m = footprint_side_m(mission.vehicle.alt_m, mission.camera.fov_deg)
        self._last_frame_xy: tuple[float, float] | None = None

    # -- the outside world -------------------------------------------------------------------

    async def _vehicle(self) -> VehicleState:
        async with asyncio.timeout(COMMAND_TIMEOUT_S):
            return await self.autopilot.state()

    async def _position(self) -> tuple[float, float]:
        s = await self._vehicle()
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
        self._last_frame_xy = frame.footprint.center_m
        return frame

    async def _event(self, kind: str, message: str, **data: object) -> None:
        """Record what a failsafe did: the journal, the result, the log and ``on_event``."""
        event = MissionEvent(await self._now_s(), kind, message, dict(data))
        self.events.append(event)
        log.info("%s: %s", kind, message)
        if self.journal is not None:
            self.journal.append({"kind": "event", "event": kind, "time_s": event.time_s, "message": message, **data})
        if self.on_event is not None:
            self.on_event(event)

    async def _goto(self, budget: _Budget, target_m: tuple[float, float]) -> _Leg:
        """Command one waypoint, the only place waypoints are sent from: the geofence check just
        before sending, then the flight, riding out a lost link or a pilot in charge by the
        failsafe policy (``MissionOver`` when it says to end). Returns the leg on the mission clock."""
        alt_m = self.cfg.vehicle.alt_m
        why = self.fence.violation(target_m[0], target_m[1], alt_m)
        if why is not None:
            await self._blocked(target_m, why)
            return _Leg(0.0, moved=False, arrived=False, note="waypoint blocked")
        start = await self._position()
        t0 = await self._now_s()
        note = None
        try:
            async with asyncio.timeout(COMMAND_TIMEOUT_S + math.dist(start, target_m) / self.cfg.vehicle.speed_m_s):
                await self.autopilot.goto(target_m[0], target_m[1], alt_m)
        except OutsideGeofenceError as exc:  # a backend with a fence of its own refused it
            await self._blocked(target_m, str(exc))
            return _Leg(0.0, moved=False, arrived=False, note="waypoint blocked")
        except (LinkLostError, PilotOverrideError) as exc:
            await self._ride_out(budget, exc)
            note = "resumed after link loss" if isinstance(exc, LinkLostError) else "resumed after pilot override"
        end = await self._position()
        self.distance_m += math.dist(start, end)
        return _Leg(await self._now_s() - t0, moved=True, arrived=note is None, note=note)

    async def _blocked(self, target_m: tuple[float, float], why: str) -> None:
        """A waypoint the fence refused: journaled, never sent, and its ground taken off the plan."""
        await self._event("waypoint blocked", f"not sent: {why}", waypoint_m=list(target_m))
        area = exclude_around(self.plan_area, target_m, self.footprint_m)
        if area is None:
            raise MissionOver("no admissible waypoint", "every candidate viewpoint lies outside the geofence")
        self.plan_area = area

    async def _ride_out(self, budget: _Budget, cause: AutopilotError) -> None:
        """Command nothing until the agent may fly again: the link is back and the vehicle is in
        the agent's mode. Frames keep coming in while the pose is known and the vehicle moves.
        Raises ``MissionOver`` when the policy says to end."""
        loop = asyncio.get_running_loop()
        lost_since: float | None = None
        overridden = False
        if isinstance(cause, LinkLostError):
            lost_since = loop.time()
            await self._event("link lost", f"{cause}; no waypoint is sent until it is back")
        else:
            overridden = True
            await self._override(str(cause), (await self._vehicle()).mode)
        while True:
            s = await self._vehicle()
            if not s.link_ok:
                if lost_since is None:
                    lost_since = loop.time()
                    await self._event("link lost", "no heartbeat from the autopilot; no waypoint is sent until it is back")
                if loop.time() - lost_since > self.policy.link_lost_give_up_s:
                    message = (f"no heartbeat for {loop.time() - lost_since:.0f} s: the agent gives up; "
                               "the autopilot's own failsafe governs the vehicle")
                    await self._event("link given up", message)
                    raise MissionOver("link lost", message)
            else:
                if lost_since is not None:
                    await self._event("link back", f"heartbeat back after {loop.time() - lost_since:.1f} s")
                    lost_since = None
                if s.in_control:
                    if overridden:
                        await self._event("control back", f"the vehicle is in {s.mode} again: the mission resumes")
                    return
                if not overridden:
                    overridden = True
                    await self._override(f"the vehicle left the agent's mode (now {s.mode})", s.mode)
                if budget.left_s(s.time_s) <= 0:
                    raise MissionOver("budget", "the budget ran out while the pilot had the vehicle")
                if self._battery_low(s):
                    raise MissionOver("battery reserve", f"battery at {s.battery_remaining_pct:.0f} % while the pilot had the vehicle")
                await self._observe_in_passing(budget, s)
            await asyncio.sleep(self.policy.poll_s)

    async def _override(self, why: str, mode: str | None) -> None:
        what = "resumes when it comes back" if self.policy.on_pilot_override == "resume" else "ends"
        await self._event("pilot override", f"{why}: nothing is commanded; the mission {what}", mode=mode)
        if self.policy.on_pilot_override == "end":
            raise MissionOver("pilot override", f"the pilot has the vehicle ({mode})")

    async def _observe_in_passing(self, budget: _Budget, s: VehicleState) -> None:
        """While someone else flies: a frame whenever the vehicle has moved a footprint's side."""
        if not s.in_air or (self._last_frame_xy is not None and math.dist(self._last_frame_xy, s.xy_m) < self.footprint_m):
            return
        frame = await self._capture()
        if frame is not None:
            gp_s, samples = self._observe(frame)
            self._record(budget, await self._now_s(), s.xy_m, frame, samples, gp_s, None, 0.0, 0.0, None,
                         note="observed while not in control")

    def _battery_low(self, s: VehicleState) -> bool:
        return s.battery_remaining_pct is not None and s.battery_remaining_pct <= self.policy.battery_reserve_pct

    async def _stop_reason(self, budget: _Budget, now_s: float, here_m: tuple[float, float], target_m: tuple[float, float] | None) -> str | None:
        """Why the mission must end before flying to ``target_m``, or None to fly on."""
        if budget.left_s(now_s) <= 0:
            return "budget"
        if target_m is not None and not self._reserve_ok(budget, now_s, here_m, target_m):
            return "return reserve"
        s = await self._vehicle()
        if self._battery_low(s):
            await self._event("battery reserve", f"battery at {s.battery_remaining_pct:.0f} %, reserve "
                              f"{self.policy.battery_reserve_pct:g} %: returning to launch")
            return "battery reserve"
        return None

    async def _think(self, here_m: tuple[float, float], **kwargs: object) -> Thought:
        return await asyncio.to_thread(think, self.state, self.plan_area, self.cfg, position_m=here_m, **kwargs)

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
        try:
            async with asyncio.timeout(CONNECT_TIMEOUT_S):
                await self.autopilot.connect()
            budget = _Budget(self.cfg.budget_s, await self._take_off())
            reason = "error"
            try:
                async with asyncio.TaskGroup() as tg:
                    flight = tg.create_task(self._fly(budget, tg))
                reason = flight.result()
            finally:
                await self._finish(reason)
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
            events=self.events,
        )

    async def _take_off(self) -> float:
        """Arm and climb to the mission altitude; returns the mission time of lift-off, where the
        budget starts (waiting for the autopilot's pre-arm checks is not flight time). A refusal
        raises: nothing has flown, and there is nothing to undo."""
        t_ground = await self._now_s()

        async def watch() -> None:
            nonlocal t_ground
            while True:
                s = await self.autopilot.state()
                if s.alt_m > 0.1:
                    return
                t_ground = max(t_ground, s.time_s)
                await asyncio.sleep(self.policy.poll_s)

        watcher = asyncio.create_task(watch())
        try:
            async with asyncio.timeout(CONNECT_TIMEOUT_S):
                await self.autopilot.takeoff(self.cfg.vehicle.alt_m)
        finally:
            watcher.cancel()
        return t_ground

    async def _finish(self, reason: str) -> None:
        """Return to launch (or land), but only while the agent may command the vehicle."""
        s = await self._vehicle()
        if not s.link_ok:
            await self._event("no return commanded", f"mission over ({reason}) without a link: the autopilot's own failsafe brings the vehicle home")
            return
        if not s.in_control:
            await self._event("no return commanded", f"mission over ({reason}) while the pilot has the vehicle ({s.mode}): nothing is commanded")
            return
        try:
            async with asyncio.timeout(COMMAND_TIMEOUT_S + self.cfg.budget_s):
                await self.autopilot.return_to_launch()
        except (LinkLostError, PilotOverrideError) as exc:
            await self._event("return interrupted", f"{exc}: nothing more is commanded")

    async def _fly(self, budget: _Budget, tg: asyncio.TaskGroup) -> str:
        try:
            if self.cfg.planner.kind == "lawnmower":
                return await self._fly_lawnmower(budget)
            if self.cfg.accounting == "overlapped":
                return await self._fly_overlapped(budget, tg)
            return await self._fly_serial(budget)
        except MissionOver as over:
            return over.reason

    @staticmethod
    def _waypoint(thought: Thought) -> tuple[float, float]:
        assert thought.plan is not None
        return (float(thought.plan.waypoint_m[0]), float(thought.plan.waypoint_m[1]))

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
            await self.autopilot.charge_compute(gp_s + thought.refit_s + thought.representation_s + thought.planning_s)
            now_s = await self._now_s()
            target = self._waypoint(thought)
            stop = await self._stop_reason(budget, now_s, at or here, target)
            self._record(budget, now_s, here, frame, samples, gp_s, thought, now_s - t0, travel_s,
                         None if stop else target, note)
            if stop:
                return stop
            leg = await self._goto(budget, target)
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
            stop = await self._stop_reason(budget, now_s, here, target)
            self._record(budget, now_s, here, frame, samples, gp_s, thought, now_s - t0, travel_s,
                         None if stop else target, note)
            if stop:
                return stop
            # Fly this leg while planning the next one from where this leg ends.
            ahead = tg.create_task(self._think(target, pending=self._pending_footprint(target)))
            leg = await self._goto(budget, target)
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

    async def _fly_lawnmower(self, budget: _Budget) -> str:
        waypoints = lawnmower_waypoints(
            self.area.grid,
            self.area.field_mask,
            footprint_side_m=self.footprint_m,
            overlap=self.cfg.planner.lawnmower.overlap,
            start_m=np.asarray(self.area.start_m),
        )
        travel_s, note, k = 0.0, None, 0
        frame = await self._capture()
        while True:
            t0 = await self._now_s()
            gp_s, samples = self._observe(frame)
            here = await self._position()
            thought = await self._think(here, plan=False)
            self.state = thought.state
            await self.autopilot.charge_compute(gp_s + thought.refit_s)
            now_s = await self._now_s()
            target = None if k >= len(waypoints) else (float(waypoints[k][0]), float(waypoints[k][1]))
            stop = None if target is None else await self._stop_reason(budget, now_s, here, target)
            self._record(budget, now_s, here, frame, samples, gp_s, thought, now_s - t0, travel_s,
                         None if stop else target, note)
            if target is None:
                return "lawnmower complete"
            if stop:
                return stop
            leg = await self._goto(budget, target)
            if leg.arrived or not leg.moved:  # an interrupted lane is flown again; a blocked point skipped
                k += 1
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
    happens. ``fence`` and ``failsafe`` default to the mission file's own."""
    return await Mission(
        mission, autopilot=autopilot, camera=camera, area=area, truth=truth, journal=journal, on_step=on_step,
        fence=fence, failsafe=failsafe, on_event=on_event,
    ).run()
