"""The mission's only async code: one ``asyncio.TaskGroup`` that carries out the machine's
commands through the camera, the ``Commander`` and the journal, and feeds what comes of them back
as events (``agent.mission.step.advance`` decides everything else).

Compute (folding frames, refits, thinking) runs in worker threads so that the event loop keeps
serving the backend (telemetry, heartbeats) meanwhile; so do the journal's synced writes. The
budget is the vehicle's clock: over MAVLink the autopilot's ``time_boot_ms``, on which compute
time passes by itself while the vehicle hovers.

Everything said to the vehicle goes through ``agent.failsafe.Commander``: every waypoint passes
the geofence there, just before it is sent, and the failsafes act there too (a lost link or a
pilot in charge stops all commands until the policy says to resume or to end; the return is
commanded only while the agent has the vehicle).
"""

from __future__ import annotations

import asyncio
import inspect
import logging
import time
from collections.abc import Awaitable, Callable, Coroutine
from dataclasses import dataclass, field, replace
from typing import Any, TypeVar

import numpy as np

from agent.area import MissionArea
from agent.autopilot.base import Autopilot, AutopilotError, VehicleState
from agent.camera.frame import Camera, Frame, FrameError
from agent.camera.segmentation import validate_frame
from agent.compute.map_state import MapState, update
from agent.compute.refit import timed_adopt_refit, timed_refit
from agent.compute.seen_shares import cells_record
from agent.compute.settings import ComputeSettings
from agent.compute.think import think
from agent.config import MissionConfig
from agent.failsafe import Commander, MissionEvent, MissionOver, mission_fence
from agent.geo import Geofence
from agent.journal import Journal
from agent.mapping.nuts import precompile_nuts
from agent.mapping.representations.base import Partition
from agent.mapping.scalable import SparseNote
from agent.metrics import Evaluator, StepMetrics
from agent.mission.events import (
    Abandon,
    Announce,
    Capture,
    CatchUp,
    ChargeCompute,
    Charged,
    Command,
    Compute,
    Computed,
    Ended,
    Event,
    FoldedFrame,
    FrameTaken,
    Goto,
    LegDone,
    Passing,
    Record,
    Refit,
    RefitReady,
    Started,
    Stop,
    Target,
)
from agent.mission.policy import FailsafePolicy
from agent.mission.resume import Resumed
from agent.mission.settings import FlightSettings
from agent.mission.step import MissionState, advance
from agent.planning.baselines import WaypointSource, baseline_source
from agent.signals import INTERRUPT_WAIT_S, EndRequest
from agent.stop_reason import StopReason
from agent.tasks import task_scope

log = logging.getLogger(__name__)

CAPTURE_TIMEOUT_S = 10.0
COMMAND_TIMEOUT_S = 120.0

T = TypeVar("T")


class _Ended(Exception):
    """An end request came before the mission flew its first leg."""


@dataclass(frozen=True)
class MissionResult:
    """The outcome of a mission: every step's figures, the path flown and the final map."""

    steps: list[StepMetrics]
    trajectory_m: np.ndarray
    stop_reason: StopReason
    state: MapState
    partition: Partition | None
    budget_used_s: float
    wall_s: float
    events: list[MissionEvent] = field(default_factory=list)
    telemetry: dict[str, Any] = field(default_factory=dict)  # what the backend kept out (TelemetryGuard.counts)


class _Source:
    """A baseline's waypoint source, with the compute of its calls since the last step."""

    def __init__(self, source: WaypointSource) -> None:
        self.source = source
        self.pending_s = 0.0

    def observed(self, frame: Frame) -> None:
        t0 = time.perf_counter()
        self.source.observed(frame.footprint)
        if self.source.charges_compute:
            self.pending_s += time.perf_counter() - t0


