"""What both MAVLink backends do the same way: wait on telemetry with a deadline and a link
watchdog, and refuse a waypoint outside their fence before anything is sent."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable

from agent.autopilot.base import AutopilotError, LinkLostError, OutsideGeofenceError
from agent.geo import Geofence, GeofenceError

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


def check_waypoint(fence: Geofence | None, x_m: float, y_m: float, alt_m: float) -> None:
    """``OutsideGeofenceError`` (nothing sent) if the waypoint is outside ``fence``."""
    if fence is None:
        return
    try:
        fence.check(x_m, y_m, alt_m)
    except GeofenceError as exc:
        raise OutsideGeofenceError(f"waypoint not sent: {exc}") from exc
