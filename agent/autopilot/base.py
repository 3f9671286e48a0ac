"""The ``Autopilot`` protocol: what the mission loop needs from any vehicle backend.

Positions are in the field frame (metres, x east, y north, from the field origin); backends that
speak WGS84 convert at their edge. ``time_s`` is the backend's mission clock: simulated time in
the simulator, the autopilot's boot time over MAVLink.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    from agent.autopilot.failsafe_params import FailsafeFinding
    from agent.geo import Geofence, GeoFrame


class AutopilotError(RuntimeError):
    """A command the vehicle refused or could not complete; the message says why."""


class FieldElsewhereError(AutopilotError):
    """The vehicle's home is far from the field it was given (a boundary or origin of another
    place): nothing is flown. The mission's input is wrong, not the autopilot."""


def check_home_near(geo: Any, home_lat_deg: float, home_lon_deg: float, neighbourhood_m: Any) -> None:
    """Raise ``FieldElsewhereError`` unless the home lies within the field's neighbourhood
    (``(x_m, y_m, radius_m)`` in field metres, from the fence; None: not checked)."""
    if neighbourhood_m is None:
        return
    x, y = geo.wgs84_to_field(home_lat_deg, home_lon_deg)
    cx, cy, reach_m = neighbourhood_m
    d_m = math.hypot(float(x) - cx, float(y) - cy)
    if not d_m <= reach_m:
        raise FieldElsewhereError(
            f"the vehicle's home ({home_lat_deg:.6f}, {home_lon_deg:.6f}) is {d_m / 1000:.1f} km from the field, "
            f"expected within {reach_m:.0f} m of it: is the area's boundary (or autopilot.origin) this field's?"
        )


class LinkLostError(AutopilotError):
    """No heartbeat from the autopilot for longer than the backend's link timeout.

    Raised by a command that was waiting on the vehicle; nothing more was sent. The vehicle's own
    failsafe governs it meanwhile; ``VehicleState.link_ok`` says when the link is back."""


class PilotOverrideError(AutopilotError):
    """The vehicle left the mode the agent commands in (a pilot or the autopilot took over).

    Raised at once by a command in progress; the agent sends nothing more until
    ``VehicleState.in_control`` is true again."""


class TelemetryImplausibleError(AutopilotError):
    """A sustained stream of implausible telemetry (positions or clock readings that jump beyond
    what the vehicle can do): the backend no longer knows where the vehicle is. Raised by a
    command in progress; ``VehicleState.telemetry_ok`` says when the stream is believable again."""


@dataclass(frozen=True)
class ReturnProfile:
    """How the autopilot returns to launch and lands, for the return reserve: climb to
    ``rtl_alt_m`` (None: stay at the altitude), fly home at up to ``speed_m_s`` (None: the
    mission's) with acceleration and jerk limits (``accel_m_s2``, ``jerk_m_s3``; None: none),
    hover ``loiter_s``, descend at ``land_speed_m_s`` (None: the climb rate), and ``settle_s`` to
    touch down and disarm; ``phases_s`` is the autopilot's own time between the phases (taking
    the return, stopping before the hover, starting the descent). The default is the built-in
    vehicle's straight return."""

    rtl_alt_m: float | None = None
    speed_m_s: float | None = None
    accel_m_s2: float | None = None
    jerk_m_s3: float | None = None
    loiter_s: float = 0.0
    land_speed_m_s: float | None = None
    settle_s: float = 0.0
    phases_s: float = 0.0

    def time_s(self, distance_m: float, alt_m: float, *, speed_m_s: float, climb_m_s: float) -> float:
        """Seconds from ``alt_m`` at ``distance_m`` from home to disarmed on the ground."""
        top_m = max(alt_m, self.rtl_alt_m if self.rtl_alt_m is not None else alt_m)
        back_s = travel_time_s(distance_m, self.speed_m_s or speed_m_s, self.accel_m_s2, self.jerk_m_s3)
        land_s = top_m / (self.land_speed_m_s or climb_m_s)
        return (top_m - alt_m) / climb_m_s + back_s + self.loiter_s + land_s + self.settle_s + self.phases_s


