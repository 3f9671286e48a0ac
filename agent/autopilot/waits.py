"""What both MAVLink backends do the same way: wait on telemetry with a deadline and a link
watchdog, and abandon a failed take-off. (The geofence is checked in one place, before a
waypoint reaches a backend: ``agent.failsafe.Commander.goto``.)"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Awaitable, Callable

from agent.autopilot.base import AutopilotError, LinkLostError, PilotOverrideError, VehicleState

log = logging.getLogger(__name__)

POLL_S = 0.25  # longest sleep between two looks at ``done`` when no telemetry wakes the wait


async def wait_until(
    done: Callable[[], bool],
    changed: asyncio.Event,
    *,
    timeout_s: float,
    what: str,
    link_ok: Callable[[], bool],
    heartbeat_timeout_s: float,
    describe: Callable[[], str],
    check: Callable[[], None] | None = None,
) -> None:
    """Wake on every ``changed`` (set by the telemetry readers) until ``done()``.

    ``check()`` may raise (the pilot took over, the vehicle disarmed). A heartbeat gap raises
    ``LinkLostError``; ``timeout_s`` raises ``WaitTimeoutError`` (an ``AutopilotError``) with
    ``describe()`` (the mode and arming state) in its message.
    """
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not done():
        if not link_ok():
            raise LinkLostError(f"{what}: no heartbeat from the autopilot for over {heartbeat_timeout_s:g} s")
        if check is not None:
            check()
        left = deadline - loop.time()
        if left <= 0:
            raise WaitTimeoutError(f"{what}: not done after {timeout_s:g} s ({describe()})")
        changed.clear()
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(min(left, POLL_S)):
                await changed.wait()


class WaitTimeoutError(AutopilotError):
    """A wait for the vehicle ran out of time (its message says what it waited for)."""


async def abandon_takeoff(
    why: AutopilotError,
    vehicle: VehicleState,
    *,
    alt_tolerance_m: float,
    land: Callable[[], Awaitable[None]],
    disarm: Callable[[], Awaitable[None]],
    status: Callable[[str], None],
) -> None:
    """A take-off that failed once armed: ``disarm`` on the ground, ``land`` in the air, but not
    when the pilot has the vehicle nor without a link; a failure to do either is logged beside
    the take-off's own error, which the caller raises."""
    if not vehicle.armed or isinstance(why, PilotOverrideError) or not vehicle.link_ok:
        return
    try:
        if vehicle.in_air and vehicle.alt_m > alt_tolerance_m:
            await land()
            status(f"take-off failed ({why}): landing")
        else:
            await disarm()
            status(f"take-off failed ({why}): disarmed on the ground")
    except AutopilotError as exc:
        log.error("take-off failed and the vehicle could not be made safe: %s", exc)
