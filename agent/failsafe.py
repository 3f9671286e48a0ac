"""The agent's manners as a companion computer: ``Commander`` is everything the mission says to the
vehicle, with the geofence every waypoint passes and the policy for a lost link, a pilot taking
over and a low battery; every event is journaled beside the mission's steps.

These apply whatever the backend (the in-process simulator, pymavlink, MAVSDK); the commander
acts and journals, the mission machine (``agent.mission.step``) decides when the policy ends a
mission:

- every waypoint is checked against ``Geofence`` in one place, just before it is sent; a blocked
  waypoint is never sent, and the planner stops proposing the ground around it
  (``exclude_around``);
- no heartbeat: nothing is commanded until the link is back; after ``link_lost_give_up_s`` the
  mission ends and the autopilot's own failsafe governs the vehicle;
- the pilot leaves the agent's mode: nothing is commanded; ``resume`` waits for the mode to come
  back, ``end`` ends the mission without commanding anything;
- the battery at or below ``battery_reserve_pct``: return to launch;
- a sustained stream of implausible telemetry: nothing is commanded (hold) for up to
  ``implausible_hold_s``; believable again, the mission resumes, else it ends and returns;
- the end of a mission commands the return only while the agent has the link and the vehicle; a
  refused return is journaled and sent again while the agent has the vehicle, and the agent
  watches until the vehicle lands or a pilot takes it;
- over MAVLink, before take-off: the autopilot's own failsafes for a dead agent are journaled
  (and required with ``failsafe.require_autopilot_failsafes``), and a vehicle already in the air
  is taken over only to continue the run it was flying.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import ConvexHull

from agent.area import MissionArea
from agent.autopilot.base import (
    Autopilot,
    AutopilotError,
    LinkLostError,
    PilotOverrideError,
    TelemetryImplausibleError,
    VehicleState,
)
from agent.autopilot.failsafe_params import FailsafeFinding
from agent.config import MissionConfig
from agent.geo import Geofence
from agent.journal import Journal
from agent.mission.policy import FailsafePolicy
from agent.stop_reason import StopReason
from agent.tasks import task_scope

log = logging.getLogger(__name__)

COMMAND_TIMEOUT_S = 120.0  # wall clock, for a reply from the backend (and over a leg's own limit)
TAKEOFF_TIMEOUT_S = 300.0  # the backends' own, shorter timeouts speak first, with their reasons
LEG_SLACK = 2.0  # a leg may take this many times its straight-line time at cruise speed ...
LEG_MARGIN_S = 20.0  # ... plus this (vehicle seconds: acceleration, a slow arrival), before the waypoint is re-sent
COMMAND_RETURN_GRACE_S = 5.0  # a second signal still lets the return command through, this long
STILL_CLOCK_S = 10.0  # wall clock: a landing watched this long with the vehicle's clock standing still ends
# Modes in which the autopilot brings the vehicle home by itself (ArduPilot, PX4).
RETURN_MODES = frozenset({"RTL", "SMART_RTL", "LAND", "AUTO_RTL", "AUTO_LAND"})


Passing = Callable[[VehicleState, float | None], Awaitable[None]]
"""What sees the vehicle while someone else flies it: its state, and the seconds without a link."""


class MissionOver(Exception):
    """A failsafe ended the mission; ``reason`` becomes the mission's stop reason."""

    def __init__(self, reason: StopReason, message: str) -> None:
        super().__init__(f"{reason}: {message}")
        self.reason = reason
        self.message = message


@dataclass(frozen=True)
class MissionEvent:
    """Something a failsafe did, at mission time ``time_s`` (the vehicle clock)."""

    time_s: float
    kind: str
    message: str
    data: dict[str, Any] = field(default_factory=dict)


def field_outline_m(area: MissionArea) -> tuple[tuple[float, float], ...]:
    """The convex hull of the field's grid cells (their corners), field metres, counter-clockwise."""
    grid = area.grid
    centres = grid.centers_m()[area.field_mask.ravel()]
    h = grid.cell_m / 2.0
    corners = np.concatenate([centres + np.array([dx, dy]) for dx in (-h, h) for dy in (-h, h)])
    hull = ConvexHull(corners)
    return tuple((float(x), float(y)) for x, y in corners[hull.vertices])


