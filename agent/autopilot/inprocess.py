"""The in-process backend: the ``Autopilot`` protocol over a vehicle simulated in this process.

Time is simulated: ``goto`` returns as soon as the simulated vehicle has arrived, and the mission
clock is the vehicle's clock. ``hold`` lets the clock run while the agent thinks, which is how the
paper's ``serial`` accounting charges compute time to the battery.
"""

from __future__ import annotations

import asyncio
from typing import Protocol

from agent.autopilot.base import AutopilotError, ReturnProfile, VehicleState
from agent.autopilot.failsafe_params import FailsafeFinding
from agent.autopilot.fence_mission import not_applicable
from agent.geo import Geofence, GeoFrame


class SimulatedVehicle(Protocol):
    """What the in-process backend needs from a simulated vehicle (``sim.vehicle.KinematicVehicle``)."""

    x_m: float
    y_m: float
    alt_m: float
    time_s: float
    distance_m: float

    def fly_to(self, x_m: float, y_m: float, alt_m: float) -> float: ...

    def hold(self, dt_s: float) -> None: ...


class InProcessAutopilot:
    """Commands a ``SimulatedVehicle`` directly. Launch point is where the vehicle starts.

    It has no autopilot of its own: no return profile (the loop's model of the return), no
    failsafes, nothing kept out of its telemetry, no place on Earth."""

    return_profile: ReturnProfile | None = None
    failsafe_findings: list[FailsafeFinding] | None = None
    geo: GeoFrame | None = None

    def __init__(self, vehicle: SimulatedVehicle) -> None:
        self._vehicle = vehicle
        self._launch_xy_m = (vehicle.x_m, vehicle.y_m)
        self._armed = False
        self._connected = False

    async def connect(self) -> None:
        self._connected = True

    def _require_connected(self) -> None:
        if not self._connected:
            raise AutopilotError("not connected: call connect() first")

    async def takeoff(self, alt_m: float) -> None:
        self._require_connected()
        if alt_m <= 0:
            raise AutopilotError(f"takeoff altitude must be > 0 m, got {alt_m}")
        self._armed = True
        self._vehicle.fly_to(self._vehicle.x_m, self._vehicle.y_m, alt_m)
        await asyncio.sleep(0)

    async def goto(self, x_m: float, y_m: float, alt_m: float, *, limit_s: float) -> None:
        """Arrives at once, well within any ``limit_s``."""
        self._require_connected()
        if not self._armed:
            raise AutopilotError("goto refused: vehicle is not armed and airborne")
        self._vehicle.fly_to(x_m, y_m, alt_m)
        await asyncio.sleep(0)

    async def charge_compute(self, compute_s: float) -> None:
        """Hover for ``compute_s`` simulated seconds: the clock stands still while the agent computes."""
        if compute_s < 0:
            raise ValueError(f"expected compute_s >= 0, got {compute_s}")
        self._vehicle.hold(compute_s)
        await asyncio.sleep(0)

    async def state(self) -> VehicleState:
        v = self._vehicle
        return VehicleState(
            x_m=v.x_m,
            y_m=v.y_m,
            alt_m=v.alt_m,
            time_s=v.time_s,
            armed=self._armed,
            in_air=v.alt_m > 0.0,
        )

    async def time_s(self) -> float:
        return self._vehicle.time_s

    async def return_to_launch(self) -> None:
        self._require_connected()
        x, y = self._launch_xy_m
        self._vehicle.fly_to(x, y, self._vehicle.alt_m)
        self._vehicle.fly_to(x, y, 0.0)
        self._armed = False
        await asyncio.sleep(0)

    async def upload_fence(self, fence: Geofence) -> FailsafeFinding:
        """No autopilot of its own: the agent's geofence is the only one."""
        return not_applicable("the in-process simulator has no autopilot fence; the agent's geofence is the only one")

    async def close(self) -> None:
        self._connected = False

    @property
    def telemetry_counts(self) -> dict[str, object]:
        return {}
