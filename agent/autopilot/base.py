"""The ``Autopilot`` protocol: what the mission loop needs from any vehicle backend.

Positions are in the field frame (metres, x east, y north, from the field origin); backends that
speak WGS84 convert at their edge. ``time_s`` is the backend's mission clock: simulated time in
the simulator, the autopilot's boot time over MAVLink.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol


class AutopilotError(RuntimeError):
    """A command the vehicle refused or could not complete; the message says why."""


@dataclass(frozen=True)
class VehicleState:
    """A telemetry snapshot in the field frame."""

    x_m: float
    y_m: float
    alt_m: float
    time_s: float
    armed: bool
    in_air: bool
    battery_remaining_pct: float | None = None

    @property
    def xy_m(self) -> tuple[float, float]:
        return (self.x_m, self.y_m)


class Autopilot(Protocol):
    """A vehicle the agent can command. Every method raises ``AutopilotError`` on refusal."""

    async def connect(self) -> None:
        """Open the link and wait until the vehicle is ready to accept commands."""
        ...

    async def takeoff(self, alt_m: float) -> None:
        """Arm and climb to ``alt_m`` above home; returns once at altitude."""
        ...

    async def goto(self, x_m: float, y_m: float, alt_m: float) -> None:
        """Fly to a point; returns on arrival."""
        ...

    async def state(self) -> VehicleState:
        """The latest telemetry."""
        ...

    async def time_s(self) -> float:
        """The mission clock."""
        ...

    async def charge_compute(self, compute_s: float) -> None:
        """Account for ``compute_s`` seconds the vehicle hovered while the agent computed.

        Simulated backends advance their clock by that much; real-time backends return at once,
        since the time has already passed on the vehicle's clock.
        """
        ...

    async def return_to_launch(self) -> None:
        """Fly back to the launch point and land; returns once landed."""
        ...

    async def close(self) -> None:
        """Release the link. Safe to call more than once."""
        ...