def fold_and_think(cmd: Compute, settings: ComputeSettings, source: _Source | None) -> Computed:
    """Carry out a ``Compute``: fold its frames into the map, then think (or ask the baseline's
    source) unless it only folds. Pure but for the source's state and the timings."""
    t0 = time.perf_counter()
    state = cmd.state
    folded = []
    for f in cmd.frames:
        state, xy_m, weed, cells = update(
            state, f.frame, cells_per_side=f.cells_per_side, noise_scale=f.noise_scale, finds_weed=f.finds_weed
        )
        folded.append(FoldedFrame(f.frame.footprint, f.here_m, xy_m, weed, f.in_passing, cells))
    gp_s = time.perf_counter() - t0
    if cmd.kind == "fold":
        return Computed("fold", state, tuple(folded), gp_s)
    assert cmd.here_m is not None
    if source is not None:
        thought = think(state, cmd.area, settings, position_m=cmd.here_m, plan=False, refit=cmd.refit)
        p0 = time.perf_counter()
        waypoint = source.source.next_waypoint(cmd.here_m)
        if source.source.charges_compute:
            thought = replace(thought, planning_s=source.pending_s + time.perf_counter() - p0)
            source.pending_s = 0.0
        target = None if waypoint is None else Target(waypoint)
        return Computed(cmd.kind, thought.state, tuple(folded), gp_s, thought, target, source.source.stop_reason)
    thought = think(
        state,
        cmd.area,
        settings,
        position_m=cmd.here_m,
        alt_m=cmd.alt_m,
        pending=cmd.pending,
        refit=cmd.refit,
        left_s=cmd.left_s,
    )
    p = thought.plan
    target = None if p is None else Target((float(p.waypoint_m[0]), float(p.waypoint_m[1])), p.alt_m)
    return Computed(cmd.kind, thought.state, tuple(folded), gp_s, thought, target, StopReason.MAP_COMPLETE)


def journal_record(record: Record, metrics: StepMetrics, flight: int) -> dict[str, Any]:
    """A step's line in ``log.jsonl``."""
    line: dict[str, Any] = {"kind": "step", "flight": flight, **metrics.as_dict()}
    if record.observations is not None:
        line["observations"] = {"xy_m": record.observations[0], "weed_fraction": record.observations[1]}
    if record.cells is not None:
        line["cells"] = cells_record(record.cells)
    if record.via_m:
        line["via_m"] = [list(p) for p in record.via_m]
    if record.footprint is not None:
        fp = record.footprint
        line["footprint"] = {"x_m": fp.center_x_m, "y_m": fp.center_y_m, "side_m": fp.side_m, "alt_m": fp.alt_m}
        if fp.corners_m is not None:
            line["footprint"]["corners_m"] = fp.corners_m
    if record.note is not None:
        line["note"] = record.note
    if record.frame_skipped:
        line["frame_skipped"] = True
    h = record.state.gp.hyper
    line["hyper"] = {"signal_var": h.signal_var, "lengthscale": h.lengthscale, "noise_var": h.noise_var}
    t = record.thought
    if t is not None and t.plan is not None:
        p = t.plan
        line["plan"] = {
            "waypoint_m": p.waypoint_m,
            "utility": p.utility,
            "information": p.information,
            "cost_m": p.cost_m,
            "revisit": p.revisit,
            "n_candidates": p.n_candidates,
            "n_paths": p.n_paths,
            "gain_m2": p.gain_m2,
        }
    if record.next_waypoint_m is not None:
        line["next_waypoint_m"] = record.next_waypoint_m
    return line


