"""The ``Autopilot`` protocol over MAVSDK 4.x (the native binding: ``Mavsdk(Configuration)``,
``add_any_connection``, ``first_autopilot``, then its action and telemetry plugins).

Meant for PX4 users, and it flies ArduPilot too. Waypoints go as MAV_CMD_DO_REPOSITION in a
COMMAND_INT through the mavlink_direct plugin rather than ``action.goto_location``: that one sets
MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, so a waypoint sent just after the pilot switched to LOITER
would put the vehicle back in GUIDED and fight the pilot. Ours sends the flags as 0 to
ArduPilot, which refuses it outside GUIDED; PX4 refuses flags 0 (UNSUPPORTED) and takes only the
change-mode bit, so that goes only while PX4's latest HEARTBEAT shows Hold
(``flavour.reposition_flags``), in MAV_FRAME_GLOBAL_INT, the only frame PX4 takes a COMMAND_INT
in. Its altitude is AMSL (MAV_FRAME_GLOBAL to ArduPilot, like ``goto_location``'s): the mission's
relative altitude plus the home altitude. Telemetry rates are asked for explicitly
(``set_rate_*``): ArduPilot streams nothing to a new peer otherwise and positions stay NaN. The
raw HEARTBEAT and GLOBAL_POSITION_INT (through the mavlink_direct plugin) give the same mode
names, link watchdog and ``time_boot_ms`` clock as the pymavlink backend.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections import deque
from collections.abc import AsyncIterator, Callable
from typing import Any

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError, ActionResult
from mavsdk.asyncio.plugins.geofence import FenceType, GeofenceAsync, GeofenceData, GeofenceError, Point, Polygon
from mavsdk.asyncio.plugins.mavlink_direct import (
    MavlinkDirectAsync,
    MavlinkDirectError,
    MavlinkDirectResult,
    MavlinkMessage,
)
from mavsdk.asyncio.plugins.param import ParamAsync, ParamError
from mavsdk.asyncio.plugins.telemetry import StatusTextType, TelemetryAsync

from agent.autopilot.base import (
    AutopilotError,
    LinkLostError,
    PilotOverrideError,
    ReturnProfile,
    VehicleState,
    check_home_near,
    field_yaw_deg,
)
from agent.autopilot.codec import mavlink2 as m2
from agent.autopilot.commands import CommandRefusedError, CommandTimeoutError
from agent.autopilot.debounce import ModeDebounce
from agent.autopilot.endpoint import parse_endpoint
from agent.autopilot.failsafe_params import FailsafeFinding, judge_failsafes, read_failsafe_params
from agent.autopilot.fence_mission import (
    EXCLUSION,
    FENCE_MARGIN_PARAM,
    INCLUSION,
    FenceError,
    FenceItem,
    FenceTimeoutError,
    fence_finding,
    fence_items,
    keep_out_m,
)
from agent.autopilot.flavour import (
    ARDUCOPTER,
    ARDUCOPTER_RETURN_PARAMS,
    PX4,
    PX4_RETURN_PARAMS,
    Flavour,
    arducopter_return,
    describe_return,
    px4_return,
    reposition_flags,
)
from agent.autopilot.guard import TelemetryGuard
from agent.autopilot.mavlink import SPEED_MARGIN, MavlinkOptions
from agent.autopilot.plausibility import Fix
from agent.autopilot.telemetry import Track
from agent.autopilot.waits import WaitTimeoutError, abandon_takeoff, wait_until
from agent.geo import AtHome, Geofence, GeoFrame
from agent.tasks import Background

log = logging.getLogger(__name__)

_RESULTS = {  # MAVSDK's action results as the MAV_RESULT the autopilot most likely sent
    ActionResult.COMMAND_DENIED: m2.MAV_RESULT_DENIED,
    ActionResult.COMMAND_DENIED_LANDED_STATE_UNKNOWN: m2.MAV_RESULT_DENIED,
    ActionResult.COMMAND_DENIED_NOT_LANDED: m2.MAV_RESULT_DENIED,
    ActionResult.UNSUPPORTED: m2.MAV_RESULT_UNSUPPORTED,
    ActionResult.BUSY: m2.MAV_RESULT_TEMPORARILY_REJECTED,
}


class MavsdkAutopilot:
    """``Autopilot`` over MAVSDK; ``url`` in our connection-string form (``udpin:0.0.0.0:14540``)."""

    def __init__(
        self,
        url: str,
        *,
        placement: GeoFrame | AtHome,
        options: MavlinkOptions = MavlinkOptions(),
        on_status: Callable[[str], None] | None = None,
    ) -> None:
        if options.signing_key is not None:
            raise AutopilotError("MAVLink 2 signing is not available through MAVSDK here: use the pymavlink backend")
        self.url, self.options = url, options
        self._endpoint = parse_endpoint(url)
        self._placement = placement
        self._on_status = on_status
        self.geo: GeoFrame | None = placement if isinstance(placement, GeoFrame) else None
        self.flavour: Flavour = ARDUCOPTER
        self._mavsdk: Mavsdk | None = None
        self._action: ActionAsync | None = None
        self._direct: MavlinkDirectAsync | None = None
        self._system: Any = None
        self._param: ParamAsync | None = None
        self._followers = Background()
        self._changed = asyncio.Event()
        self._texts: deque[tuple[float, str]] = deque(maxlen=64)
        self._sysid = 0
        self.lat_deg = self.lon_deg = self.rel_alt_m = math.nan
        self.positions = 0
        self.home: tuple[float, float, float] | None = None
        self.armed = self.in_air = False
        self.custom_mode: int | None = None
        self.modes = ModeDebounce()  # a change the agent did not ask for: believed once two HEARTBEATs show it
        self._mode_changes = 0  # how many times the heartbeat showed another mode
        self._speed_epoch = -1  # the mode change the speed was last set after
        self.return_profile: ReturnProfile | None = None  # the autopilot's RTL, read at connect
        self.failsafe_findings: list[FailsafeFinding] | None = None  # its own failsafes, read at connect
        self.battery_pct: float | None = None
        self.time_boot_ms: int | None = None
        self.ground_speed_m_s = 0.0  # horizontal, from GLOBAL_POSITION_INT's velocity
        self.track = Track()  # the last second of positions
        self.roll_deg: float | None = None  # the attitude, yaw clockwise from north
        self.pitch_deg: float | None = None
        self.yaw_deg: float | None = None
        self._heartbeat_s = -math.inf
        self.guard = TelemetryGuard(options.plausibility)  # positions and clock checked before they are believed

    # ---- plumbing -----------------------------------------------------------------------
    def _status(self, text: str) -> None:
        log.info("%s", text)
        if self._on_status is not None:
            self._on_status(text)

    async def _follow(self, stream: AsyncIterator[Any], apply: Callable[[Any], None], name: str) -> None:
        async def run() -> None:
            async for item in stream:
                apply(item)
                self._changed.set()

        await self._followers.start(run(), name=f"MAVSDK {name}")

    def _on_raw(self, msg: Any) -> None:
        if msg.system_id != self._sysid or msg.component_id != m2.MAV_COMP_ID_AUTOPILOT1:
            return
        fields = json.loads(msg.fields_json)
        if msg.message_name == "HEARTBEAT":
            self._heartbeat_s = time.monotonic()
            mode, _ = self.modes.heartbeat(int(fields["custom_mode"]), False)  # debounced (armed: MAVSDK's own)
            self.guard.mode_flaps = self.modes.flaps
            if self.custom_mode != mode:
                self._mode_changes += 1
            self.custom_mode = mode
        elif "time_boot_ms" in fields:
            if self.guard.filter.clock(int(fields["time_boot_ms"]), time.monotonic()) is None:
                self.time_boot_ms = int(fields["time_boot_ms"])
                if msg.message_name == "GLOBAL_POSITION_INT":
                    self.ground_speed_m_s = math.hypot(float(fields["vx"]), float(fields["vy"])) / 100.0
                    if int(fields["lat"]) != 0 or int(fields["lon"]) != 0:  # the position with its own time
                        self.track.add(self.time_boot_ms, int(fields["lat"]) / 1e7, int(fields["lon"]) / 1e7)

    def _on_position(self, p: Any) -> None:
        if self.time_boot_ms is not None:  # judged against the autopilot's clock once it is known
            fix = Fix(self.time_boot_ms, p.latitude_deg, p.longitude_deg, p.relative_altitude_m)
            if self.guard.filter.position(fix, time.monotonic()) is not None:
                return
        self.lat_deg, self.lon_deg, self.rel_alt_m = p.latitude_deg, p.longitude_deg, p.relative_altitude_m
        self.positions += 1

    def _on_attitude(self, a: Any) -> None:
        self.roll_deg, self.pitch_deg, self.yaw_deg = float(a.roll_deg), float(a.pitch_deg), float(a.yaw_deg) % 360.0

    def _on_home(self, h: Any) -> None:
        if math.isfinite(h.latitude_deg):
            self.home = (h.latitude_deg, h.longitude_deg, h.absolute_altitude_m)

    def _on_text(self, t: Any) -> None:
        if t.type.value >= StatusTextType.WARNING.value:  # a reason, not an "EKF3 origin set"
            self._texts.append((time.monotonic(), t.text))
        self._status(f"{self.flavour.name}: {t.text}")

    @property
    def link_ok(self) -> bool:
        return time.monotonic() - self._heartbeat_s <= self.options.heartbeat_timeout_s

    @property
    def telemetry_counts(self) -> dict[str, object]:
        return self.guard.counts()

    @property
    def mode(self) -> str | None:
        return None if self.custom_mode is None else self.flavour.mode_name(self.custom_mode)

    @property
    def in_control(self) -> bool:
        return self.mode in self.flavour.agent_modes

    def _act(self) -> ActionAsync:
        if self._action is None:
            raise AutopilotError("not connected: call connect() first")
        return self._action

    async def _do(self, what: str, command: int, call: Callable[[], Any]) -> None:
        """One MAVSDK action; its failure becomes our typed errors with the autopilot's words."""
        since = time.monotonic()
        try:
            await call()
        except ActionError as exc:
            if exc.result in (ActionResult.TIMEOUT, ActionResult.NO_SYSTEM, ActionResult.CONNECTION_ERROR):
                raise CommandTimeoutError(f"{what}: {exc.result.name} from MAVSDK") from exc
            await asyncio.sleep(0.05)
            reasons = self._reasons_since(since, f"MAVSDK: {exc.result.name}")
            raise CommandRefusedError(command, _RESULTS.get(exc.result, m2.MAV_RESULT_FAILED), reasons) from exc

    def _reasons_since(self, since: float, fallback: str) -> list[str]:
        """The autopilot's STATUSTEXTs since ``since`` (monotonic s), or ``[fallback]``."""
        return [text for t, text in self._texts if t >= since] or [fallback]

    async def _wait_until(
        self, done: Callable[[], bool], *, timeout_s: float, what: str, check: Callable[[], None] | None = None
    ) -> None:
        await wait_until(
            done,
            self._changed,
            timeout_s=timeout_s,
            what=what,
            link_ok=lambda: self.link_ok,
            heartbeat_timeout_s=self.options.heartbeat_timeout_s,
            check=check,
            describe=lambda: f"mode {self.mode}, armed {self.armed}",
        )

    def _check_control(self, what: str) -> None:
        if not self.in_control:
            raise PilotOverrideError(
                f"{what}: the vehicle left {'/'.join(sorted(self.flavour.agent_modes))} (now {self.mode})"
            )
        if not self.armed:
            raise AutopilotError(f"{what}: the vehicle disarmed")

    # ---- protocol -----------------------------------------------------------------------
    async def connect(self) -> None:
        o = self.options
        config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        config.system_id, config.component_id = o.system_id, o.component_id
        self._mavsdk = Mavsdk(config)
        await self._mavsdk.add_any_connection(self._endpoint.mavsdk_url())
        system = await self._mavsdk.first_autopilot(o.connect_timeout_s)
        if system is None:
            raise AutopilotError(
                f"no autopilot heartbeat within {o.connect_timeout_s:g} s on {self._endpoint.mavsdk_url()} (MAVSDK)"
            )
        self._sysid = await system.get_system_id()
        if o.target_system is not None and self._sysid != o.target_system:  # MAVSDK picks the first it hears
            raise AutopilotError(
                f"MAVSDK found autopilot system {self._sysid} first, not the pinned system {o.target_system}: "
                "not flying it (use the pymavlink backend to choose among several)"
            )
        self._heartbeat_s = time.monotonic()  # MAVSDK found it by its heartbeat
        self.flavour = PX4 if (await system.autopilot_type()).name == "PX4" else ARDUCOPTER
        tel, direct = TelemetryAsync(system), MavlinkDirectAsync(system)
        self._system, self._param = system, (param := ParamAsync(system))
        self._action, self._direct = ActionAsync(system), direct
        await self._follow(direct.subscribe_message("HEARTBEAT"), self._on_raw, "heartbeat")
        await self._follow(direct.subscribe_message("GLOBAL_POSITION_INT"), self._on_raw, "position")
        await self._follow(tel.subscribe_position(), self._on_position, "telemetry position")
        await self._follow(tel.subscribe_home(), self._on_home, "home")
        await self._follow(tel.subscribe_armed(), lambda a: setattr(self, "armed", bool(a)), "armed")
        await self._follow(tel.subscribe_in_air(), lambda a: setattr(self, "in_air", bool(a)), "in air")
        await self._follow(
            tel.subscribe_battery(),
            lambda b: setattr(self, "battery_pct", b.remaining_percent if math.isfinite(b.remaining_percent) else None),
            "battery",
        )
        await self._follow(tel.subscribe_status_text(), self._on_text, "status text")
        await self._follow(tel.subscribe_attitude_euler(), self._on_attitude, "attitude")
        await tel.set_rate_position(o.telemetry_hz)
        for set_rate, hz in (
            (tel.set_rate_home, 0.5),
            (tel.set_rate_in_air, 2.0),
            (tel.set_rate_landed_state, 2.0),
            (tel.set_rate_battery, 1.0),
            (tel.set_rate_attitude_euler, 10.0),  # the pose at a real camera's exposure
        ):
            try:
                await set_rate(hz)
            except Exception as exc:  # a rate the autopilot refuses is not fatal; the position rate is
                log.warning("MAVSDK %s: %s", getattr(set_rate, "__name__", "set_rate"), exc)
        await self._wait_until(
            lambda: self.custom_mode is not None, timeout_s=o.connect_timeout_s, what="first heartbeat"
        )
        self._status(f"found {self.flavour.name} system {self._sysid} in {self.mode} on {self.url} (MAVSDK)")
        # the parameters once the heartbeat is followed: the link watchdog runs while they are read
        if self.flavour is ARDUCOPTER:
            self.return_profile = await self._arducopter_return(param)
        else:
            values = {name: await self._read_param(param, name) for name in PX4_RETURN_PARAMS}
            self.return_profile = px4_return(values)
            self._status(describe_return(self.return_profile))
        values = await read_failsafe_params(lambda name: self._read_param(param, name), self.flavour.name)
        self.failsafe_findings = judge_failsafes(self.flavour.name, values, agent_system_id=o.system_id)
        self._status("failsafes for a dead agent: " + "; ".join(f.describe() for f in self.failsafe_findings))
        await self._wait_until(
            lambda: self.home is not None and math.isfinite(self.lat_deg),
            timeout_s=o.ready_timeout_s,
            what="waiting for home and position",
        )
        assert self.home is not None
        if self.geo is None:
            assert isinstance(self._placement, AtHome)
            self.geo = self._placement.resolve(*self.home)
        else:  # a field fixed on Earth: the vehicle must be at it
            check_home_near(self.geo, self.home[0], self.home[1], self.options.neighbourhood_m)
        self._status(f"home {self.home[0]:.7f}, {self.home[1]:.7f}, {self.home[2]:.1f} m AMSL")

    def _xy(self) -> tuple[float, float]:
        assert self.geo is not None
        x, y = self.geo.wgs84_to_field(self.lat_deg, self.lon_deg)
        return float(x), float(y)

    async def takeoff(self, alt_m: float) -> None:
        """ArduCopter: GUIDED while disarmed (no mode checks then), arm in it (refused until the EKF
        has a position, which arming in STABILIZE would not wait for), NAV_TAKEOFF. Any failure
        once armed disarms the vehicle on the ground, or lands it, before the error is raised."""
        act, o = self._act(), self.options
        if not alt_m > 0:
            raise AutopilotError(f"takeoff altitude must be > 0 m, got {alt_m}")
        if self.armed and self.in_air:
            await self.goto(*self._xy(), alt_m)
            return
        arducopter = self.flavour is ARDUCOPTER
        if arducopter and self.mode != self.flavour.guided_mode:
            await self._set_mode(self.flavour.guided_mode)
        await act.set_takeoff_altitude(alt_m)
        await self._arm()
        try:
            if arducopter and not self.in_control:
                raise PilotOverrideError(f"takeoff: the vehicle left GUIDED while arming (now {self.mode})")
            await self._do("takeoff", m2.MAV_CMD_NAV_TAKEOFF, act.takeoff)
            takeoff_mode = self.flavour.guided_mode if arducopter else "AUTO_TAKEOFF"
            self.modes.expect(custom_mode=self.flavour.custom_mode(takeoff_mode), armed=False)
            self._status(f"taking off to {alt_m:g} m")
            await self._wait_until(lambda: self.in_control, timeout_s=o.mode_timeout_s, what="takeoff mode")
            await self._wait_until(
                lambda: self.rel_alt_m >= alt_m - o.alt_tolerance_m,
                timeout_s=o.flight_timeout_s,
                what="takeoff",
                check=lambda: self._check_control("takeoff"),
            )
            await self._do("set speed", m2.MAV_CMD_DO_CHANGE_SPEED, lambda: act.set_current_speed(o.speed_m_s))
        except AutopilotError as exc:
            await self._abandon_takeoff(exc)
            raise

    async def _arm(self) -> None:
        act, o = self._act(), self.options
        loop = asyncio.get_running_loop()
        deadline = loop.time() + o.arm_timeout_s
        while not self.armed:
            try:
                await self._do("arm", m2.MAV_CMD_COMPONENT_ARM_DISARM, act.arm)
            except CommandRefusedError as exc:
                if loop.time() + o.arm_retry_s > deadline:
                    raise AutopilotError(f"arming still refused after {o.arm_timeout_s:g} s: {exc}") from exc
                self._status(f"arming refused ({'; '.join(exc.reasons)}); retrying in {o.arm_retry_s:g} s")
                await asyncio.sleep(o.arm_retry_s)
                continue
            await self._wait_until(lambda: self.armed, timeout_s=o.mode_timeout_s, what="arming")

    async def _abandon_takeoff(self, why: AutopilotError) -> None:
        act = self._act()

        async def land() -> None:
            await self._do("land", m2.MAV_CMD_NAV_LAND, act.land)
            self.modes.expect(custom_mode=self.flavour.custom_mode(self.flavour.land_mode), armed=False)

        async def disarm() -> None:
            await self._do("disarm", m2.MAV_CMD_COMPONENT_ARM_DISARM, act.disarm)
            await self._wait_until(lambda: not self.armed, timeout_s=self.options.mode_timeout_s, what="disarm")

        await abandon_takeoff(
            why,
            await self.state(),
            alt_tolerance_m=self.options.alt_tolerance_m,
            land=land,
            disarm=disarm,
            status=self._status,
        )

    async def _read_param(self, param: ParamAsync, name: str) -> float | None:
        """A parameter's value, or None when the autopilot does not answer for it."""
        for get in (param.get_param_float, param.get_param_int):  # ArduPilot has both types
            try:
                async with asyncio.timeout(self.options.command_timeout_s * self.options.command_retries):
                    return float(await get(name))
            except (ParamError, TimeoutError) as exc:
                log.info("MAVSDK parameter %s: %s", name, exc)
        return None

    async def upload_fence(self, fence: Geofence) -> FailsafeFinding:
        """The agent's fence as the autopilot's own, with MAVSDK's geofence plugin (one polygon
        per inclusion or exclusion), downloaded again and compared, and the autopilot's fence
        parameters read with the param plugin."""
        if self._system is None or self._param is None or self.geo is None:
            raise AutopilotError("not connected: call connect() first")
        geofence, param, o = GeofenceAsync(self._system), self._param, self.options
        margin = await self._read_param(param, FENCE_MARGIN_PARAM) if self.flavour is ARDUCOPTER else None
        items = fence_items(fence, self.geo, keep_out_m=keep_out_m(margin))
        polygons, at = [], 0
        while at < len(items):
            run = items[at : at + items[at].vertex_count]
            kind = FenceType.INCLUSION if run[0].command == INCLUSION else FenceType.EXCLUSION
            polygons.append(Polygon([Point(i.lat_e7 / 1e7, i.lon_e7 / 1e7) for i in run], kind))
            at += len(run)
        limit_s = o.command_deadline_s

        async def call(what: str, work: Callable[[], Any]) -> Any:
            try:
                async with asyncio.timeout(limit_s):
                    return await work()
            except GeofenceError as exc:
                raise FenceError(f"MAVSDK {what}: {exc.result.name}") from exc
            except TimeoutError:
                raise FenceTimeoutError(f"MAVSDK {what}: no result within {limit_s:g} s") from None

        async def upload() -> None:
            await call("upload_geofence", lambda: geofence.upload_geofence(GeofenceData(polygons, [])))

        async def download() -> list[FenceItem]:
            data = await call("download_geofence", geofence.download_geofence)
            out: list[FenceItem] = []
            for p in data.polygons:
                command = INCLUSION if p.fence_type == FenceType.INCLUSION else EXCLUSION
                ring = [(q.latitude_deg, q.longitude_deg) for q in p.points]
                out += [FenceItem(command, len(ring), round(lat * 1e7), round(lon * 1e7)) for lat, lon in ring]
            return out

        finding = await fence_finding(
            items,
            upload=upload,
            download=download,
            read_param=lambda name: self._read_param(param, name),
            flavour_name=self.flavour.name,
        )
        self._status(f"fence on the autopilot: {finding.describe()} (MAVSDK)")
        return finding

    async def _arducopter_return(self, param: ParamAsync) -> ReturnProfile:
        """ArduCopter's RTL as its parameters say (``flavour.arducopter_return``)."""
        values = {name: await self._read_param(param, name) for name in ARDUCOPTER_RETURN_PARAMS}
        profile = arducopter_return(values)
        self._status(describe_return(profile))
        return profile

    async def _hold_speed(self) -> None:
        """ArduCopter resets the speed to WPNAV_SPEED when GUIDED starts flying to a position (the
        first waypoint after take-off or after a mode change): set it again then."""
        if self.flavour is not ARDUCOPTER or self._speed_epoch == self._mode_changes:
            return
        act, o = self._act(), self.options
        await self._do("set speed", m2.MAV_CMD_DO_CHANGE_SPEED, lambda: act.set_current_speed(o.speed_m_s))
        self._speed_epoch = self._mode_changes

    async def goto(self, x_m: float, y_m: float, alt_m: float) -> None:
        o = self.options
        self._act()  # connected?
        assert self.geo is not None and self.home is not None
        if not self.link_ok:
            raise LinkLostError(f"goto ({x_m:.1f}, {y_m:.1f}): no heartbeat from the autopilot; nothing sent")
        self._check_control("goto")
        lat, lon = (float(v) for v in self.geo.field_to_wgs84(x_m, y_m))
        amsl_m = self.home[2] + alt_m
        await self._reposition(lat, lon, amsl_m)
        await self._hold_speed()

        def arrived() -> bool:
            x, y = self._xy()
            return math.hypot(x - x_m, y - y_m) <= o.arrival_tolerance_m and abs(self.rel_alt_m - alt_m) <= max(
                o.alt_tolerance_m, self.flavour.arrival_alt_m
            )

        reset_seen = False
        resent_s = -math.inf

        def check() -> None:
            nonlocal reset_seen
            self._check_control("goto")
            fast = self.ground_speed_m_s > SPEED_MARGIN * o.speed_m_s
            if self.flavour is ARDUCOPTER and fast and time.monotonic() - resent_s >= 1.0:
                reset_seen = True  # the autopilot reset its speed without a mode change we saw

        while True:
            await self._wait_until(
                lambda: arrived() or reset_seen,
                timeout_s=o.flight_timeout_s,
                what=f"goto ({x_m:.1f}, {y_m:.1f}, {alt_m:.1f})",
                check=check,
            )
            if not reset_seen:
                break
            log.warning("ground speed %.1f m/s over %.1f m/s: speed sent again", self.ground_speed_m_s, o.speed_m_s)
            reset_seen, resent_s = False, time.monotonic()
            await self._do("set speed", m2.MAV_CMD_DO_CHANGE_SPEED, lambda: self._act().set_current_speed(o.speed_m_s))
        await self._settle()

    async def _settle(self) -> None:
        """Wait (a bounded while) until the vehicle has slowed to ``settle_speed_m_s``, so the frame
        taken next is taken at rest; a lost link or the pilot still ends the wait at once."""
        o = self.options
        try:
            await self._wait_until(
                lambda: self.rest_speed_m_s <= o.settle_speed_m_s,
                timeout_s=o.settle_timeout_s,
                what="settling at the waypoint",
                check=lambda: self._check_control("goto"),
            )
        except WaitTimeoutError as exc:  # still moving: the frame is taken anyway, and the log says so
            log.warning("%s (%.2f m/s)", exc, self.rest_speed_m_s)

    async def _send_direct(self, what: str, message_name: str, fields: dict[str, Any]) -> tuple[int, float]:
        """Send a command message through the mavlink_direct plugin; its COMMAND_ACK's result and
        when it was sent (monotonic s)."""
        if self._direct is None:
            raise AutopilotError("not connected: call connect() first")
        command = MavlinkMessage(
            message_name=message_name,
            system_id=self.options.system_id,
            component_id=self.options.component_id,
            target_system_id=self._sysid,
            target_component_id=m2.MAV_COMP_ID_AUTOPILOT1,
            fields_json=json.dumps(
                {"target_system": self._sysid, "target_component": m2.MAV_COMP_ID_AUTOPILOT1, **fields}
            ),
        )
        since = time.monotonic()
        try:
            async with asyncio.timeout(self.options.command_timeout_s * (self.options.command_retries + 1)):
                ack = await self._direct.send_command(command)
        except TimeoutError as exc:
            raise CommandTimeoutError(f"{what}: no COMMAND_ACK (MAVSDK)") from exc
        except MavlinkDirectError as exc:
            if exc.result in (
                MavlinkDirectResult.TIMEOUT,
                MavlinkDirectResult.NO_SYSTEM,
                MavlinkDirectResult.CONNECTION_ERROR,
            ):
                raise CommandTimeoutError(f"{what}: {exc.result.name} from MAVSDK") from exc
            raise AutopilotError(f"{what}: MAVSDK could not send {message_name}: {exc.result.name}") from exc
        return int(json.loads(ack.fields_json).get("result", m2.MAV_RESULT_FAILED)), since

    async def _set_mode(self, name: str) -> None:
        """MAV_CMD_DO_SET_MODE (COMMAND_LONG through mavlink_direct), confirmed by the HEARTBEAT."""
        p1, p2, p3 = self.flavour.set_mode_params(name)
        fields = {"command": m2.MAV_CMD_DO_SET_MODE, "confirmation": 0, "param1": p1, "param2": p2, "param3": p3}
        fields |= {"param4": 0.0, "param5": 0.0, "param6": 0.0, "param7": 0.0}
        result, since = await self._send_direct(f"mode {name}", "COMMAND_LONG", fields)
        if result != m2.MAV_RESULT_ACCEPTED:
            await asyncio.sleep(0.05)
            reasons = self._reasons_since(since, f"MAV_RESULT {result}")
            raise CommandRefusedError(m2.MAV_CMD_DO_SET_MODE, result, reasons)
        wanted = self.flavour.custom_mode(name)
        self.modes.expect(custom_mode=wanted, armed=False)  # asked for and accepted: believed at its first HEARTBEAT
        await self._wait_until(
            lambda: self.custom_mode == wanted, timeout_s=self.options.mode_timeout_s, what=f"mode {name}"
        )

    async def _reposition(self, lat_deg: float, lon_deg: float, amsl_m: float) -> None:
        """MAV_CMD_DO_REPOSITION (flags per ``flavour.reposition_flags``); a refusal is a ``CommandRefusedError``."""
        flags = reposition_flags(self.flavour, self.modes.latest[0] if self.modes.latest is not None else None)
        fields = {
            # PX4 takes COMMAND_INT only in MAV_FRAME_GLOBAL_INT (MAV_RESULT 9 otherwise); both are AMSL
            "frame": m2.MAV_FRAME_GLOBAL_INT if self.flavour is PX4 else m2.MAV_FRAME_GLOBAL,
            "command": m2.MAV_CMD_DO_REPOSITION,
            "current": 0,
            "autocontinue": 0,
            # ground speed: ArduPilot keeps the one set at takeoff (-1); PX4 resets it to MPC_XY_CRUISE
            # when a reposition switches its mode (5 m/s after the take-off), so each one carries it
            "param1": self.options.speed_m_s if self.flavour is PX4 else -1.0,
            "param2": float(flags),  # MAV_DO_REPOSITION_FLAGS (``flavour.reposition_flags``)
            "param3": 0.0,
            "param4": 0.0,
            "x": round(lat_deg * 1e7),
            "y": round(lon_deg * 1e7),
            "z": amsl_m,
        }
        result, since = await self._send_direct("goto", "COMMAND_INT", fields)
        if result == m2.MAV_RESULT_ACCEPTED:
            return
        # Refused because the pilot switched modes a moment ago? The next heartbeat tells.
        with contextlib.suppress(AutopilotError):
            await self._wait_until(
                lambda: not self.in_control,
                timeout_s=self.options.heartbeat_timeout_s,
                what="mode after a refused goto",
            )
        if not self.in_control:
            raise PilotOverrideError(
                f"goto: refused, the vehicle left {'/'.join(sorted(self.flavour.agent_modes))} (now {self.mode})"
            )
        raise CommandRefusedError(m2.MAV_CMD_DO_REPOSITION, result, self._reasons_since(since, f"MAV_RESULT {result}"))

    @property
    def rest_speed_m_s(self) -> float:
        """The ground speed "at rest" is judged by (``Flavour.rest_from_positions``)."""
        moved = self.track.speed_m_s() if self.flavour.rest_from_positions else None
        return self.ground_speed_m_s if moved is None else moved

    async def state(self) -> VehicleState:
        x, y = self._xy() if self.geo is not None and math.isfinite(self.lat_deg) else (math.nan, math.nan)
        return VehicleState(
            x_m=x,
            y_m=y,
            alt_m=self.rel_alt_m,
            time_s=await self.time_s(),
            armed=self.armed,
            in_air=self.in_air,
            battery_remaining_pct=self.battery_pct,
            mode=self.mode,
            link_ok=self.link_ok,
            in_control=self.in_control,
            telemetry_ok=not self.guard.sustained(time.monotonic()),
            roll_deg=self.roll_deg,
            pitch_deg=self.pitch_deg,
            yaw_deg=field_yaw_deg(self.yaw_deg, self.geo.heading_deg if self.geo is not None else 0.0),
        )

    async def time_s(self) -> float:
        return 0.0 if self.time_boot_ms is None else self.time_boot_ms / 1000.0

    async def charge_compute(self, compute_s: float) -> None:
        """Real time: the vehicle hovered while we computed, and its clock already shows it."""
        if compute_s < 0:
            raise ValueError(f"expected compute_s >= 0, got {compute_s}")

    async def return_to_launch(self) -> None:
        act, o = self._act(), self.options
        if not self.armed:
            return
        if o.finish == "rtl":
            await self._do("return to launch", m2.MAV_CMD_NAV_RETURN_TO_LAUNCH, act.return_to_launch)
        else:
            await self._do("land", m2.MAV_CMD_NAV_LAND, act.land)
        ending = self.flavour.rtl_mode if o.finish == "rtl" else self.flavour.land_mode
        self.modes.expect(custom_mode=self.flavour.custom_mode(ending), armed=False)
        self._status(f"{o.finish.upper()}: returning and landing")
        landing = {self.flavour.rtl_mode, self.flavour.land_mode, "SMART_RTL"}
        await self._wait_until(lambda: self.mode in landing, timeout_s=o.mode_timeout_s, what="landing mode")

        def check() -> None:
            if self.mode not in landing and self.armed:
                raise PilotOverrideError(f"return to launch: the vehicle left {o.finish.upper()} (now {self.mode})")

        await self._wait_until(
            lambda: not self.armed and not self.in_air,
            timeout_s=o.flight_timeout_s,
            what="return to launch",
            check=check,
        )
        seen = self.positions  # one more position report, so that state() shows the touchdown
        with contextlib.suppress(AutopilotError):
            await self._wait_until(lambda: self.positions > seen, timeout_s=o.mode_timeout_s, what="final position")
        self._status("landed and disarmed")

    async def close(self) -> None:
        try:
            await self._followers.close()  # a follower that failed: its error is raised here
        finally:
            if self._mavsdk is not None:
                self._mavsdk.destroy()
                self._mavsdk = None
