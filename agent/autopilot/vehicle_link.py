"""What both MAVLink backends (pymavlink's ``MavlinkAutopilot``, ``MavsdkAutopilot``) do the same
way, written once: the options, the telemetry model (``telemetry.Telemetry``, fed by each
backend's transport), the waits on it, the mode debounce, the readiness and placement at
connect, the autopilot's RTL and failsafes read from its parameters, arming, take-off and its
abandonment, the goto's arrival and settling, the return to launch. A backend gives its
transport (the link watchdog, the clock the telemetry guard judges by, parameter reads) and its
commands (``_command_*``).

Manners: every wait has a timeout; a heartbeat gap longer than ``heartbeat_timeout_s`` raises
``LinkLostError`` from whatever was waiting; leaving the agent's mode raises
``PilotOverrideError`` at once; nothing is sent while either holds. A goto is bounded by the
limit its caller gives (the Commander's leg limit); a take-off and a landing by
``flight_timeout_s``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from agent.autopilot.base import (
    AutopilotError,
    LinkLostError,
    PilotOverrideError,
    ReturnProfile,
    TelemetryImplausibleError,
    VehicleState,
    check_home_near,
    field_yaw_deg,
)
from agent.autopilot.commands import CommandRefusedError
from agent.autopilot.failsafe_params import FailsafeFinding, judge_failsafes, read_failsafe_params
from agent.autopilot.flavour import (
    ARDUCOPTER,
    ARDUCOPTER_RETURN_PARAMS,
    PX4_RETURN_PARAMS,
    Flavour,
    arducopter_return,
    describe_return,
    px4_return,
)
from agent.autopilot.guard import TelemetryGuard
from agent.autopilot.plausibility import PlausibilityLimits
from agent.autopilot.telemetry import Telemetry
from agent.autopilot.waits import WaitTimeoutError, abandon_takeoff, wait_until
from agent.geo import AtHome, GeoFrame

log = logging.getLogger(__name__)

SPEED_MARGIN = 1.1  # a ground speed this many times the mission's means the autopilot's speed was reset
SPEED_RESEND_S = 1.0  # the speed is sent again at most this often while a goto sees it too fast


@dataclass(frozen=True)
class MavlinkOptions:
    """How a MAVLink backend talks and waits. Wall-clock seconds unless said otherwise."""

    system_id: int = 1
    component_id: int = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
    signing_key: bytes | None = None
    speed_m_s: float = 2.0
    telemetry_hz: float = 10.0  # GLOBAL_POSITION_INT, in the autopilot's time
    finish: Literal["rtl", "land"] = "rtl"
    heartbeat_timeout_s: float = 3.0
    connect_timeout_s: float = 30.0  # first autopilot heartbeat
    ready_timeout_s: float = 120.0  # home position and a position fix
    arm_timeout_s: float = 120.0  # keep retrying while the pre-arm checks fail
    arm_retry_s: float = 2.0
    mode_timeout_s: float = 3.0  # a mode change confirmed by HEARTBEAT
    arrival_tolerance_m: float = 0.5
    alt_tolerance_m: float = 0.3
    setpoint_resend_s: float = 2.0  # SET_POSITION_TARGET has no ACK: repeat it until arrival
    command_timeout_s: float = 1.0  # the first wait for a COMMAND_ACK, until the link's round trip is measured
    command_retries: int = 3  # re-sends, each waiting twice as long as the one before ...
    command_deadline_s: float = 30.0  # ... and none after this long
    flight_timeout_s: float = 900.0  # the longest a take-off or a landing may take (a goto: its caller's limit)
    settle_speed_m_s: float = 0.3  # a goto returns once the vehicle is there and this slow (a frame at rest) ...
    settle_timeout_s: float = 5.0  # ... or this long after it got there
    target_system: int | None = None  # the autopilot to fly (None: the first that answers our requests)
    target_component: int | None = None
    plausibility: PlausibilityLimits = PlausibilityLimits()
    neighbourhood_m: tuple[float, float, float] | None = None  # field-frame centre x, y and radius (m)


class VehicleLink(ABC):
    """The ``Autopilot`` protocol over MAVLink, less the transport and the commands."""

    def __init__(
        self,
        url: str,
        *,
        placement: GeoFrame | AtHome,
        options: MavlinkOptions,
        on_status: Callable[[str], None] | None,
    ) -> None:
        self.url = url
        self.options = options
        self._placement = placement
        self._on_status = on_status
        self.geo: GeoFrame | None = placement if isinstance(placement, GeoFrame) else None
        self.flavour: Flavour = ARDUCOPTER
        self.tm = Telemetry()  # what the autopilot last said, believed
        self._changed = asyncio.Event()  # set by the transport on every update of ``tm``
        self._speed_epoch = -1  # the mode change the speed was last set after (ArduCopter)
        self.return_profile: ReturnProfile | None = None  # the autopilot's RTL, read at connect
        self.guard = TelemetryGuard(options.plausibility)  # what is believed of the autopilot's messages
        self.failsafe_findings: list[FailsafeFinding] | None = None  # its own failsafes, read at connect

    # ---- the transport ------------------------------------------------------------------
    @property
    @abstractmethod
    def link_ok(self) -> bool:
        """A heartbeat from the autopilot within ``heartbeat_timeout_s``."""

    @abstractmethod
    def _clock_s(self) -> float | None:
        """The clock the telemetry guard judges by (None before there is a link)."""

    @abstractmethod
    async def read_param(self, name: str) -> float | None:
        """A parameter's value, or None when the autopilot does not answer for it."""

    # ---- the commands -------------------------------------------------------------------
    @abstractmethod
    async def _command_mode(self, name: str) -> None:
        """Ask for flight mode ``name``; returns once accepted."""

    @abstractmethod
    async def _command_arm(self) -> None:
        """Ask to arm; a refusal is a ``CommandRefusedError``."""

    @abstractmethod
    async def _command_disarm(self) -> None: ...

    @abstractmethod
    async def _command_takeoff(self, alt_m: float) -> None:
        """Take off to ``alt_m`` above home (armed, in the take-off's mode)."""

    @abstractmethod
    async def _command_land(self) -> None: ...

    @abstractmethod
    async def _command_finish(self) -> None:
        """RTL or LAND, per ``options.finish``; returns once accepted."""

    @abstractmethod
    async def _command_speed(self) -> None:
        """Set the ground speed to ``options.speed_m_s``."""

    @abstractmethod
    async def _command_goto(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        """Send one waypoint (``alt_m`` above home)."""

    @abstractmethod
    def _goto_tick(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        """Called on every wake while a goto waits for arrival (a target without an ACK is repeated)."""

    # ---- shared -------------------------------------------------------------------------
    def _status(self, text: str) -> None:
        log.info("%s", text)
        if self._on_status is not None:
            self._on_status(text)

    @property
    def mode(self) -> str | None:
        return None if self.tm.custom_mode is None else self.flavour.mode_name(self.tm.custom_mode)

    @property
    def in_control(self) -> bool:
        return self.mode in self.flavour.agent_modes

    @property
    def telemetry_ok(self) -> bool:
        now = self._clock_s()
        return now is None or not self.guard.sustained(now)

    @property
    def telemetry_counts(self) -> dict[str, object]:
        """What was kept out of the telemetry (``TelemetryGuard.counts``), and the modes that
        flapped (shown in one HEARTBEAT, not the next), by name."""
        self.guard.mode_flaps = self.tm.modes.flaps
        shown = [
            f"{self.flavour.mode_name(mode)}{'' if armed else ' (disarmed)'}" for mode, armed in self.tm.modes.flapped
        ]
        return {**self.guard.counts(), "mode_flaps_shown": shown}

    async def _wait_until(
        self, done: Callable[[], bool], *, timeout_s: float, what: str, check: Callable[[], None] | None = None
    ) -> None:
        """Wake on every update of the telemetry until ``done()`` (``waits.wait_until``)."""
        await wait_until(
            done,
            self._changed,
            timeout_s=timeout_s,
            what=what,
            link_ok=lambda: self.link_ok,
            heartbeat_timeout_s=self.options.heartbeat_timeout_s,
            check=check,
            describe=lambda: f"mode {self.mode}, armed {self.tm.armed}",
        )

    def _check_control(self, what: str) -> Callable[[], None]:
        def check() -> None:
            if not self.telemetry_ok:
                dropped = self.guard.filter.total_rejected
                raise TelemetryImplausibleError(f"{what}: {dropped} implausible messages dropped so far")
            if not self.in_control:
                raise PilotOverrideError(
                    f"{what}: the vehicle left {'/'.join(sorted(self.flavour.agent_modes))} (now {self.mode})"
                )
            if not self.tm.armed:
                raise AutopilotError(f"{what}: the vehicle disarmed")

        return check

    async def _wait_ready(self) -> None:
        """Until the autopilot has told its home and a position fix."""
        await self._wait_until(
            lambda: self.tm.has_home and self.tm.has_position,
            timeout_s=self.options.ready_timeout_s,
            what="waiting for home and position",
        )

    async def _ready(self) -> None:
        """Once the autopilot is followed: its home and a position fix, its RTL and failsafes from
        its parameters, and the field placed (at home, or checked to be where the vehicle is)."""
        o = self.options
        await self._wait_ready()
        is_arducopter = self.flavour is ARDUCOPTER
        names = ARDUCOPTER_RETURN_PARAMS if is_arducopter else PX4_RETURN_PARAMS
        values = {name: await self.read_param(name) for name in names}
        self.return_profile = arducopter_return(values) if is_arducopter else px4_return(values)
        self._status(describe_return(self.return_profile))
        failsafes = await read_failsafe_params(self.read_param, self.flavour.name)
        self.failsafe_findings = judge_failsafes(self.flavour.name, failsafes, agent_system_id=o.system_id)
        self._status("failsafes for a dead agent: " + "; ".join(f.describe() for f in self.failsafe_findings))
        tm = self.tm
        if self.geo is None:
            assert isinstance(self._placement, AtHome)
            self.geo = self._placement.resolve(tm.home_lat_deg, tm.home_lon_deg, tm.home_alt_m)
        else:  # a field fixed on Earth: the vehicle must be at it
            check_home_near(self.geo, tm.home_lat_deg, tm.home_lon_deg, o.neighbourhood_m)
        if o.neighbourhood_m is not None:
            lat, lon = (float(v) for v in self.geo.field_to_wgs84(o.neighbourhood_m[0], o.neighbourhood_m[1]))
            self.guard.filter.set_neighbourhood(lat, lon, o.neighbourhood_m[2])
        self._status(f"home {tm.home_lat_deg:.7f}, {tm.home_lon_deg:.7f}, {tm.home_alt_m:.1f} m AMSL")

    async def set_mode(self, name: str) -> None:
        """Ask for a flight mode and wait for the HEARTBEAT that shows it."""
        wanted = self.flavour.custom_mode(name)
        await self._command_mode(name)
        self.tm.modes.expect(custom_mode=wanted)  # asked for and accepted: believed at its first HEARTBEAT
        await self._wait_until(
            lambda: self.tm.custom_mode == wanted, timeout_s=self.options.mode_timeout_s, what=f"mode {name}"
        )

    async def _arm(self) -> None:
        o = self.options
        loop = asyncio.get_running_loop()
        deadline = loop.time() + o.arm_timeout_s
        while not self.tm.armed:
            try:
                await self._command_arm()
            except CommandRefusedError as exc:
                if loop.time() + o.arm_retry_s > deadline:
                    raise AutopilotError(f"arming still refused after {o.arm_timeout_s:g} s: {exc}") from exc
                self._status(
                    f"arming refused ({'; '.join(exc.reasons) or exc.result_name}); retrying in {o.arm_retry_s:g} s"
                )
                await asyncio.sleep(o.arm_retry_s)
                continue
            await self._wait_until(lambda: self.tm.armed, timeout_s=o.mode_timeout_s, what="arming")

    async def takeoff(self, alt_m: float) -> None:
        """ArduCopter: GUIDED while disarmed (no mode checks then), arm in it (refused until the EKF
        has a position, which arming in STABILIZE would not wait for), NAV_TAKEOFF. PX4: arm in
        its current mode, NAV_TAKEOFF. Any failure once armed disarms the vehicle on the ground,
        or lands it, before the error is raised."""
        o = self.options
        if not alt_m > 0:
            raise AutopilotError(f"takeoff altitude must be > 0 m, got {alt_m}")
        if self.tm.armed and self.tm.in_air:
            await self.goto(*self._xy(), alt_m, limit_s=o.flight_timeout_s)
            return
        arducopter = self.flavour is ARDUCOPTER
        if arducopter and self.mode != self.flavour.guided_mode:
            await self.set_mode(self.flavour.guided_mode)  # while disarmed: ArduCopter skips its mode checks
        await self._arm()
        try:
            try:
                await self._send_takeoff(alt_m)
            except CommandRefusedError as exc:
                if not await self._disarmed_on_the_ground():
                    raise
                # the autopilot's own timer disarmed it before the command came (ArduCopter: 10 s
                # armed on the ground): arm again, once, and send it again
                self._status(
                    f"takeoff refused ({'; '.join(exc.reasons) or exc.result_name}) with the vehicle disarmed on "
                    "the ground; arming again"
                )
                await self._arm()
                await self._send_takeoff(alt_m)
            if not arducopter:  # PX4 enters its takeoff mode on the command
                self.tm.modes.expect(custom_mode=self.flavour.custom_mode("AUTO_TAKEOFF"))
            self._status(f"taking off to {alt_m:g} m")
            await self._wait_until(lambda: self.in_control, timeout_s=o.mode_timeout_s, what="takeoff mode")
            await self._wait_until(
                lambda: self.tm.rel_alt_m >= alt_m - o.alt_tolerance_m,
                timeout_s=o.flight_timeout_s,
                what="takeoff",
                check=self._check_control("takeoff"),
            )
            await self._command_speed()
        except AutopilotError as exc:
            await self._abandon_takeoff(exc)
            raise

    async def _send_takeoff(self, alt_m: float) -> None:
        """NAV_TAKEOFF, once armed; ArduCopter must still be in GUIDED (a pilot may have taken it)."""
        if self.flavour is ARDUCOPTER and not self.in_control:
            raise PilotOverrideError(f"takeoff: the vehicle left GUIDED while arming (now {self.mode})")
        await self._command_takeoff(alt_m)

    async def _disarmed_on_the_ground(self) -> bool:
        """Whether the vehicle is (or within a HEARTBEAT's wait turns out to be) disarmed on the ground."""
        if self.tm.in_air:
            return False
        try:
            await self._wait_until(lambda: not self.tm.armed, timeout_s=self.options.mode_timeout_s, what="disarmed")
        except WaitTimeoutError:
            return False
        return not self.tm.in_air

    async def _abandon_takeoff(self, why: AutopilotError) -> None:
        async def disarm() -> None:
            await self._command_disarm()
            await self._wait_until(lambda: not self.tm.armed, timeout_s=self.options.mode_timeout_s, what="disarm")

        await abandon_takeoff(
            why,
            await self.state(),
            alt_tolerance_m=self.options.alt_tolerance_m,
            land=self._command_land,
            disarm=disarm,
            status=self._status,
        )

    def _xy(self) -> tuple[float, float]:
        assert self.geo is not None
        x, y = self.geo.wgs84_to_field(self.tm.lat_deg, self.tm.lon_deg)
        return float(x), float(y)

    async def _hold_speed(self) -> None:
        """ArduCopter resets the speed to WPNAV_SPEED when GUIDED starts flying to a position (the
        first target after take-off or after a mode change): set it again, once per mode entered."""
        if self.flavour is not ARDUCOPTER or self._speed_epoch == self.tm.mode_changes:
            return
        await self._command_speed()
        self._speed_epoch = self.tm.mode_changes

    async def goto(self, x_m: float, y_m: float, alt_m: float, *, limit_s: float) -> None:
        """Fly to a point and return on arrival, at rest, or raise ``WaitTimeoutError`` when not
        there after ``limit_s`` (wall-clock) seconds."""
        o = self.options
        if self.geo is None:
            raise AutopilotError("not connected: call connect() first")
        if not self.link_ok:
            raise LinkLostError(f"goto ({x_m:.1f}, {y_m:.1f}): no heartbeat from the autopilot; nothing sent")
        in_control = self._check_control("goto")
        in_control()
        lat, lon = (float(v) for v in self.geo.field_to_wgs84(x_m, y_m))
        await self._command_goto(lat, lon, alt_m)
        await self._hold_speed()
        alt_tol_m = max(o.alt_tolerance_m, self.flavour.arrival_alt_m)

        def arrived() -> bool:
            x, y = self._xy()
            return math.hypot(x - x_m, y - y_m) <= o.arrival_tolerance_m and abs(self.tm.rel_alt_m - alt_m) <= alt_tol_m

        loop = asyncio.get_running_loop()
        deadline = loop.time() + limit_s
        speed_sent = -math.inf

        def too_fast() -> bool:  # the autopilot reset its speed without a mode change we saw
            fast = self.tm.ground_speed_m_s > SPEED_MARGIN * o.speed_m_s
            return self.flavour is ARDUCOPTER and fast and loop.time() - speed_sent >= SPEED_RESEND_S

        def check() -> None:
            in_control()
            self._goto_tick(lat, lon, alt_m)

        what = f"goto ({x_m:.1f}, {y_m:.1f}, {alt_m:.1f})"
        while True:
            left_s = deadline - loop.time()
            if left_s <= 0 and not arrived():
                raise WaitTimeoutError(
                    f"{what}: not done after {limit_s:g} s (mode {self.mode}, armed {self.tm.armed})"
                )
            await self._wait_until(lambda: arrived() or too_fast(), timeout_s=max(left_s, 0.0), what=what, check=check)
            if arrived():
                break
            log.warning("ground speed %.1f m/s over %.1f m/s: speed sent again", self.tm.ground_speed_m_s, o.speed_m_s)
            speed_sent = loop.time()
            await self._command_speed()
        await self._settle(in_control)

    async def _settle(self, check: Callable[[], None]) -> None:
        """Wait (a bounded while) until the vehicle has slowed to ``settle_speed_m_s``, so the frame
        taken next is taken at rest; a lost link or the pilot still ends the wait at once."""
        o = self.options
        try:
            await self._wait_until(
                lambda: self.rest_speed_m_s <= o.settle_speed_m_s,
                timeout_s=o.settle_timeout_s,
                what="settling at the waypoint",
                check=check,
            )
        except WaitTimeoutError as exc:  # still moving: the frame is taken anyway, and the log says so
            log.warning("%s (%.2f m/s)", exc, self.rest_speed_m_s)

    @property
    def rest_speed_m_s(self) -> float:
        """The ground speed "at rest" is judged by (``Flavour.rest_from_positions``)."""
        moved = self.tm.track.speed_m_s() if self.flavour.rest_from_positions else None
        return self.tm.ground_speed_m_s if moved is None else moved

    async def state(self) -> VehicleState:
        tm = self.tm
        x, y = self._xy() if self.geo is not None and tm.has_position else (math.nan, math.nan)
        return VehicleState(
            x_m=x,
            y_m=y,
            alt_m=tm.rel_alt_m,
            time_s=await self.time_s(),
            armed=tm.armed,
            in_air=tm.in_air,
            battery_remaining_pct=tm.battery_pct,
            mode=self.mode,
            link_ok=self.link_ok,
            in_control=self.in_control,
            telemetry_ok=self.telemetry_ok,
            roll_deg=tm.roll_deg,
            pitch_deg=tm.pitch_deg,
            yaw_deg=field_yaw_deg(tm.yaw_deg, self.geo.heading_deg if self.geo is not None else 0.0),
        )

    async def time_s(self) -> float:
        return 0.0 if self.tm.time_boot_ms is None else self.tm.time_boot_ms / 1000.0

    async def charge_compute(self, compute_s: float) -> None:
        """Real time: the vehicle hovered while we computed, and its clock already shows it."""
        if compute_s < 0:
            raise ValueError(f"expected compute_s >= 0, got {compute_s}")

    async def return_to_launch(self) -> None:
        """RTL (or LAND, per ``options.finish``) and wait until the autopilot disarms on the ground."""
        o = self.options
        if not self.tm.armed:
            return
        await self._command_finish()
        self._status(f"{o.finish.upper()}: returning and landing")
        landing = {self.flavour.rtl_mode, self.flavour.land_mode, "SMART_RTL"}
        await self._wait_until(lambda: self.mode in landing, timeout_s=o.mode_timeout_s, what="landing mode")

        def check() -> None:
            if self.mode not in landing and self.tm.armed:
                raise PilotOverrideError(f"return to launch: the vehicle left {o.finish.upper()} (now {self.mode})")

        await self._wait_until(
            lambda: not self.tm.armed and not self.tm.in_air,
            timeout_s=o.flight_timeout_s,
            what="return to launch",
            check=check,
        )
        seen = self.tm.positions  # one more position report, so that state() shows the touchdown
        with contextlib.suppress(AutopilotError):
            await self._wait_until(lambda: self.tm.positions > seen, timeout_s=o.mode_timeout_s, what="final position")
        self._status("landed and disarmed")
