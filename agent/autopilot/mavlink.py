"""The ``Autopilot`` protocol over MAVLink (pymavlink's parser inside asyncio), for ArduPilot
Copter and PX4, told apart by the autopilot's HEARTBEAT.

ArduPilot Copter, as a companion computer should fly it: GUIDED first, while disarmed, confirmed
from the next HEARTBEAT's custom_mode; then arm, retrying while the pre-arm checks fail (GPS and
EKF take ~40 s after boot) and relaying the autopilot's STATUSTEXT reasons; MAV_CMD_NAV_TAKEOFF to
the relative altitude; MAV_CMD_DO_CHANGE_SPEED; each waypoint as SET_POSITION_TARGET_GLOBAL_INT
(MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, position-only type mask); arrival from GLOBAL_POSITION_INT
within a tolerance; RTL or LAND at the end.

PX4: arm in its current mode, MAV_CMD_NAV_TAKEOFF (AMSL altitude), each waypoint as
MAV_CMD_DO_REPOSITION in COMMAND_INT (MAV_FRAME_GLOBAL_INT) with the change-mode bit, sent only
while its latest HEARTBEAT shows Hold (it flies them there), RTL or LAND by command; its RTL
read from its parameters for the reserve, its integer parameters decoded bytewise, its clock
from GLOBAL_POSITION_INT alone.

Manners: every wait has a timeout; a heartbeat gap longer than ``heartbeat_timeout_s`` raises
``LinkLostError`` from whatever was waiting; leaving the agent's mode raises
``PilotOverrideError`` at once; nothing is sent while either holds. The mission clock is the
autopilot's ``time_boot_ms``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, TypedDict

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
from agent.autopilot.codec import MAVLinkMessage
from agent.autopilot.codec import mavlink2 as m2
from agent.autopilot.commands import (
    CommandRefusedError,
    CommandTimeoutError,
    Target,
    command_int,
    command_long,
    request_message,
    request_stream,
    silence_hint,
)
from agent.autopilot.failsafe_params import FailsafeFinding, judge_failsafes, read_failsafe_params
from agent.autopilot.fence_mission import (
    FENCE_MARGIN_PARAM,
    Tries,
    download_fence,
    fence_finding,
    fence_items,
    keep_out_m,
    upload_fence,
)
from agent.autopilot.flavour import (
    ARDUCOPTER,
    ARDUCOPTER_RETURN_PARAMS,
    PX4_RETURN_PARAMS,
    Flavour,
    arducopter_return,
    describe_return,
    flavour_of,
    param_value,
    px4_return,
    reposition_flags,
)
from agent.autopilot.guard import TelemetryGuard
from agent.autopilot.link import MavlinkLink
from agent.autopilot.pinning import Pin, choose_autopilot, request_answered
from agent.autopilot.plausibility import PlausibilityLimits
from agent.autopilot.telemetry import PX4_CLOCK_SOURCES, Telemetry
from agent.autopilot.waits import WaitTimeoutError, abandon_takeoff, wait_until
from agent.geo import AtHome, Geofence, GeoFrame
from agent.tasks import task_scope

log = logging.getLogger(__name__)

SPEED_MARGIN = 1.1  # a ground speed this many times the mission's means the autopilot's speed was reset
POSITION_ONLY_MASK = 0b110111111000  # ignore velocity, acceleration, yaw and yaw rate
STREAMS_HZ = {  # what we ask for, besides GLOBAL_POSITION_INT at telemetry_hz
    m2.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    m2.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    m2.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    m2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    m2.MAVLINK_MSG_ID_ATTITUDE: 10.0,  # the pose at a real camera's exposure
}


@dataclass(frozen=True)
class MavlinkOptions:
    """How the backend talks and waits. Wall-clock seconds unless said otherwise."""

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
    flight_timeout_s: float = 900.0  # the longest a single goto/takeoff/landing may take
    settle_speed_m_s: float = 0.3  # a goto returns once the vehicle is there and this slow (a frame at rest) ...
    settle_timeout_s: float = 5.0  # ... or this long after it got there
    target_system: int | None = None  # the autopilot to fly (None: the first that answers our requests)
    target_component: int | None = None
    plausibility: PlausibilityLimits = PlausibilityLimits()
    neighbourhood_m: tuple[float, float, float] | None = None  # field-frame centre x, y and radius (m)


class _CommandTries(TypedDict):
    """How long to wait for each COMMAND_ACK, how many times to send a command, and until when."""

    timeout_s: float
    retries: int
    deadline_s: float


class MavlinkAutopilot:
    """``Autopilot`` over a MAVLink connection string (``udpin:0.0.0.0:14550``, ``tcp:...``,
    ``serial:...``), or over a ``MavlinkLink`` built by the caller (``link``: an in-memory one in
    tests); ``connect`` starts our heartbeat on it."""

    def __init__(
        self,
        url: str | None = None,
        *,
        link: MavlinkLink | None = None,
        placement: GeoFrame | AtHome,
        options: MavlinkOptions = MavlinkOptions(),
        on_status: Callable[[str], None] | None = None,
    ) -> None:
        if (url is None) == (link is None):
            raise ValueError("expected a connection string or a link, not both or neither")
        self.url = url if url is not None else link.describe()  # type: ignore[union-attr]
        self.options = options
        self._given_link = link
        self._placement = placement
        self._on_status = on_status
        self.geo: GeoFrame | None = placement if isinstance(placement, GeoFrame) else None
        self.link: MavlinkLink | None = None
        self.target: Target | None = None
        self.flavour: Flavour = ARDUCOPTER
        self.tm = Telemetry()
        self._changed = asyncio.Event()
        self._speed_epoch = -1  # the mode change the speed was last set after (ArduCopter)
        self.return_profile: ReturnProfile | None = None  # the autopilot's RTL, read at connect
        self.guard = TelemetryGuard(options.plausibility)  # what is believed of the autopilot's messages
        self.failsafe_findings: list[FailsafeFinding] | None = None  # its own failsafes, read at connect

    # ---- plumbing -----------------------------------------------------------------------
    def _status(self, text: str) -> None:
        log.info("%s", text)
        if self._on_status is not None:
            self._on_status(text)

    def _on_message(self, msg: MAVLinkMessage) -> None:
        if self.target is None:
            return
        if (msg.get_srcSystem(), msg.get_srcComponent()) != (self.target.system_id, self.target.component_id):
            self.guard.foreign_message(msg)
            return
        if self.link is not None and not self.guard.admit(msg, self.link.clock()):
            return
        self.tm.update(msg)
        if msg.get_type() == "STATUSTEXT":
            self._status(f"{self.flavour.name}: {self.link.statustexts[-1].text}")  # type: ignore[union-attr]
        self._changed.set()

    def _require_link(self) -> tuple[MavlinkLink, Target]:
        if self.link is None or self.target is None:
            raise AutopilotError("not connected: call connect() first")
        return self.link, self.target

    @property
    def link_ok(self) -> bool:
        if self.link is None or self.target is None:
            return False
        return (
            self.link.heartbeat_age_s(self.target.system_id, self.target.component_id)
            <= self.options.heartbeat_timeout_s
        )

    @property
    def mode(self) -> str | None:
        return None if self.tm.custom_mode is None else self.flavour.mode_name(self.tm.custom_mode)

    @property
    def in_control(self) -> bool:
        return self.mode in self.flavour.agent_modes

    def _kw(self) -> _CommandTries:
        o = self.options
        return {"timeout_s": o.command_timeout_s, "retries": o.command_retries, "deadline_s": o.command_deadline_s}

    async def _wait_until(
        self, done: Callable[[], bool], *, timeout_s: float, what: str, check: Callable[[], None] | None = None
    ) -> None:
        """Wake on every message from the autopilot until ``done()`` (``waits.wait_until``)."""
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

    @property
    def telemetry_ok(self) -> bool:
        return self.link is None or not self.guard.sustained(self.link.clock())

    @property
    def telemetry_counts(self) -> dict[str, object]:
        """What was kept out of the telemetry (``TelemetryGuard.counts``)."""
        self.guard.mode_flaps = self.tm.modes.flaps
        return self.guard.counts()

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

    # ---- protocol -----------------------------------------------------------------------
    async def connect(self) -> None:
        o = self.options
        if self._given_link is not None:
            self.link = link = self._given_link
            await link.start_heartbeat()
        else:
            self.link = link = await MavlinkLink.open(
                self.url, system_id=o.system_id, component_id=o.component_id, signing_key=o.signing_key
            )
        link.add_listener(self._on_message)
        pin = Pin(o.target_system, o.target_component)
        ignored: list[str] = []

        def ignore(system_id: int, component_id: int, why: str) -> None:
            ignored.append(f"system {system_id} component {component_id}")
            self.guard.foreign_systems.add((system_id, component_id))
            self._status(f"ignoring system {system_id} component {component_id}: {why}")

        try:
            hb = await choose_autopilot(
                link, pin, probe=request_answered(link, **self._kw()), timeout_s=o.connect_timeout_s, on_ignored=ignore
            )
        except TimeoutError:
            if ignored:
                heard = f"heard {', '.join(ignored)}, but no {pin.describe()}"
                raise AutopilotError(
                    f"no autopilot to fly within {o.connect_timeout_s:g} s on {link.describe()}: {heard}."
                    f"{silence_hint(link)}"
                ) from None
            pinned = f" from the pinned autopilot ({pin.describe()})" if pin.pinned else ""
            raise AutopilotError(
                f"no autopilot heartbeat{pinned} within {o.connect_timeout_s:g} s on {link.describe()}."
                f"{silence_hint(link)}"
            ) from None
        self.target = Target(hb.get_srcSystem(), hb.get_srcComponent())
        self.flavour = flavour_of(int(hb.autopilot))
        if self.flavour is not ARDUCOPTER:
            self.tm.clock_sources = self.guard.clock_sources = PX4_CLOCK_SOURCES
        self.tm.update(hb)
        self._status(f"found {self.flavour.name} system {self.target.system_id} in {self.mode} on {self.url}")
        await request_stream(link, self.target, m2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, o.telemetry_hz, **self._kw())
        for mid, hz in STREAMS_HZ.items():
            try:
                await request_stream(link, self.target, mid, hz, **self._kw())
            except (CommandRefusedError, CommandTimeoutError) as exc:  # only positions are a must
                log.warning("%s", exc)

        async def ask_home() -> None:
            while True:
                try:
                    await request_message(link, self.target, m2.MAVLINK_MSG_ID_HOME_POSITION, **self._kw())  # type: ignore[arg-type]
                except AutopilotError:
                    pass
                await asyncio.sleep(2.0)

        async with task_scope() as tg:
            asker = tg.create_task(ask_home())
            try:
                await self._wait_until(
                    lambda: self.tm.has_home and self.tm.has_position,
                    timeout_s=o.ready_timeout_s,
                    what="waiting for home and position",
                )
            finally:
                asker.cancel()
        if self.flavour is ARDUCOPTER:
            self.return_profile = await self._arducopter_return()
        else:
            self.return_profile = await self._px4_return()
        if self.geo is None:
            assert isinstance(self._placement, AtHome)
            self.geo = self._placement.resolve(self.tm.home_lat_deg, self.tm.home_lon_deg, self.tm.home_alt_m)
        else:  # a field fixed on Earth: the vehicle must be at it
            check_home_near(self.geo, self.tm.home_lat_deg, self.tm.home_lon_deg, o.neighbourhood_m)
        if o.neighbourhood_m is not None:
            lat, lon = (float(v) for v in self.geo.field_to_wgs84(o.neighbourhood_m[0], o.neighbourhood_m[1]))
            self.guard.filter.set_neighbourhood(lat, lon, o.neighbourhood_m[2])
        values = await read_failsafe_params(self.read_param, self.flavour.name)
        self.failsafe_findings = judge_failsafes(self.flavour.name, values, agent_system_id=o.system_id)
        self._status("failsafes for a dead agent: " + "; ".join(f.describe() for f in self.failsafe_findings))
        self._status(f"home {self.tm.home_lat_deg:.7f}, {self.tm.home_lon_deg:.7f}, {self.tm.home_alt_m:.1f} m AMSL")

    async def read_param(self, name: str) -> float | None:
        """A parameter's value (PARAM_REQUEST_READ), or None when the autopilot does not answer."""
        link, target = self._require_link()

        def is_it(msg: MAVLinkMessage) -> bool:
            if msg.get_type() != "PARAM_VALUE":
                return False
            pid = msg.param_id if isinstance(msg.param_id, str) else bytes(msg.param_id).decode("ascii", "replace")
            return pid.rstrip("\x00") == name

        wait_s = link.round_trip.wait_s(self.options.command_timeout_s)
        for attempt in range(self.options.command_retries):
            link.send(link.mav.param_request_read_encode(target.system_id, target.component_id, name.encode(), -1))
            try:
                msg = await link.wait_for(is_it, timeout_s=wait_s * 2.0**attempt)
            except TimeoutError:
                continue
            return param_value(self.flavour, msg.param_value, int(msg.param_type))
        log.warning("no PARAM_VALUE for %s after %d tries", name, self.options.command_retries)
        return None

    async def upload_fence(self, fence: Geofence) -> FailsafeFinding:
        """The agent's fence as the autopilot's own (``fence_mission``): uploaded with the mission
        protocol, read back and compared, and the autopilot's fence parameters judged."""
        link, target = self._require_link()
        assert self.geo is not None
        o = self.options
        margin = await self.read_param(FENCE_MARGIN_PARAM) if self.flavour is ARDUCOPTER else None
        items = fence_items(fence, self.geo, keep_out_m=keep_out_m(margin))
        tries = Tries(o.command_timeout_s, o.command_retries, o.command_deadline_s)
        finding = await fence_finding(
            items,
            upload=lambda: upload_fence(link, target, items, tries),
            download=lambda: download_fence(link, target, tries),
            read_param=self.read_param,
            flavour_name=self.flavour.name,
        )
        self._status(f"fence on the autopilot: {finding.describe()}")
        return finding

    async def _arducopter_return(self) -> ReturnProfile:
        """ArduCopter's RTL as its parameters say (``flavour.arducopter_return``)."""
        profile = arducopter_return({name: await self.read_param(name) for name in ARDUCOPTER_RETURN_PARAMS})
        self._status(describe_return(profile))
        return profile

    async def _px4_return(self) -> ReturnProfile:
        """PX4's RTL as its parameters say (``flavour.px4_return``)."""
        profile = px4_return({name: await self.read_param(name) for name in PX4_RETURN_PARAMS})
        self._status(describe_return(profile))
        return profile

    async def set_mode(self, name: str) -> None:
        """Ask for a flight mode and wait for the HEARTBEAT that shows it."""
        link, target = self._require_link()
        wanted = self.flavour.custom_mode(name)
        await command_long(link, target, m2.MAV_CMD_DO_SET_MODE, self.flavour.set_mode_params(name), **self._kw())
        self.tm.modes.expect(custom_mode=wanted)  # asked for and accepted: believed at its first HEARTBEAT
        await self._wait_until(
            lambda: self.tm.custom_mode == wanted, timeout_s=self.options.mode_timeout_s, what=f"mode {name}"
        )

    async def _arm(self) -> None:
        link, target = self._require_link()
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.options.arm_timeout_s
        while not self.tm.armed:
            try:
                await command_long(link, target, m2.MAV_CMD_COMPONENT_ARM_DISARM, (1,), **self._kw())
                self.tm.modes.expect(armed=True)
            except CommandRefusedError as exc:
                if loop.time() + self.options.arm_retry_s > deadline:
                    raise AutopilotError(f"arming still refused after {self.options.arm_timeout_s:g} s: {exc}") from exc
                self._status(
                    f"arming refused ({'; '.join(exc.reasons) or exc.result_name}); "
                    f"retrying in {self.options.arm_retry_s:g} s"
                )
                await asyncio.sleep(self.options.arm_retry_s)
                continue
            await self._wait_until(lambda: self.tm.armed, timeout_s=self.options.mode_timeout_s, what="arming")

    async def takeoff(self, alt_m: float) -> None:
        link, target = self._require_link()
        geo = self.geo
        assert geo is not None
        if not alt_m > 0:
            raise AutopilotError(f"takeoff altitude must be > 0 m, got {alt_m}")
        if self.tm.armed and self.tm.in_air:
            x, y = self._xy()
            await self.goto(x, y, alt_m)
            return
        px4 = self.flavour is not ARDUCOPTER
        if not px4 and self.mode != self.flavour.guided_mode:
            await self.set_mode(self.flavour.guided_mode)  # while disarmed: ArduCopter skips its mode checks
        await self._arm()
        try:
            if not px4 and not self.in_control:
                raise PilotOverrideError(f"takeoff: the vehicle left GUIDED while arming (now {self.mode})")
            alt_param = self.tm.home_alt_m + alt_m if px4 else alt_m
            nan = math.nan if px4 else 0.0
            await command_long(link, target, m2.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, nan, nan, nan, alt_param), **self._kw())
            if px4:
                self.tm.modes.expect(custom_mode=self.flavour.custom_mode("AUTO_TAKEOFF"))
            self._status(f"taking off to {alt_m:g} m")
            if px4:  # PX4 enters its takeoff mode on the command: wait for the HEARTBEAT that shows it
                await self._wait_until(
                    lambda: self.in_control, timeout_s=self.options.mode_timeout_s, what="takeoff mode"
                )
            await self._wait_until(
                lambda: self.tm.rel_alt_m >= alt_m - self.options.alt_tolerance_m,
                timeout_s=self.options.flight_timeout_s,
                what="takeoff",
                check=self._check_control("takeoff"),
            )
            await command_long(link, target, m2.MAV_CMD_DO_CHANGE_SPEED, (1, self.options.speed_m_s, -1), **self._kw())
        except AutopilotError as exc:
            await self._abandon_takeoff(exc)
            raise

    async def _abandon_takeoff(self, why: AutopilotError) -> None:
        link, target = self._require_link()

        async def disarm() -> None:
            await command_long(link, target, m2.MAV_CMD_COMPONENT_ARM_DISARM, (0,), **self._kw())
            await self._wait_until(lambda: not self.tm.armed, timeout_s=self.options.mode_timeout_s, what="disarm")

        await abandon_takeoff(
            why,
            await self.state(),
            alt_tolerance_m=self.options.alt_tolerance_m,
            land=lambda: self.set_mode(self.flavour.land_mode),
            disarm=disarm,
            status=self._status,
        )

    def _xy(self) -> tuple[float, float]:
        assert self.geo is not None
        x, y = self.geo.wgs84_to_field(self.tm.lat_deg, self.tm.lon_deg)
        return float(x), float(y)

    def _send_setpoint(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        link, target = self._require_link()
        ms = (self.tm.time_boot_ms or 0) & 0xFFFFFFFF
        link.send(
            link.mav.set_position_target_global_int_encode(
                ms,
                target.system_id,
                target.component_id,
                m2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                POSITION_ONLY_MASK,
                round(lat_deg * 1e7),
                round(lon_deg * 1e7),
                alt_m,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        )

    async def _hold_speed(self) -> None:
        """ArduCopter resets the speed to WPNAV_SPEED when GUIDED starts flying to a position (the
        first target after take-off or after a mode change): set it again, once per mode entered."""
        if self._speed_epoch == self.tm.mode_changes:
            return
        link, target = self._require_link()
        await command_long(link, target, m2.MAV_CMD_DO_CHANGE_SPEED, (1, self.options.speed_m_s, -1), **self._kw())
        self._speed_epoch = self.tm.mode_changes

    async def goto(self, x_m: float, y_m: float, alt_m: float) -> None:
        link, target = self._require_link()
        assert self.geo is not None
        if not self.link_ok:
            raise LinkLostError(f"goto ({x_m:.1f}, {y_m:.1f}): no heartbeat from the autopilot; nothing sent")
        self._check_control("goto")()
        lat, lon = (float(v) for v in self.geo.field_to_wgs84(x_m, y_m))
        if self.flavour is ARDUCOPTER:
            self._send_setpoint(lat, lon, alt_m)
            await self._hold_speed()
        else:
            latest = self.tm.modes.latest
            flags = reposition_flags(self.flavour, None if latest is None else latest[0])
            await command_int(
                link,
                target,
                m2.MAV_CMD_DO_REPOSITION,
                frame=m2.MAV_FRAME_GLOBAL_INT,
                params=(self.options.speed_m_s, flags, 0, math.nan),  # PX4 resets its speed with a mode change
                x=round(lat * 1e7),
                y=round(lon * 1e7),
                z=self.tm.home_alt_m + alt_m,
                **self._kw(),
            )
        loop = asyncio.get_running_loop()
        last_sent = loop.time()
        tol_m, alt_tol_m = (
            self.options.arrival_tolerance_m,
            max(self.options.alt_tolerance_m, self.flavour.arrival_alt_m),
        )

        def arrived() -> bool:
            x, y = self._xy()
            return math.hypot(x - x_m, y - y_m) <= tol_m and abs(self.tm.rel_alt_m - alt_m) <= alt_tol_m

        last_speed = loop.time()

        def check() -> None:
            nonlocal last_sent, last_speed
            self._check_control("goto")()
            if self.flavour is not ARDUCOPTER:
                return
            now = loop.time()
            if now - last_sent >= self.options.setpoint_resend_s:
                self._send_setpoint(lat, lon, alt_m)
                last_sent = now
            if self.tm.ground_speed_m_s > SPEED_MARGIN * self.options.speed_m_s and now - last_speed >= 1.0:
                # The autopilot reset its speed without a mode change we saw: set it again.
                log.warning(
                    "ground speed %.1f m/s over %.1f m/s: speed sent again",
                    self.tm.ground_speed_m_s,
                    self.options.speed_m_s,
                )
                link.send(
                    link.mav.command_long_encode(
                        target.system_id, target.component_id, m2.MAV_CMD_DO_CHANGE_SPEED, 0,
                        1, self.options.speed_m_s, -1, 0, 0, 0, 0,
                    )
                )  # fmt: skip
                last_speed = now

        await self._wait_until(
            arrived,
            timeout_s=self.options.flight_timeout_s,
            what=f"goto ({x_m:.1f}, {y_m:.1f}, {alt_m:.1f})",
            check=check,
        )
        await self._settle(check)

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
        x, y = self._xy() if self.geo is not None and self.tm.has_position else (math.nan, math.nan)
        return VehicleState(
            x_m=x,
            y_m=y,
            alt_m=self.tm.rel_alt_m,
            time_s=await self.time_s(),
            armed=self.tm.armed,
            in_air=self.tm.in_air,
            battery_remaining_pct=self.tm.battery_pct,
            mode=self.mode,
            link_ok=self.link_ok,
            in_control=self.in_control,
            telemetry_ok=self.telemetry_ok,
            roll_deg=self.tm.roll_deg,
            pitch_deg=self.tm.pitch_deg,
            yaw_deg=field_yaw_deg(self.tm.yaw_deg, self.geo.heading_deg if self.geo is not None else 0.0),
        )

    async def time_s(self) -> float:
        return 0.0 if self.tm.time_boot_ms is None else self.tm.time_boot_ms / 1000.0

    async def charge_compute(self, compute_s: float) -> None:
        """Real time: the vehicle hovered while we computed, and its clock already shows it."""
        if compute_s < 0:
            raise ValueError(f"expected compute_s >= 0, got {compute_s}")

    async def return_to_launch(self) -> None:
        """RTL (or LAND, per ``options.finish``) and wait until the autopilot disarms on the ground."""
        link, target = self._require_link()
        if not self.tm.armed:
            return
        if self.flavour is ARDUCOPTER:
            await self.set_mode(self.flavour.rtl_mode if self.options.finish == "rtl" else self.flavour.land_mode)
        else:
            cmd = m2.MAV_CMD_NAV_RETURN_TO_LAUNCH if self.options.finish == "rtl" else m2.MAV_CMD_NAV_LAND
            await command_long(link, target, cmd, (0, 0, 0, math.nan), **self._kw())
            ending = self.flavour.rtl_mode if self.options.finish == "rtl" else self.flavour.land_mode
            self.tm.modes.expect(custom_mode=self.flavour.custom_mode(ending))
        self._status(f"{self.options.finish.upper()}: returning and landing")
        landing = {self.flavour.rtl_mode, self.flavour.land_mode, "SMART_RTL"}
        await self._wait_until(lambda: self.mode in landing, timeout_s=self.options.mode_timeout_s, what="landing mode")

        def check() -> None:
            if self.mode not in landing and self.tm.armed:
                raise PilotOverrideError(
                    f"return to launch: the vehicle left {self.options.finish.upper()} (now {self.mode})"
                )

        await self._wait_until(
            lambda: not self.tm.armed and not self.tm.in_air,
            timeout_s=self.options.flight_timeout_s,
            what="return to launch",
            check=check,
        )
        seen = self.tm.positions  # one more position report, so that state() shows the touchdown
        with contextlib.suppress(AutopilotError):
            await self._wait_until(
                lambda: self.tm.positions > seen, timeout_s=self.options.mode_timeout_s, what="final position"
            )
        self._status("landed and disarmed")

    async def close(self) -> None:
        if self.link is not None:
            await self.link.close()