def scurve_ramp(v_m_s: float, a_max: float | None = None, j_max: float | None = None) -> tuple[float, float]:
    """The time and distance to reach ``v_m_s`` from rest (or to stop from it) accelerating at up
    to ``a_max`` with the acceleration changing at up to ``j_max`` (None: no limit)."""
    if a_max is None and j_max is None:
        return 0.0, 0.0
    if j_max is None:
        t = v_m_s / a_max  # type: ignore[operator]
    elif a_max is None or v_m_s <= a_max * a_max / j_max:  # the acceleration never reaches a_max
        t = 2.0 * (v_m_s / j_max) ** 0.5
    else:
        t = v_m_s / a_max + a_max / j_max
    return t, v_m_s * t / 2.0  # a symmetric ramp averages half the speed


def scurve_peak_m_s(distance_m: float, v_max: float, a_max: float | None = None, j_max: float | None = None) -> float:
    """The top speed of a rest-to-rest move of ``distance_m``: ``v_max``, or less when the ramps
    up and down do not leave room to reach it."""
    if 2.0 * scurve_ramp(v_max, a_max, j_max)[1] <= distance_m:
        return v_max
    lo, hi = 0.0, v_max
    for _ in range(60):
        mid = (lo + hi) / 2.0
        lo, hi = (mid, hi) if 2.0 * scurve_ramp(mid, a_max, j_max)[1] <= distance_m else (lo, mid)
    return lo


def travel_time_s(distance_m: float, v_max: float, a_max: float | None = None, j_max: float | None = None) -> float:
    """The time to fly ``distance_m`` from rest to rest at up to ``v_max``, accelerating at up to
    ``a_max`` with the acceleration changing at up to ``j_max`` (an S-curve; None: no limit)."""
    if distance_m <= 0.0:
        return 0.0
    peak = scurve_peak_m_s(distance_m, v_max, a_max, j_max)
    if peak <= 0.0:
        return 0.0
    t_ramp, d_ramp = scurve_ramp(peak, a_max, j_max)
    return 2.0 * t_ramp + (distance_m - 2.0 * d_ramp) / peak


def field_yaw_deg(compass_yaw_deg: float | None, heading_deg: float) -> float | None:
    """A compass yaw as ``VehicleState.yaw_deg``: clockwise from the field's +y axis, whose
    compass bearing is ``heading_deg`` (None: not known)."""
    if compass_yaw_deg is None or not math.isfinite(compass_yaw_deg):
        return None
    return (compass_yaw_deg - heading_deg) % 360.0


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
    mode: str | None = None
    """The autopilot's flight mode name (e.g. ``GUIDED``), when the backend knows it."""
    link_ok: bool = True
    """False while the autopilot's heartbeat is missing."""
    in_control: bool = True
    """True while the vehicle is in the mode the agent commands in (GUIDED, PX4 Hold/Offboard)."""
    telemetry_ok: bool = True
    """False while the backend drops a sustained stream of implausible telemetry."""
    roll_deg: float | None = None
    pitch_deg: float | None = None
    yaw_deg: float | None = None
    """The attitude where the backend reports it (yaw clockwise from the field's +y axis); None: not known."""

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

    async def goto(self, x_m: float, y_m: float, alt_m: float, *, limit_s: float) -> None:
        """Fly to a point; returns on arrival. Not there after ``limit_s`` wall-clock seconds (the
        caller's bound on the leg: ``failsafe.Commander``'s), an ``AutopilotError``."""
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

    async def upload_fence(self, fence: Geofence) -> FailsafeFinding:
        """Give the autopilot ``fence`` as its own (a second line behind the agent's checks), once
        connected and on the ground: upload it, read it back, check that the autopilot enforces it.
        Whatever happens is in the finding (``ok`` false: refused, read back different, not
        enabled); only a backend without an autopilot fence says "not applicable"."""
        ...

    async def close(self) -> None:
        """Release the link. Safe to call more than once."""
        ...

    # What a backend may know of the autopilot beyond the commands: None (or empty) where it
    # does not (the in-process simulator has no autopilot of its own).

    @property
    def return_profile(self) -> ReturnProfile | None:
        """The autopilot's own return to launch (read at connect), for the battery reserve."""
        ...

    @property
    def failsafe_findings(self) -> list[FailsafeFinding] | None:
        """The autopilot's own failsafes for a dead agent, judged at connect."""
        ...

    @property
    def telemetry_counts(self) -> dict[str, object]:
        """What was kept out of the telemetry (implausible, foreign, mode flaps)."""
        ...

    @property
    def geo(self) -> GeoFrame | None:
        """Where the field frame lies on Earth, once resolved (at connect for a vehicle's home)."""
        ...
