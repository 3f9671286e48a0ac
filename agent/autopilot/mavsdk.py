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
names, link watchdog and ``time_boot_ms`` clock as the pymavlink backend. What both backends do
the same way is ``vehicle_link.VehicleLink``'s; this module gives MAVSDK's transport and commands.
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

from agent.autopilot.base import AutopilotError, PilotOverrideError
from agent.autopilot.codec import mavlink2 as m2
from agent.autopilot.commands import CommandRefusedError, CommandTimeoutError
from agent.autopilot.endpoint import parse_endpoint
from agent.autopilot.failsafe_params import FailsafeFinding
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
from agent.autopilot.flavour import ARDUCOPTER, PX4, reposition_flags
from agent.autopilot.plausibility import Fix
from agent.autopilot.vehicle_link import MavlinkOptions, VehicleLink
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


class MavsdkAutopilot(VehicleLink):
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
        super().__init__(url, placement=placement, options=options, on_status=on_status)
        self._endpoint = parse_endpoint(url)
        self._mavsdk: Mavsdk | None = None
        self._action: ActionAsync | None = None
        self._direct: MavlinkDirectAsync | None = None
        self._system: Any = None
        self._param: ParamAsync | None = None
        self._followers = Background()
        self._texts: deque[tuple[float, str]] = deque(maxlen=64)  # the autopilot's reasons (monotonic s)
        self._sysid = 0
        self._heartbeat_s = -math.inf

    # ---- the transport ------------------------------------------------------------------
    async def _follow(self, stream: AsyncIterator[Any], apply: Callable[[Any], None], name: str) -> None:
        async def run() -> None:
            async for item in stream:
                apply(item)
                self._changed.set()

        await self._followers.start(run(), name=f"MAVSDK {name}")

    async def _heartbeats(self, direct: MavlinkDirectAsync, mav_type: int) -> None:
        """Our HEARTBEAT of ``mav_type`` at 1 Hz through mavlink_direct (MAVSDK sends its own as a
        companion computer): PX4 counts a ground station's towards its data link loss failsafe."""
        fields = json.dumps(
            {
                "type": mav_type,
                "autopilot": m2.MAV_AUTOPILOT_INVALID,
                "base_mode": 0,
                "custom_mode": 0,
                "system_status": m2.MAV_STATE_ACTIVE,
                "mavlink_version": 3,
            }
        )
        message = MavlinkMessage(
            message_name="HEARTBEAT",
            system_id=self.options.system_id,
            component_id=self.options.component_id,
            target_system_id=0,
            target_component_id=0,
            fields_json=fields,
        )
        while True:
            try:
                await direct.send_message(message)
            except MavlinkDirectError as exc:  # a link down now: the next one goes when it is back
                log.debug("MAVSDK heartbeat: %s", exc.result.name)
            await asyncio.sleep(1.0)

    def _on_raw(self, msg: Any) -> None:
        if msg.system_id != self._sysid or msg.component_id != m2.MAV_COMP_ID_AUTOPILOT1:
            return
        fields, tm = json.loads(msg.fields_json), self.tm
        if msg.message_name == "HEARTBEAT":
            self._heartbeat_s = time.monotonic()
            tm.heartbeat(int(fields["custom_mode"]), False)  # debounced (armed: MAVSDK's own)
        elif "time_boot_ms" in fields:
            if self.guard.filter.clock(int(fields["time_boot_ms"]), time.monotonic()) is None:
                tm.time_boot_ms = int(fields["time_boot_ms"])
                if msg.message_name == "GLOBAL_POSITION_INT":
                    tm.ground_speed_m_s = math.hypot(float(fields["vx"]), float(fields["vy"])) / 100.0
                    if int(fields["lat"]) != 0 or int(fields["lon"]) != 0:  # the position with its own time
                        tm.track.add(tm.time_boot_ms, int(fields["lat"]) / 1e7, int(fields["lon"]) / 1e7)

    def _on_position(self, p: Any) -> None:
        tm = self.tm
        if tm.time_boot_ms is not None:  # judged against the autopilot's clock once it is known
            fix = Fix(tm.time_boot_ms, p.latitude_deg, p.longitude_deg, p.relative_altitude_m)
            if self.guard.filter.position(fix, time.monotonic()) is not None:
                return
        tm.lat_deg, tm.lon_deg, tm.rel_alt_m = p.latitude_deg, p.longitude_deg, p.relative_altitude_m
        tm.alt_amsl_m = p.absolute_altitude_m
        tm.positions += 1

    def _on_attitude(self, a: Any) -> None:
        self.tm.roll_deg, self.tm.pitch_deg = float(a.roll_deg), float(a.pitch_deg)
        self.tm.yaw_deg = float(a.yaw_deg) % 360.0

    def _on_home(self, h: Any) -> None:
        if math.isfinite(h.latitude_deg):
            tm = self.tm
            tm.home_lat_deg, tm.home_lon_deg, tm.home_alt_m = h.latitude_deg, h.longitude_deg, h.absolute_altitude_m

    def _on_battery(self, b: Any) -> None:
        self.tm.battery_pct = b.remaining_percent if math.isfinite(b.remaining_percent) else None

    def _on_text(self, t: Any) -> None:
        if t.type.value >= StatusTextType.WARNING.value:  # a reason, not an "EKF3 origin set"
            self._texts.append((time.monotonic(), t.text))
        self._status(f"{self.flavour.name}: {t.text}")

    @property
    def link_ok(self) -> bool:
        return time.monotonic() - self._heartbeat_s <= self.options.heartbeat_timeout_s

    def _clock_s(self) -> float | None:
        return time.monotonic()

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
        self._system, self._param = system, ParamAsync(system)
        self._action, self._direct = ActionAsync(system), direct
        await self._follow(direct.subscribe_message("HEARTBEAT"), self._on_raw, "heartbeat")
        await self._follow(direct.subscribe_message("GLOBAL_POSITION_INT"), self._on_raw, "position")
        await self._follow(tel.subscribe_position(), self._on_position, "telemetry position")
        await self._follow(tel.subscribe_home(), self._on_home, "home")
        await self._follow(tel.subscribe_armed(), lambda a: self.tm.set_armed(bool(a)), "armed")
        await self._follow(tel.subscribe_in_air(), lambda a: self.tm.set_in_air(bool(a)), "in air")
        await self._follow(tel.subscribe_battery(), self._on_battery, "battery")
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
            lambda: self.tm.custom_mode is not None, timeout_s=o.connect_timeout_s, what="first heartbeat"
        )
        self._status(f"found {self.flavour.name} system {self._sysid} in {self.mode} on {self.url} (MAVSDK)")
        if self.flavour.heartbeat_type != m2.MAV_TYPE_ONBOARD_CONTROLLER:  # beside MAVSDK's own heartbeat
            await self._followers.start(self._heartbeats(direct, self.flavour.heartbeat_type), name="MAVSDK heartbeat")
        await self._ready()  # the parameters once the heartbeat is followed: the watchdog runs meanwhile

    async def read_param(self, name: str) -> float | None:
        """A parameter's value, or None when the autopilot does not answer for it."""
        if self._param is None:
            raise AutopilotError("not connected: call connect() first")
        param = self._param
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
        geofence, o = GeofenceAsync(self._system), self.options
        margin = await self.read_param(FENCE_MARGIN_PARAM) if self.flavour is ARDUCOPTER else None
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
            read_param=self.read_param,
            flavour_name=self.flavour.name,
        )
        self._status(f"fence on the autopilot: {finding.describe()} (MAVSDK)")
        return finding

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

    # ---- the commands -------------------------------------------------------------------
    async def _command_mode(self, name: str) -> None:
        """MAV_CMD_DO_SET_MODE (COMMAND_LONG through mavlink_direct)."""
        p1, p2, p3 = self.flavour.set_mode_params(name)
        fields = {"command": m2.MAV_CMD_DO_SET_MODE, "confirmation": 0, "param1": p1, "param2": p2, "param3": p3}
        fields |= {"param4": 0.0, "param5": 0.0, "param6": 0.0, "param7": 0.0}
        result, since = await self._send_direct(f"mode {name}", "COMMAND_LONG", fields)
        if result != m2.MAV_RESULT_ACCEPTED:
            await asyncio.sleep(0.05)
            reasons = self._reasons_since(since, f"MAV_RESULT {result}")
            raise CommandRefusedError(m2.MAV_CMD_DO_SET_MODE, result, reasons)

    async def _command_arm(self) -> None:
        await self._do("arm", m2.MAV_CMD_COMPONENT_ARM_DISARM, self._act().arm)

    async def _command_disarm(self) -> None:
        await self._do("disarm", m2.MAV_CMD_COMPONENT_ARM_DISARM, self._act().disarm)

    async def _command_takeoff(self, alt_m: float) -> None:
        act = self._act()
        await act.set_takeoff_altitude(alt_m)
        await self._do("takeoff", m2.MAV_CMD_NAV_TAKEOFF, act.takeoff)

    async def _command_land(self) -> None:
        await self._do("land", m2.MAV_CMD_NAV_LAND, self._act().land)
        self.tm.modes.expect(custom_mode=self.flavour.custom_mode(self.flavour.land_mode))

    async def _command_finish(self) -> None:
        act = self._act()
        if self.options.finish == "rtl":
            await self._do("return to launch", m2.MAV_CMD_NAV_RETURN_TO_LAUNCH, act.return_to_launch)
            ending = self.flavour.rtl_mode
        else:
            await self._do("land", m2.MAV_CMD_NAV_LAND, act.land)
            ending = self.flavour.land_mode
        self.tm.modes.expect(custom_mode=self.flavour.custom_mode(ending))

    async def _command_speed(self) -> None:
        act, speed_m_s = self._act(), self.options.speed_m_s
        await self._do("set speed", m2.MAV_CMD_DO_CHANGE_SPEED, lambda: act.set_current_speed(speed_m_s))

    async def _command_goto(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        self._act()  # connected?
        await self._reposition(lat_deg, lon_deg, self.tm.home_alt_m + alt_m)

    def _goto_tick(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        """A reposition is acknowledged: nothing to repeat."""

    async def _reposition(self, lat_deg: float, lon_deg: float, amsl_m: float) -> None:
        """MAV_CMD_DO_REPOSITION (flags per ``flavour.reposition_flags``); a refusal is a ``CommandRefusedError``."""
        flags = reposition_flags(self.flavour, self.tm.modes.latest[0] if self.tm.modes.latest is not None else None)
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

    async def close(self) -> None:
        try:
            await self._followers.close()  # a follower that failed: its error is raised here
        finally:
            if self._mavsdk is not None:
                self._mavsdk.destroy()
                self._mavsdk = None
