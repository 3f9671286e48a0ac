"""The mission as one machine: ``advance(state, event, now_s, settings) -> (state, commands)``.

No I/O and no clock of its own: ``now_s`` is the vehicle clock at the event, given by the driver.
Every frame the camera hands over joins ``MissionState.pending`` once, and leaves it only when a
``Computed`` event brings back the map it was folded into; only ``Computed`` (and ``RefitReady``,
which adds no observation) replaces the map, and one ``Compute`` is in flight at a time, so every
observation is in the map exactly once.

A step: take a frame (``capture``), decide where to fly (``decide``), hover for the compute the
schedule charges (``charge``), record the step and fly (``fly``). The schedules differ in one
place, where the decision comes from: ``serial`` and ``baseline`` think while the vehicle hovers;
``overlapped`` thinks about the next leg while flying this one (``ahead``) and, once the leg has
arrived, only folds the new frame and charges what the thinking outlasted the flight. Frames taken
while someone else flies (``Passing``) are folded as soon as the compute is free and recorded as
steps of their own. Budget, return reserve, battery reserve and map certainty end the mission
before a leg; the failsafe policy ends it during one (a link lost too long, a pilot's override
under ``end``, the budget or the battery running out while the pilot flies: ``Abandon``), or an
autopilot error does (``Ended``); either way the frames still pending are folded and recorded
before ``Stop``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

from agent.area import MissionArea, exclude_around
from agent.autopilot.base import VehicleState, travel_time_s
from agent.compute.map_state import MapState
from agent.compute.refit import adopt_refit
from agent.compute.think import Thought
from agent.mapping.representations.base import Partition
from agent.metrics import StepMetrics, mean_variance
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
    PendingFrame,
    Record,
    Refit,
    RefitReady,
    Started,
    Stop,
    Target,
)
from agent.mission.policy import before_leg, while_passing
from agent.mission.settings import StepSettings
from agent.stop_reason import StopReason

Phase = Literal["ready", "capture", "decide", "charge", "fly", "ending", "done"]

IN_PASSING_NOTE = "observed while not in control"


@dataclass(frozen=True)
class Draft:
    """The step being put together: where it started hovering, how the leg before it went, and
    what has been decided so far."""

    t0_s: float
    travel_s: float = 0.0
    note: str | None = None
    here_m: tuple[float, float] | None = None
    skipped: bool = False  # the camera gave no frame
    frame: FoldedFrame | None = None
    gp_s: float = 0.0  # folding this step's frames
    thought: Thought | None = None
    target: Target | None = None
    end_reason: StopReason | None = None
    charge_s: float = 0.0
    background_s: float = 0.0  # the background refits this step accounts for
    via_m: tuple[tuple[float, float], ...] = ()  # corners the leg here turned at (around no-fly zones)
    recorded: bool = False  # its step is in the log


@dataclass(frozen=True)
class MissionState:
    """Everything the mission knows, frozen. ``area_planned`` is the mission area less the ground around
    blocked waypoints; ``at_m`` the waypoint the vehicle arrived at (plans start there, not from
    telemetry's centimetre noise)."""

    map: MapState
    area_planned: MissionArea
    phase: Phase = "ready"
    t0_s: float = 0.0
    draft: Draft = field(default_factory=lambda: Draft(0.0))
    pending: tuple[PendingFrame, ...] = ()
    computing: Literal["fold", "plan", "ahead"] | None = None
    n_computing: int = 0  # how many of ``pending`` the compute in flight took
    capturing: bool = False
    charging: bool = False
    refitting: bool = False
    refit_held: RefitReady | None = None  # a refit that came back while a compute was in flight
    catch_up: RefitReady | None = None  # a refit to bring up to the map in a worker (CatchUp)
    background_s: float = 0.0  # background refit seconds adopted since the last step
    ahead: Computed | None = None  # ... and what that thinking decided
    ahead_usable: bool = False  # the last leg arrived where the ahead thinking assumed
    target: Target | None = None  # the leg in flight
    at_m: tuple[float, float] | None = None
    leg_alt_m: float = 0.0
    last_frame_m: tuple[float, float] | None = None
    steps: int = 0
    frames: int = 0  # frames the camera handed over
    frames_failed: int = 0  # captures in a row the camera gave no frame for (a frame resets it)
    distance_m: float = 0.0
    hover_s: tuple[float, ...] = ()  # the vehicle seconds each recorded step hovered
    leg_priced_s: float = 0.0  # what the leg in flight was priced at (its corners and its climb)
    leg_over_s: tuple[float, ...] = ()  # how much longer than priced each arrived leg took (>= 0)
    partition: Partition | None = None
    reason: StopReason | None = None

    @classmethod
    def initial(cls, map_state: MapState, settings: StepSettings) -> MissionState:
        return cls(map=map_state, area_planned=settings.area, leg_alt_m=settings.takeoff_alt_m)


def advance(
    state: MissionState, event: Event, now_s: float, settings: StepSettings
) -> tuple[MissionState, list[Command]]:
    """The mission after ``event`` (at vehicle time ``now_s``), and the commands it gives."""
    commands: list[Command] = []
    if state.phase == "done":
        return state, commands
    match event:
        case Started(here_m=here, budget_t0_s=t0_s):
            state = replace(state, phase="capture", t0_s=t0_s, draft=Draft(now_s, here_m=here))
        case FrameTaken():
            state = _frame_taken(state, event, settings)
        case Computed():
            state, commands = _computed(state, event, now_s, settings)
        case RefitReady():
            state = replace(state, refitting=False)
            state = replace(state, refit_held=event) if state.computing else _adopt(state, event)
        case Charged():
            state, commands = _charged(state, event, now_s, settings)
        case LegDone():
            if state.phase == "ending":  # a leg that ended as the mission was abandoned
                state = replace(state, distance_m=state.distance_m + event.distance_m)
            else:
                state, commands = _leg_done(state, event, now_s, settings)
        case Passing(vehicle=s, lost_s=lost_s):
            if state.phase == "fly":
                state, commands = _passing(state, s, lost_s, now_s, settings)
        case Ended(reason=reason):
            state = replace(state, phase="ending", reason=state.reason or reason, target=None)
    state, more = _progress(state, now_s, settings)
    return state, commands + more


# -- events ---------------------------------------------------------------------------------------


def _frame_taken(state: MissionState, event: FrameTaken, settings: StepSettings) -> MissionState:
    state = replace(state, capturing=False)
    if event.frame is not None:
        fp = event.frame.footprint
        frame = PendingFrame(
            frame=event.frame,
            here_m=event.here_m,
            cells_per_side=settings.samples_per_side(fp),
            noise_scale=settings.noise_scale(fp),
            finds_weed=fp.finds_weed(settings.detect_alt_m),
            in_passing=event.in_passing,
        )
        state = replace(state, pending=(*state.pending, frame), frames=state.frames + 1, last_frame_m=fp.center_m)
    if not event.in_passing:
        state = replace(state, frames_failed=0 if event.frame is not None else state.frames_failed + 1)
    if not event.in_passing and state.phase == "capture":
        note = state.draft.note
        if event.frame is None and event.why:  # the gap in the map, and why: in the step's log line
            note = f"{note}; frame skipped: {event.why}" if note else f"frame skipped: {event.why}"
        draft = replace(state.draft, here_m=event.here_m, skipped=event.frame is None, note=note)
        state = replace(state, phase="decide", draft=draft)
    return state


def _passing(
    state: MissionState, s: VehicleState, lost_s: float | None, now_s: float, settings: StepSettings
) -> tuple[MissionState, list[Command]]:
    """Someone else flies: the failsafe policy's decision, or a frame whenever the vehicle has
    moved a footprint since the last one."""
    why = while_passing(settings.policy, s, lost_s, settings.left_s(state.t0_s, now_s))
    if why is not None:
        reason, message = why
        announce = [Announce("link given up", message)] if reason is StopReason.LINK_LOST else []
        return replace(state, phase="ending", reason=reason, target=None), [*announce, Abandon(reason, message)]
    if state.capturing or not s.in_air or not s.link_ok:
        return state, []
    last = state.last_frame_m
    if last is not None and math.dist(last, s.xy_m) < settings.footprint_m:
        return state, []
    return replace(state, capturing=True), [Capture(in_passing=True)]


def _adopt(state: MissionState, refit: RefitReady) -> MissionState:
    """The map after a background refit: taken as it is when it holds every observation of the
    map (nothing to compute), else sent to a worker to catch up (``CatchUp``) and taken when
    that comes back; either way its seconds are background compute."""
    state = replace(state, background_s=state.background_s + refit.seconds)
    if refit.state.gp.n == state.map.gp.n:
        return replace(state, map=adopt_refit(refit.state, state.map))
    return replace(state, catch_up=refit, refitting=True)


def _computed(
    state: MissionState, event: Computed, now_s: float, settings: StepSettings
) -> tuple[MissionState, list[Command]]:
    pending = state.pending[state.n_computing :]
    state = replace(state, map=event.state, pending=pending, computing=None, n_computing=0)
    if state.refit_held is not None:
        state = replace(_adopt(state, state.refit_held), refit_held=None)
    commands: list[Command] = []
    draft = state.draft
    for folded in event.folded:
        if folded.in_passing:
            state, record = _passing_record(state, folded, now_s, settings)
            commands.append(record)
        else:
            draft = replace(draft, frame=folded)
    if event.kind == "plan" or any(not f.in_passing for f in event.folded):
        draft = replace(draft, gp_s=draft.gp_s + event.gp_s)
    if event.kind == "ahead":
        state = replace(state, ahead=event)
    elif event.kind == "plan" and state.phase == "decide":
        t = event.thought
        think_s = 0.0 if t is None else t.refit_s + t.representation_s + t.planning_s
        background = state.background_s if settings.charge_background else 0.0
        draft = replace(
            draft,
            thought=t,
            target=event.target,
            end_reason=event.end_reason,
            charge_s=draft.gp_s + think_s + background,
            background_s=state.background_s,
        )
        state = replace(state, phase="charge", partition=t.partition if t is not None else state.partition)
    return replace(state, draft=draft), commands


def _charged(
    state: MissionState, event: Charged, now_s: float, settings: StepSettings
) -> tuple[MissionState, list[Command]]:
    draft = replace(state.draft, here_m=state.draft.here_m or event.here_m)
    state = replace(state, charging=False, draft=draft)
    if state.phase == "ending":  # the mission ended while this step was charged: no leg, its reason kept
        return state, []
    target = draft.target
    commands: list[Command] = []
    leg_s = 0.0
    if target is None:
        reason: StopReason | None = draft.end_reason or StopReason.MAP_COMPLETE
    else:
        leg_s = _corners_s(settings.legs_m(state.at_m or event.here_m, target.xy_m), settings)
        reason = _stop_reason(state, event, now_s, target, leg_s, settings)
        if reason is StopReason.BATTERY_RESERVE:
            commands.append(
                Announce(
                    "battery reserve",
                    f"battery at {event.battery_pct:.0f} %, reserve "
                    f"{settings.policy.battery_reserve_pct:g} %: returning to launch",
                )
            )
    state, record = _step_record(state, now_s, settings, None if reason else target)
    commands.append(record)
    if reason is not None:
        return replace(state, phase="ending", reason=reason), commands
    assert target is not None
    alt_m = target.alt_m if target.alt_m is not None else state.leg_alt_m
    commands.append(Goto(target, alt_m))
    priced_s = leg_s + abs(alt_m - state.leg_alt_m) / settings.climb_m_s
    state = replace(
        state,
        phase="fly",
        target=target,
        leg_priced_s=priced_s,
        ahead=None,
        ahead_usable=False,
    )
    return state, commands


def _leg_done(
    state: MissionState, event: LegDone, now_s: float, settings: StepSettings
) -> tuple[MissionState, list[Command]]:
    target = state.target
    assert target is not None, "a leg ended that was never flown"
    state = replace(state, distance_m=state.distance_m + event.distance_m, target=None)
    if event.arrived:  # the autopilot's own way of flying a leg (its approach, its settling)
        over_s = max(0.0, event.travel_s - state.leg_priced_s)
        state = replace(state, leg_over_s=(*state.leg_over_s, over_s))
    if event.blocked is not None:
        area = exclude_around(state.area_planned, target.xy_m, settings.footprint_m)
        if area is None:
            return replace(state, phase="ending", reason=StopReason.NO_ADMISSIBLE_WAYPOINT), []
        state = replace(state, area_planned=area)
    if event.moved:
        at = target.xy_m if event.arrived else None
        alt = target.alt_m if target.alt_m is not None else state.leg_alt_m
        state = replace(state, at_m=at, leg_alt_m=alt)
    draft = Draft(
        now_s, travel_s=event.travel_s, note=event.note, here_m=None if event.moved else event.here_m, via_m=event.via_m
    )
    # The thinking ahead is usable once the leg arrived where it assumed, if it was begun.
    begun = state.ahead is not None or state.computing == "ahead"
    usable = event.arrived and settings.schedule == "overlapped" and begun
    state = replace(state, draft=draft, ahead_usable=usable, ahead=state.ahead if usable else None)
    return replace(state, phase="capture" if event.moved else "decide"), []


# -- what comes next -----------------------------------------------------------------------------


def _progress(state: MissionState, now_s: float, settings: StepSettings) -> tuple[MissionState, list[Command]]:
    """The commands the state calls for now that nothing in flight blocks them."""
    commands: list[Command] = []
    phase = state.phase
    if phase == "capture" and not state.capturing:
        state = replace(state, capturing=True)
        commands.append(Capture())
    elif phase == "decide" and not state.computing:
        if state.ahead_usable and state.pending:
            state, cmd = _compute(state, "fold", settings)
            commands.append(cmd)
        elif state.ahead_usable and state.ahead is not None:
            state = _take_ahead(state, state.ahead)
        elif not state.ahead_usable:
            state, cmd = _compute(state, "plan", settings)
            commands.append(cmd)
        # else: the ahead thinking has not come back yet (a fold ran first)
    elif phase == "fly" and not state.computing:
        if settings.schedule == "overlapped" and state.ahead is None:  # think about the leg's end
            state, cmd = _compute(state, "ahead", settings)
            commands.append(cmd)
        elif state.pending:
            state, cmd = _compute(state, "fold", settings)
            commands.append(cmd)
    elif phase == "ending" and not state.computing and not state.capturing and not state.charging:
        if state.pending:
            state, cmd = _compute(state, "fold", settings)
            commands.append(cmd)
        else:
            draft = state.draft
            if draft.frame is not None and not draft.recorded:  # the step the ending cut short
                state = replace(state, draft=replace(draft, here_m=draft.here_m or draft.frame.here_m))
                state, record = _step_record(state, now_s, settings, None)
                commands.append(record)
            state = replace(state, phase="done")
            commands.append(Stop(state.reason or StopReason.ERROR))
    if state.phase == "charge" and not state.charging:
        state = replace(state, charging=True)
        commands.append(ChargeCompute(state.draft.charge_s))
    if state.catch_up is not None and state.phase not in ("ending", "done"):
        commands.append(CatchUp(state.catch_up.state, state.map))
        state = replace(state, catch_up=None)
    if (
        settings.background_refit
        and not state.refitting
        and state.refit_held is None
        and state.phase not in ("ending", "done")
        and _refit_due(state, settings)
    ):
        state = replace(state, refitting=True)
        commands.append(Refit(state.map))
    return state, commands


def _refit_due(state: MissionState, settings: StepSettings) -> bool:
    """Whether the hyperparameters are to be refitted on the map as it is now (the one place
    the schedule is asked)."""
    return settings.refit.due(state.map)


def _compute(
    state: MissionState, kind: Literal["fold", "plan", "ahead"], settings: StepSettings
) -> tuple[MissionState, Compute]:
    """The compute the state calls for. Refitting on the loop, frames still pending are folded
    first (a ``fold``), so that whether a refit is due is judged on the map that holds them."""
    if kind != "fold" and state.pending and not settings.background_refit:
        kind = "fold"
    if kind == "fold":
        cmd = Compute("fold", state.map, state.pending, state.area_planned)
    elif kind == "plan":
        here = state.at_m or state.draft.here_m
        assert here is not None
        cmd = Compute(
            "plan",
            state.map,
            state.pending,
            state.area_planned,
            here_m=here,
            alt_m=state.leg_alt_m,
            refit=not settings.background_refit and _refit_due(state, settings),
            left_s=settings.left_s(state.t0_s, state.draft.t0_s),
        )
    else:
        target = state.target
        assert target is not None
        alt = target.alt_m if target.alt_m is not None else state.leg_alt_m
        cmd = Compute(
            "ahead",
            state.map,
            state.pending,
            state.area_planned,
            here_m=target.xy_m,
            alt_m=alt,
            pending=settings.footprint_at(target.xy_m, alt),
            refit=not settings.background_refit and _refit_due(state, settings),
            left_s=settings.left_s(state.t0_s, state.draft.t0_s),
        )
    return replace(state, computing=kind, n_computing=len(state.pending)), cmd


def _take_ahead(state: MissionState, ahead: Computed) -> MissionState:
    """The overlapped step after an arrived leg: the decision made while flying, and the charge of
    what it outlasted the flight besides folding the new frame."""
    t = ahead.thought
    think_s = ahead.gp_s + (0.0 if t is None else t.refit_s + t.representation_s + t.planning_s)
    draft = replace(
        state.draft,
        thought=t,
        target=ahead.target,
        end_reason=ahead.end_reason,
        charge_s=state.draft.gp_s + max(0.0, think_s - state.draft.travel_s),
        background_s=state.background_s,
    )
    partition = t.partition if t is not None else state.partition
    return replace(state, draft=draft, phase="charge", ahead=None, partition=partition)


def _corners_s(legs_m: list[float], settings: StepSettings) -> float:
    """The vehicle seconds legs of ``legs_m``, each from rest to rest, take at the mission's
    speed with the autopilot's acceleration and jerk limits (they shape a leg as the return)."""
    p = settings.return_profile
    return sum(travel_time_s(d, settings.speed_m_s, p.accel_m_s2, p.jerk_m_s3) for d in legs_m)


def _stop_reason(
    state: MissionState, event: Charged, now_s: float, target: Target, leg_s: float, settings: StepSettings
) -> StopReason | None:
    """Why the mission must end before flying to ``target`` (a leg priced ``leg_s``), or None to
    fly on (the policy's ``before_leg``, with what flying there and back would take)."""
    # Flying there must still leave the time to think there once more (the longest hover of the
    # last refit_every steps: a refit may come next), return to the start and land. The leg is
    # priced as the longest overrun of the last refit_every legs says the autopilot flies one.
    # Around no-fly zones each corner is a leg of its own (a stop), and the return flies them
    # before the autopilot's straight RTL from the last.
    leg_s += max(state.leg_over_s[-settings.refit.every :], default=0.0)
    home = settings.legs_m(target.xy_m, settings.area.start_m)
    home_s = _corners_s(home[:-1], settings)
    home_s += settings.return_profile.time_s(
        home[-1], settings.top_alt_m, speed_m_s=settings.speed_m_s, climb_m_s=settings.climb_m_s
    )
    hover_s = max(state.hover_s[-settings.refit.every :], default=0.0)
    return before_leg(
        settings.policy,
        left_s=settings.left_s(state.t0_s, now_s),
        frames_failed=state.frames_failed,
        max_failed_frames=settings.max_failed_frames,
        needed_s=leg_s + hover_s + home_s,
        battery_pct=event.battery_pct,
        mean_variance_below=settings.mean_variance_below,
        mean_variance=lambda: _mean_variance(state.map, settings),
    )


# -- records --------------------------------------------------------------------------------------


def _mean_variance(map_state: MapState, settings: StepSettings) -> float:
    return mean_variance(map_state.var_map(settings.area), settings.area.field_mask)


def _metrics(
    state: MissionState,
    now_s: float,
    settings: StepSettings,
    here_m: tuple[float, float],
    frame: FoldedFrame | None,
    *,
    gp_s: float = 0.0,
    refit_s: float = 0.0,
    thought: Thought | None = None,
    charged_s: float = 0.0,
    travel_s: float = 0.0,
) -> StepMetrics:
    return StepMetrics(
        step=state.steps,
        time_s=now_s,
        budget_used_s=now_s - state.t0_s,
        n_observations=state.map.gp.n,
        x_m=here_m[0],
        y_m=here_m[1],
        distance_m=state.distance_m,
        weed_coverage_pct=None,
        map_coverage_pct=None,
        rmse=None,
        mean_variance=_mean_variance(state.map, settings),
        gp_s=gp_s + refit_s,
        representation_s=thought.representation_s if thought else 0.0,
        planning_s=thought.planning_s if thought else 0.0,
        charged_compute_s=charged_s,
        travel_s=travel_s,
        alt_m=frame.footprint.alt_m if frame is not None else None,
        refit_s=refit_s,
    )


def _passing_record(
    state: MissionState, folded: FoldedFrame, now_s: float, settings: StepSettings
) -> tuple[MissionState, Record]:
    metrics = _metrics(state, now_s, settings, folded.here_m, folded)
    record = Record(
        metrics=metrics,
        state=state.map,
        footprint=folded.footprint,
        observations=(folded.xy_m, folded.weed_fraction),
        cells=folded.cells,
        note=IN_PASSING_NOTE,
        frame_skipped=False,
        thought=None,
        next_waypoint_m=None,
    )
    return replace(state, steps=state.steps + 1), record


def _step_record(
    state: MissionState, now_s: float, settings: StepSettings, next_target: Target | None
) -> tuple[MissionState, Record]:
    draft = state.draft
    t = draft.thought
    refit_s = draft.background_s + (t.refit_s if t is not None else 0.0)
    here = draft.here_m
    assert here is not None
    hovered_s = now_s - draft.t0_s
    metrics = _metrics(
        state,
        now_s,
        settings,
        here,
        draft.frame,
        gp_s=draft.gp_s,
        refit_s=refit_s,
        thought=t,
        charged_s=hovered_s,
        travel_s=draft.travel_s,
    )
    f = draft.frame
    record = Record(
        metrics=metrics,
        state=state.map,
        footprint=f.footprint if f is not None else None,
        observations=(f.xy_m, f.weed_fraction) if f is not None else None,
        cells=f.cells if f is not None else None,
        note=draft.note,
        frame_skipped=f is None,
        thought=t,
        next_waypoint_m=next_target.xy_m if next_target is not None else None,
        via_m=draft.via_m,
    )
    background_s = state.background_s - draft.background_s  # refits adopted since: the next step's
    state = replace(
        state,
        draft=replace(draft, recorded=True),
        steps=state.steps + 1,
        hover_s=(*state.hover_s, hovered_s),
        background_s=background_s,
    )
    return state, record