def mission_fence(mission: MissionConfig, area: MissionArea) -> Geofence:
    """The mission's geofence: ``failsafe.fence_polygon_m`` (or the area's boundary, or the
    field's outline) plus the margin, less the area's no-fly zones, and the altitude limits."""
    f = mission.failsafe
    outline, exclusions = area.geometry.rings_m() if area.geometry is not None else (None, ())
    if f.fence_polygon_m:
        polygon = tuple((float(x), float(y)) for x, y in f.fence_polygon_m)
    else:
        polygon = outline if outline is not None else field_outline_m(area)
    return Geofence(
        polygon, margin_m=f.geofence_margin_m, min_alt_m=f.min_alt_m, max_alt_m=f.max_alt_m, exclusions_xy_m=exclusions
    )


@dataclass(frozen=True)
class Leg:
    """One commanded waypoint: the vehicle seconds it took, the straight-line distance between
    where it started and ended, whether the vehicle moved and arrived, and why not."""

    travel_s: float
    distance_m: float
    moved: bool
    arrived: bool
    note: str | None = None
    blocked: str | None = None  # the geofence's reason, when the waypoint was not sent
    via_m: tuple[tuple[float, float], ...] = ()  # the corners flown around no-fly zones on the way


class Commander:
    """What the mission says to the vehicle, and when it keeps quiet."""

    def __init__(
        self,
        autopilot: Autopilot,
        *,
        fence: Geofence,
        policy: FailsafePolicy,
        alt_m: float,
        speed_m_s: float,
        climb_m_s: float = 1.0,
        journal: Journal | None = None,
        on_event: Callable[[MissionEvent], None] | None = None,
    ) -> None:
        self.autopilot = autopilot
        self.fence = fence
        self.policy = policy
        self.alt_m = alt_m  # the take-off altitude
        self.speed_m_s = speed_m_s
        self.climb_m_s = climb_m_s
        self._free: Any = None  # the free space legs are routed through, built at the first detour
        self.home_m: tuple[float, float] | None = None  # where the vehicle took off (None: airborne at start)
        self.journal = journal
        self.on_event = on_event
        self.events: list[MissionEvent] = []

    async def vehicle(self) -> VehicleState:
        async with asyncio.timeout(COMMAND_TIMEOUT_S):
            return await self.autopilot.state()

    async def position(self) -> tuple[float, float]:
        s = await self.vehicle()
        return (s.x_m, s.y_m)

    async def now_s(self) -> float:
        async with asyncio.timeout(COMMAND_TIMEOUT_S):
            return await self.autopilot.time_s()

    async def event(self, kind: str, message: str, **data: Any) -> None:
        """Record what a failsafe did: the journal, ``events``, the log and ``on_event``."""
        event = MissionEvent(await self.now_s(), kind, message, dict(data))
        self.events.append(event)
        log.info("%s: %s", kind, message)
        if self.journal is not None:
            self.journal.append({"kind": "event", "event": kind, "time_s": event.time_s, "message": message, **data})
        if self.on_event is not None:
            self.on_event(event)

    async def connect(self) -> None:
        async with asyncio.timeout(TAKEOFF_TIMEOUT_S):
            await self.autopilot.connect()

    async def take_off(self) -> float:
        """Arm and climb to the mission altitude; returns the mission time of lift-off, where the
        budget starts (waiting for the autopilot's pre-arm checks is not flight time). A refusal
        raises: nothing has flown, and there is nothing to undo."""
        t_ground = await self.now_s()
        self.home_m = await self.position()

        async def watch() -> None:
            nonlocal t_ground
            while True:
                s = await self.autopilot.state()
                if s.alt_m > 0.1:
                    return
                t_ground = max(t_ground, s.time_s)
                await asyncio.sleep(self.policy.poll_s)

        async with task_scope() as tg:
            watcher = tg.create_task(watch())
            try:
                async with asyncio.timeout(TAKEOFF_TIMEOUT_S):
                    await self.autopilot.takeoff(self.alt_m)
            finally:
                watcher.cancel()
        return t_ground

    async def goto(
        self,
        target_m: tuple[float, float],
        *,
        alt_m: float,
        in_passing: Passing | None = None,
    ) -> Leg:
        """Command one waypoint (at ``alt_m`` above home: the mission machine's), the only place
        waypoints are sent from: the geofence check just before sending, then the flight, riding
        out a lost link or a pilot in charge until the agent may fly again. ``in_passing`` sees
        the vehicle meanwhile, with the seconds the link has been lost (None while it is up):
        whether to give up is the mission's decision, made by cancelling this call."""
        alt = float(alt_m)
        why = self.fence.violation(target_m[0], target_m[1], alt)
        if why is None:
            here = await self.vehicle()
            start = here.xy_m
            via, why = self._detour(start, target_m, alt)
        if why is None:
            t0 = await self.now_s()
            note = None
            climb_s = abs(alt - here.alt_m) / self.climb_m_s
            try:  # around the no-fly zones, each corner a waypoint of its own
                await self._fly_through(start, [*via, target_m], alt, climb_s)
            except (LinkLostError, PilotOverrideError) as exc:
                await self._ride_out(exc, in_passing)
                note = "resumed after link loss" if isinstance(exc, LinkLostError) else "resumed after pilot override"
            except TelemetryImplausibleError as exc:
                await self._hold_for_telemetry(exc)
                note = "resumed after implausible telemetry"
            except AutopilotError as exc:
                await self.event("autopilot error", str(exc))
                raise MissionOver(StopReason.AUTOPILOT_ERROR, str(exc)) from exc
            if why is None:
                end = await self.position()
                flown_m = sum(math.dist(a, b) for a, b in zip([start, *via], [*via, end]))
                return Leg(
                    await self.now_s() - t0, flown_m, moved=True, arrived=note is None, note=note, via_m=tuple(via)
                )
        await self.event("waypoint blocked", f"not sent: {why}", waypoint_m=list(target_m))
        return Leg(0.0, 0.0, moved=False, arrived=False, note="waypoint blocked", blocked=why)

    def _detour(
        self, start_m: tuple[float, float], target_m: tuple[float, float], alt_m: float
    ) -> tuple[list[tuple[float, float]], str | None]:
        """The corners of the shortest way from ``start_m`` to ``target_m`` inside the fence and
        around its no-fly zones (none when the straight leg is inside), or why there is none."""
        crossing = self.fence.segment_violation(start_m, target_m, alt_m)
        if crossing is None:
            return [], None
        from agent.planning.detour import FreeSpace, NoPathError

        if self._free is None:
            self._free = FreeSpace(self.fence.flyable_region())
        try:
            path = self._free.path(start_m, target_m)
        except NoPathError as exc:
            return [], f"{crossing}, and no way around it: {exc}"
        return [(float(x), float(y)) for x, y in path[1:-1]], None

    async def _fly_through(
        self, start_m: tuple[float, float], points: list[tuple[float, float]], alt_m: float, climb_s: float = 0.0
    ) -> None:
        """Each of ``points`` in turn at ``alt_m``, each leg bounded by its own length (and, the
        first, by ``climb_s``)."""
        here = start_m
        for point in points:
            await self._fly_to(
                point, alt_m, LEG_SLACK * (math.dist(here, point) / self.speed_m_s + climb_s) + LEG_MARGIN_S
            )
            here, climb_s = point, 0.0

    async def _fly_to(self, target_m: tuple[float, float], alt_m: float, leg_limit_s: float) -> None:
        """The backend's goto, the leg's one bound given here: not there after ``leg_limit_s``
        vehicle seconds (a target the autopilot dropped), the waypoint is sent once more, then
        it is an ``AutopilotError``; the backend's goto itself gives up (a ``WaitTimeoutError``)
        after ``COMMAND_TIMEOUT_S`` more wall-clock seconds, for a vehicle clock that stands
        still. The backend's own errors pass through."""
        wall_limit_s = COMMAND_TIMEOUT_S + leg_limit_s
        implausible = False
        for attempt in range(2):
            t0 = await self.now_s()
            async with task_scope() as tg:
                flying = tg.create_task(self.autopilot.goto(target_m[0], target_m[1], alt_m, limit_s=wall_limit_s))
                try:
                    while not flying.done():
                        await asyncio.wait({flying}, timeout=self.policy.poll_s)
                        if flying.done():
                            break
                        if not (await self.vehicle()).telemetry_ok:  # whatever the backend's waits do
                            implausible = True
                            break
                        if await self.now_s() - t0 > leg_limit_s:
                            break
                finally:
                    arrived = flying.done()
                    if not arrived:
                        flying.cancel()
            if arrived:
                return
            if implausible:
                raise TelemetryImplausibleError(f"goto ({target_m[0]:.1f}, {target_m[1]:.1f}): telemetry implausible")
            if attempt == 0:
                await self.event(
                    "waypoint re-sent",
                    f"not at ({target_m[0]:.1f}, {target_m[1]:.1f}) after {leg_limit_s:.0f} s: sent again",
                    waypoint_m=list(target_m),
                )
        raise AutopilotError(
            f"the vehicle did not reach ({target_m[0]:.1f}, {target_m[1]:.1f}) m within "
            f"{leg_limit_s:.0f} s of vehicle time, twice"
        )

    async def _ride_out(self, cause: AutopilotError, in_passing: Passing | None) -> None:
        """Command nothing until the agent may fly again: the link is back and the vehicle is in
        the agent's mode; journal what happens meanwhile and show the vehicle to ``in_passing``."""
        loop = asyncio.get_running_loop()
        lost_since: float | None = None
        overridden = False
        if isinstance(cause, LinkLostError):
            lost_since = loop.time()
            await self.event("link lost", f"{cause}; no waypoint is sent until it is back")
        else:
            overridden = True
            await self._override(str(cause), (await self.vehicle()).mode)
        while True:
            s = await self.vehicle()
            if not s.link_ok:
                if lost_since is None:
                    lost_since = loop.time()
                    await self.event(
                        "link lost", "no heartbeat from the autopilot; no waypoint is sent until it is back"
                    )
            else:
                if lost_since is not None:
                    await self.event("link back", f"heartbeat back after {loop.time() - lost_since:.1f} s")
                    lost_since = None
                if s.in_control:
                    if overridden:
                        await self.event("control back", f"the vehicle is in {s.mode} again: the mission resumes")
                    return
                if not overridden:
                    overridden = True
                    await self._override(f"the vehicle left the agent's mode (now {s.mode})", s.mode)
            if in_passing is not None:
                await in_passing(s, None if lost_since is None else loop.time() - lost_since)
            await asyncio.sleep(self.policy.poll_s)

    async def _hold_for_telemetry(self, cause: TelemetryImplausibleError) -> None:
        """Command nothing while the telemetry cannot be believed; ``MissionOver`` (the mission
        ends and returns) if it has not cleared after ``implausible_hold_s``."""
        loop = asyncio.get_running_loop()
        since = loop.time()
        hold_s = self.policy.implausible_hold_s
        await self.event("telemetry implausible", f"{cause}: holding (nothing is commanded) for up to {hold_s:g} s")
        while not self.policy.telemetry_given_up(loop.time() - since):
            if (await self.vehicle()).telemetry_ok:
                await self.event("telemetry plausible", f"believable again after {loop.time() - since:.1f} s")
                return
            await asyncio.sleep(self.policy.poll_s)
        message = f"telemetry still implausible after {hold_s:g} s of hold: returning to launch"
        await self.event("telemetry given up", message)
        raise MissionOver(StopReason.TELEMETRY_IMPLAUSIBLE, message)

    async def autopilot_failsafes(self, findings: list[FailsafeFinding], *, require: bool) -> None:
        """Journal the autopilot's own failsafes for a dead agent that are off; with ``require``,
        refuse (``AutopilotError``, before anything flies)."""
        off = [f for f in findings if not f.ok]
        if not off:
            return
        names = ", ".join(f.name for f in off)
        if require:
            raise AutopilotError(
                f"the autopilot's own failsafes for a dead agent are off ({names}): not taking off "
                "(failsafe.require_autopilot_failsafes); set them on the autopilot (README: Ending and failsafes)"
            )
        await self.event(
            "autopilot failsafe off",
            f"{names}: if the agent dies in flight the vehicle does not come home by itself "
            f"({'; '.join(f.describe() for f in off)})",
            failsafes={f.name: f.ok for f in findings},
        )

    async def refuse_airborne(self, *, resuming: bool) -> None:
        """``AutopilotError`` when the vehicle is already flying and this is not a continuation
        of the run that flew it (nothing is commanded either way)."""
        s = await self.vehicle()
        if not (s.armed and s.in_air):
            return
        if resuming:
            await self.event(
                "taken over in the air",
                f"the vehicle is airborne ({s.mode} at {s.alt_m:.1f} m): continuing the run with the budget left",
            )
            return
        raise AutopilotError(
            f"the vehicle is already airborne ({s.mode}, armed, {s.alt_m:.1f} m): not taking it over; "
            "to continue the run it was flying, give --resume RUN_DIR (or --continue RUN_DIR)"
        )

    async def _override(self, why: str, mode: str | None) -> None:
        what = "resumes when it comes back" if self.policy.on_pilot_override == "resume" else "ends"
        await self.event("pilot override", f"{why}: nothing is commanded; the mission {what}", mode=mode)

    async def finish(self, reason: StopReason, *, timeout_s: float, skip: asyncio.Event | None = None) -> None:
        """Return to launch (or land), but only while the agent may command the vehicle, and wait
        (at most ``timeout_s``) until it has landed, a pilot has it or ``skip`` is set. A refused
        return is journaled and sent again while the agent has the vehicle; whatever the
        autopilot answers, the agent watches on. Never raises for the vehicle's sake: the
        mission's summary comes next."""
        try:
            async with asyncio.timeout(timeout_s):
                await self._finish(reason, skip)
        except TimeoutError:
            await self.event("return not confirmed", f"not landed after {timeout_s:.0f} s: the agent stops waiting")

    async def _finish(self, reason: StopReason, skip: asyncio.Event | None) -> None:
        async with task_scope() as tg:
            returning = tg.create_task(self._return(reason))
            if skip is None:
                return
            skipping = tg.create_task(skip.wait())
            await asyncio.wait({returning, skipping}, return_when=asyncio.FIRST_COMPLETED)
            if returning.done():
                skipping.cancel()
                return
            # A second signal: stop waiting once the return is commanded (the vehicle left the
            # agent's mode), or at once when it cannot be.
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(COMMAND_RETURN_GRACE_S):
                    while not returning.done() and (await self.vehicle()).in_control:
                        await asyncio.sleep(self.policy.poll_s)
            if not returning.done():
                returning.cancel()
                s = await self.vehicle()
                await self.event(
                    "return wait skipped",
                    f"a second signal: the vehicle is in {s.mode} at {s.alt_m:.1f} m; the autopilot flies the rest",
                )

    async def _return(self, reason: StopReason) -> None:
        s = await self.vehicle()
        if not s.link_ok:
            await self.event(
                "no return commanded",
                f"mission over ({reason}) without a link: the autopilot's own failsafe brings the vehicle home",
            )
            return
        if not s.in_control:
            await self.event(
                "no return commanded",
                f"mission over ({reason}) while the pilot has the vehicle ({s.mode}): nothing is commanded",
            )
            return
        await self._clear_of_zones()
        for attempt in range(self.policy.return_retries + 1):
            try:
                await self.autopilot.return_to_launch()
                return
            except (LinkLostError, PilotOverrideError) as exc:
                s = await self.vehicle()
                if s.mode not in RETURN_MODES:
                    await self.event("return interrupted", f"{exc}: nothing more is commanded")
                    return
                await self.event("return watched", f"{exc}; the vehicle is in {s.mode}: watching it land")
                break
            except AutopilotError as exc:  # refused (a DENIED COMMAND_ACK), or not confirmed in time
                await self.event("return refused", str(exc), attempt=attempt + 1)
                s = await self.vehicle()
                if not s.in_control or not s.link_ok:
                    break
                await asyncio.sleep(self.policy.return_retry_s)
        await self._watch_landing()

    async def _clear_of_zones(self) -> None:
        """Before the autopilot's straight return: fly around the no-fly zones to where home is in
        sight. Anything that stops it (a pilot, a lost link, an error) leaves the return to RTL."""
        if self.home_m is None or not self.fence.exclusions_xy_m:
            return
        s = await self.vehicle()  # around the zones at the altitude the vehicle flies at
        here = s.xy_m
        via, why = self._detour(here, self.home_m, s.alt_m)
        if why is not None or not via:
            return
        await self.event("return around no-fly zones", f"{len(via)} corner(s) before the return to launch")
        try:
            await self._fly_through(here, via, s.alt_m)
        except AutopilotError as exc:
            await self.event("return around no-fly zones", f"stopped ({exc}): the autopilot returns straight")

    async def _watch_landing(self) -> None:
        """After a refused or interrupted return: watch until the vehicle is on the ground, a
        pilot has it (any mode but the agent's and the autopilot's own return) or the link is
        given up; nothing is commanded. A vehicle whose clock stands still (a simulator that only
        moves when commanded) can never land by itself: the watch ends after ``STILL_CLOCK_S``."""
        loop = asyncio.get_running_loop()
        lost_since: float | None = None
        first = await self.vehicle()
        still_since = loop.time()
        while True:
            s = await self.vehicle()
            if s.time_s != first.time_s:
                still_since = math.inf
            elif s.link_ok and loop.time() - still_since > STILL_CLOCK_S:
                await self.event("return not confirmed", "the vehicle's clock stands still: nothing will land it")
                return
            if not s.link_ok:
                lost_since = loop.time() if lost_since is None else lost_since
                if loop.time() - lost_since > self.policy.link_lost_give_up_s:
                    await self.event(
                        "link given up", "the link is lost during the return: the autopilot's own failsafe governs"
                    )
                    return
            else:
                lost_since = None
                if not s.armed and not s.in_air:
                    await self.event("landed", f"the vehicle is on the ground and disarmed ({s.mode})")
                    return
                if not s.in_control and s.mode not in RETURN_MODES:
                    await self.event("no return commanded", f"the pilot has the vehicle ({s.mode})")
                    return
            await asyncio.sleep(self.policy.poll_s)
