"""The mission's stop and abandon decisions, in one place: the failsafe policy's numbers
(``FailsafePolicy``) and the rules that end a mission before a leg (``before_leg``) or while
someone else flies the vehicle (``while_passing``), each answering with a ``StopReason``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from agent.autopilot.base import VehicleState
from agent.stop_reason import StopReason


@dataclass(frozen=True)
class FailsafePolicy:
    """What the loop does when a failsafe acts. Times are wall-clock seconds."""

    link_lost_give_up_s: float = 30.0
    on_pilot_override: Literal["resume", "end"] = "resume"
    battery_reserve_pct: float = 15.0
    poll_s: float = 0.05  # how often a wait looks at the telemetry
    implausible_hold_s: float = 10.0  # implausible telemetry: hold this long for it to clear, then return
    return_retries: int = 3  # a refused return (or landing) command is sent again this often while in control
    return_retry_s: float = 2.0

    def __post_init__(self) -> None:
        if not self.link_lost_give_up_s > 0 or not self.poll_s > 0:
            raise ValueError(f"expected link_lost_give_up_s > 0 and poll_s > 0, got {self}")
        if self.on_pilot_override not in ("resume", "end"):
            raise ValueError(f"expected on_pilot_override 'resume' or 'end', got {self.on_pilot_override!r}")
        if not 0.0 <= self.battery_reserve_pct < 100.0:
            raise ValueError(f"expected battery_reserve_pct in [0, 100), got {self.battery_reserve_pct}")

    def at_battery_reserve(self, battery_pct: float | None) -> bool:
        """Whether the battery (None: not reported) is at or below the reserve."""
        return battery_pct is not None and battery_pct <= self.battery_reserve_pct

    def telemetry_given_up(self, held_s: float) -> bool:
        """Whether implausible telemetry held for ``held_s`` ends the mission."""
        return held_s > self.implausible_hold_s


def before_leg(
    policy: FailsafePolicy,
    *,
    left_s: float,
    frames_failed: int,
    max_failed_frames: int,
    needed_s: float,
    battery_pct: float | None,
    mean_variance_below: float | None,
    mean_variance: Callable[[], float],
) -> StopReason | None:
    """Why the mission must end before flying the next leg, or None to fly on: the budget spent,
    the camera failed, the leg and a return needing more than is ``left_s`` (``needed_s``), the
    battery at the reserve, or the map certain enough (``mean_variance`` asked only then)."""
    if left_s <= 0:
        return StopReason.BUDGET
    if frames_failed >= max_failed_frames:
        return StopReason.CAMERA_FAILED
    if needed_s > left_s:
        return StopReason.RETURN_RESERVE
    if policy.at_battery_reserve(battery_pct):
        return StopReason.BATTERY_RESERVE
    if mean_variance_below is not None and mean_variance() <= mean_variance_below:
        return StopReason.MAP_CERTAIN
    return None


def while_passing(
    policy: FailsafePolicy, vehicle: VehicleState, lost_s: float | None, left_s: float
) -> tuple[StopReason, str] | None:
    """Why the mission ends while someone else flies the vehicle (the seconds without a link
    ``lost_s``, None while it is up; ``left_s`` of the budget), with the message to journal, or
    None to ride it out."""
    if lost_s is not None:
        if lost_s > policy.link_lost_give_up_s:
            message = (
                f"no heartbeat for {lost_s:.0f} s: the agent gives up; the autopilot's own failsafe governs the vehicle"
            )
            return StopReason.LINK_LOST, message
        return None
    if vehicle.in_control:
        return None
    if policy.on_pilot_override == "end":
        return StopReason.PILOT_OVERRIDE, f"the pilot has the vehicle ({vehicle.mode})"
    if left_s <= 0:
        return StopReason.BUDGET, "the budget ran out while the pilot had the vehicle"
    pct = vehicle.battery_remaining_pct
    if policy.at_battery_reserve(pct):
        return StopReason.BATTERY_RESERVE, f"battery at {pct:.0f} % while the pilot had the vehicle"
    return None