class MissionDriver:
    """Runs one mission: the machine's commands carried out, their outcomes fed back.

    Built by the composition root (``agent.app.Flight.fly``). ``evaluator`` fills each step's
    figures against a simulated world's truth (None: a real flight's, without them);
    ``waypoints`` is a baseline's source that needs the truth (the oracle; None: the mission's
    own baseline). ``settings`` are the flight's, frozen once (None: made here from the mission,
    with ``failsafe`` as its policy); ``fence`` defaults to the mission file's own; ``resumed``
    continues the map (and the journal's flights) of earlier flights; ``ending`` (set by a
    signal) ends the mission early, with the return and the summary as any end has."""

    def __init__(
        self,
        mission: MissionConfig,
        *,
        autopilot: Autopilot,
        camera: Camera,
        area: MissionArea,
        evaluator: Evaluator | None = None,
        waypoints: WaypointSource | None = None,
        journal: Journal | None = None,
        on_step: Callable[[StepMetrics], None] | None = None,
        fence: Geofence | None = None,
        failsafe: FailsafePolicy | None = None,
        on_event: Callable[[MissionEvent], None] | None = None,
        resumed: Resumed | None = None,
        ending: EndRequest | None = None,
        settings: FlightSettings | None = None,
        on_connected: Callable[[], None] | None = None,
    ) -> None:
        self.cfg = mission
        self.on_connected = on_connected
        self.ending = ending
        self.autopilot = autopilot
        self.camera = camera
        self.area = area
        self.journal = journal
        self.on_step = on_step
        self.flight_settings = (
            settings if settings is not None else FlightSettings.from_mission(mission, area, failsafe)
        )
        self.settings = self.flight_settings.step
        self.compute = self.flight_settings.compute
        self.commander = Commander(
            autopilot,
            fence=fence if fence is not None else mission_fence(mission, area),
            policy=self.flight_settings.policy,
            alt_m=mission.vehicle.alt_m,
            speed_m_s=mission.vehicle.speed_m_s,
            climb_m_s=mission.vehicle.climb_m_s,
            journal=journal,
            on_event=on_event,
        )
        self.evaluator = evaluator
        if evaluator is not None:
            for footprint in resumed.footprints if resumed is not None else ():
                evaluator.seen(footprint)
        self.source = None
        if self.settings.schedule == "baseline":
            self.source = _Source(waypoints if waypoints is not None else baseline_source(mission, area))
        self.resumed = resumed
        self.flight = resumed.flight if resumed is not None else 1
        self.steps: list[StepMetrics] = []
        self.trajectory: list[tuple[float, float]] = []
        self._events: asyncio.Queue[Event] = asyncio.Queue()
        self._t0_s = 0.0
        self._leg: asyncio.Task[None] | None = None
        self._journal_lost = False
        self._sparse_note: SparseNote | None = None  # the map's, as the journal last said it

    # -- the mission ---------------------------------------------------------------------------

    async def run(self) -> MissionResult:
        wall0 = time.perf_counter()
        r = self.resumed
        if r is None:
            state = MissionState.initial(MapState.initial(self.area, self.compute), self.settings)
        else:
            state = replace(MissionState.initial(r.map, self.settings), steps=r.steps)
        if self.journal is not None:
            self.journal.begin_flight(self.flight, mission_hash=self.cfg.identity_hash())
        reason, now_s, flying = StopReason.ERROR, 0.0, False
        try:
            try:
                await self._unless_ended(self.commander.connect())
                if self.on_connected is not None:  # the autopilot's placement known: said before anything flies
                    self.on_connected()
                await self._before_take_off()
                self._t0_s = await self._unless_ended(self.commander.take_off())
                flying = True
                try:
                    state = await self._fly(state)
                    reason = state.reason or StopReason.ERROR
                finally:
                    await self._finish(reason)
            except _Ended:
                reason = StopReason.INTERRUPTED
                if flying or (await self.commander.vehicle()).in_air:  # cut short in the take-off
                    self._t0_s = await self.commander.now_s()
                    await self.commander.event("interrupted", f"{self._ending_reason()} during take-off: ending")
                    await self._finish(reason)
                else:
                    await self.commander.event("interrupted", f"{self._ending_reason()} before take-off: nothing flew")
            if self._t0_s or self.steps:
                self.trajectory.append(await self.commander.position())
                now_s = await self.commander.now_s()
            if self.journal is not None:
                end = {
                    "kind": "end",
                    "flight": self.flight,
                    "stop_reason": reason,
                    "budget_used_s": now_s - self._t0_s,
                    "telemetry": self.telemetry_counts(),
                }
                await asyncio.to_thread(self.journal.append, end)
        finally:
            await self.autopilot.close()
        return MissionResult(
            steps=self.steps,
            trajectory_m=np.asarray(self.trajectory, dtype=float).reshape(-1, 2),
            stop_reason=reason,
            state=state.map,
            partition=state.partition,
            budget_used_s=now_s - self._t0_s,
            wall_s=time.perf_counter() - wall0,
            events=self.commander.events,
            telemetry=self.telemetry_counts(),
        )

    def telemetry_counts(self) -> dict[str, Any]:
        """What the backend kept out of the telemetry (implausible, foreign, flaps), if it says."""
        return dict(self.autopilot.telemetry_counts)

    def _ending_reason(self) -> str:
        e = self.ending
        return e.reason if e is not None and e.reason is not None else "an end request"

    async def _unless_ended(self, work: Coroutine[Any, Any, T]) -> T:
        """``work``, unless an end request comes first: then ``work`` is cancelled and
        ``_Ended`` raised."""
        if self.ending is None:
            return await work
        async with task_scope() as tg:
            doing = tg.create_task(work)
            ended = tg.create_task(self.ending.first.wait())
            await asyncio.wait({doing, ended}, return_when=asyncio.FIRST_COMPLETED)
            ended.cancel()
            if not doing.done():
                doing.cancel()
        if doing.cancelled():
            raise _Ended
        return doing.result()

    async def _before_take_off(self) -> None:
        """On the ground, connected: the autopilot's own return for the reserve, its failsafes,
        a vehicle already in the air, the sampler compiled before the budget starts."""
        profile = self.autopilot.return_profile
        if profile is not None:  # the autopilot's own return, for the reserve
            self.settings = replace(self.settings, return_profile=profile)
        findings = self.autopilot.failsafe_findings
        if self.cfg.failsafe.upload_fence:  # the agent's geofence as the autopilot's own, a second line
            async with asyncio.timeout(COMMAND_TIMEOUT_S):
                fence = await self._unless_ended(self.autopilot.upload_fence(self.commander.fence))
            await self.commander.event("autopilot fence", fence.describe(), fence_ok=fence.ok)
            if not fence.ok and self.cfg.failsafe.require_autopilot_failsafes:
                raise AutopilotError(f"{fence.describe()}: not taking off (failsafe.require_autopilot_failsafes)")
            findings = [*(findings if findings is not None else []), fence]
        if findings is not None:
            await self.commander.autopilot_failsafes(findings, require=self.cfg.failsafe.require_autopilot_failsafes)
        resuming = self.resumed is not None and self.resumed.unfinished_s is not None
        await self.commander.refuse_airborne(resuming=resuming)
        s = await self.commander.vehicle()
        if s.armed and s.in_air and self.resumed is not None and self.resumed.unfinished_s is not None:
            left_s = max(0.0, self.cfg.budget_s - self.resumed.unfinished_s)
            self.settings = replace(self.settings, budget_s=left_s)
            await self.commander.event(
                "budget left", f"{left_s:.0f} of {self.cfg.budget_s:.0f} s: the interrupted flight used the rest"
            )
        h = self.cfg.gp.hyper
        if h.method == "nuts":  # compile the sampler on the ground, before the budget starts
            await self._unless_ended(
                asyncio.to_thread(
                    precompile_nuts,
                    num_warmup=h.nuts.num_warmup,
                    num_samples=h.nuts.num_samples,
                    warm_warmup=h.nuts.warm_warmup,
                    max_tree_depth=h.nuts.max_tree_depth,
                )
            )

    async def _finish(self, reason: StopReason) -> None:
        interrupted = reason is StopReason.INTERRUPTED
        timeout_s = INTERRUPT_WAIT_S if interrupted else COMMAND_TIMEOUT_S + self.cfg.budget_s
        skip = self.ending.second if self.ending is not None else None
        await self.commander.finish(reason, timeout_s=timeout_s, skip=skip)

    async def _fly(self, state: MissionState) -> MissionState:
        """Feed the machine until it says ``Stop``; every task it started is under one TaskGroup."""
        async with asyncio.TaskGroup() as tg:
            tasks: set[asyncio.Task[None]] = set()

            def spawn(work: Awaitable[Event]) -> asyncio.Task[None]:
                async def deliver() -> None:
                    self._events.put_nowait(await work)

                def close_unstarted(task: asyncio.Task[None]) -> None:
                    # cancelled before it ran (the mission ended meanwhile): its work never began
                    if task.cancelled() and inspect.iscoroutine(work):
                        if inspect.getcoroutinestate(work) == inspect.CORO_CREATED:
                            work.close()

                task = tg.create_task(deliver())
                tasks.add(task)
                task.add_done_callback(tasks.discard)
                task.add_done_callback(close_unstarted)
                return task

            if self.ending is not None:
                spawn(self._end_requested(self.ending))
            here = await self.commander.position()
            state, commands = advance(state, Started(here, self._t0_s), await self.commander.now_s(), self.settings)
            while True:
                for command in commands:
                    await self._execute(command, spawn, state)
                if state.phase == "done":
                    break
                event = await self._events.get()
                state, commands = advance(state, event, await self.commander.now_s(), self.settings)
            for task in tasks:  # a background refit still running: its result is not needed
                task.cancel()
        return state

    async def _end_requested(self, ending: EndRequest) -> Ended:
        """The mission's end when the process is asked to end: the leg in flight is dropped, the
        frames pending are still folded and recorded, then the return."""
        await ending.first.wait()
        if self._leg is not None:
            self._leg.cancel()
        how = "returning to launch" if self.cfg.autopilot.end_action == "rtl" else "landing"
        message = f"{self._ending_reason()}: the mission ends, {how}"
        await self.commander.event("interrupted", message, signal=ending.reason)
        return Ended(StopReason.INTERRUPTED, message)

    async def _execute(
        self, command: Command, spawn: Callable[[Awaitable[Event]], asyncio.Task[None]], state: MissionState
    ) -> None:
        match command:
            case Capture(in_passing=in_passing):
                spawn(self._capture(in_passing))
            case Compute():
                spawn(asyncio.to_thread(fold_and_think, command, self.compute, self.source))
            case Refit(state=snapshot):
                spawn(self._refit(snapshot))
            case CatchUp(refitted=refitted, current=current):
                spawn(self._catch_up(refitted, current))
            case Goto(target=target, alt_m=alt_m):
                self._leg = spawn(self._goto(target, alt_m))
            case Abandon(reason=reason, message=message):
                if self._leg is not None:
                    self._leg.cancel()
                self._events.put_nowait(Ended(reason, message))
            case ChargeCompute(seconds=seconds):
                spawn(self._charge(seconds))
            case Record():
                await self._record(command)
            case Announce(kind=kind, message=message):
                await self.commander.event(kind, message)
            case Stop():
                pass

    # -- the outside world ---------------------------------------------------------------------

    async def _capture(self, in_passing: bool) -> FrameTaken:
        frame: Frame | None = None
        why = None
        try:
            async with asyncio.timeout(CAPTURE_TIMEOUT_S):
                frame = await self.camera.capture()
            validate_frame(frame)
        except (FrameError, TimeoutError) as exc:
            log.warning("frame skipped: %s", exc)
            frame, why = None, str(exc) or type(exc).__name__
        except Exception as exc:  # a camera's or a model's own failure: this frame's gap, not the flight's end
            log.warning("frame skipped: %s: %s", type(exc).__name__, exc)
            frame, why = None, f"camera error ({type(exc).__name__}: {exc})"
        if frame is not None and self.source is not None:
            self.source.observed(frame)
        return FrameTaken(frame, await self.commander.position(), in_passing=in_passing, why=why)

    async def _refit(self, snapshot: MapState) -> RefitReady:
        refitted, seconds = await asyncio.to_thread(timed_refit, snapshot, self.compute)
        return RefitReady(refitted, seconds)

    async def _catch_up(self, refitted: MapState, current: MapState) -> RefitReady:
        caught_up, seconds = await asyncio.to_thread(timed_adopt_refit, refitted, current)
        return RefitReady(caught_up, seconds)

    async def _goto(self, target: Target, alt_m: float) -> Event:
        async def in_passing(s: VehicleState, lost_s: float | None) -> None:
            self._events.put_nowait(Passing(s, lost_s))

        try:
            leg = await self.commander.goto(target.xy_m, alt_m=alt_m, in_passing=in_passing)
        except MissionOver as over:
            return Ended(over.reason, over.message)
        if self.source is not None:
            self.source.source.leg_done(target.xy_m, arrived=leg.arrived, moved=leg.moved)
        here = await self.commander.position()
        return LegDone(leg.travel_s, leg.distance_m, leg.moved, leg.arrived, here, leg.note, leg.blocked, leg.via_m)

    async def _charge(self, seconds: float) -> Charged:
        async with asyncio.timeout(COMMAND_TIMEOUT_S + seconds):
            await self.autopilot.charge_compute(seconds)
        s = await self.commander.vehicle()
        return Charged(s.xy_m, s.battery_remaining_pct)

    async def _record(self, record: Record) -> None:
        metrics = record.metrics
        if self.evaluator is not None:
            state = record.state
            metrics = self.evaluator.evaluate(
                metrics, state.mean_map(self.area), record.footprint, state.zones_map(self.area)
            )
        self.steps.append(metrics)
        self.trajectory.extend(record.via_m)
        self.trajectory.append((metrics.x_m, metrics.y_m))
        note = record.state.gp.sparse_note
        went_sparse = note is not None and note != self._sparse_note
        self._sparse_note = note
        if self.journal is not None:
            line = journal_record(record, metrics, self.flight)
            if went_sparse:  # when and why the map went sparse (or was loaded sparse), once
                line["map"] = record.state.gp.form()
            await asyncio.to_thread(self.journal.append, line)
            await self._check_journal()
        if self.on_step is not None:
            self.on_step(metrics)

    async def _check_journal(self) -> None:
        """A journal that could no longer write (a full disk) ends the mission: what is not on
        disk could not be resumed from, so the vehicle flies the mission's ending now."""
        lost = self.journal.lost if self.journal is not None else None
        if lost is None or self._journal_lost:
            return
        self._journal_lost = True
        reason = StopReason.DISK_FULL if lost.disk_full else StopReason.JOURNAL_ERROR
        await self.commander.event(reason, f"{lost.describe()}; the mission ends")
        if self._leg is not None:  # as an abandoned mission: the leg in flight gives way to the ending
            self._leg.cancel()
        self._events.put_nowait(Ended(reason, lost.describe()))
