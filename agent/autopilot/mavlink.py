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

What both backends do the same way (the waits, the telemetry model, take-off, arrival, the
return) is ``vehicle_link.VehicleLink``'s; this module gives the transport and the commands. The
mission clock is the autopilot's ``time_boot_ms``.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable
from typing import TypedDict

from agent.autopilot.base import AutopilotError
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
from agent.autopilot.failsafe_params import FailsafeFinding
from agent.autopilot.fence_mission import (
    FENCE_MARGIN_PARAM,
    Tries,
    download_fence,
    fence_finding,
    fence_items,
    keep_out_m,
    upload_fence,
)
from agent.autopilot.flavour import ARDUCOPTER, flavour_of, param_value, reposition_flags
from agent.autopilot.link import MavlinkLink
from agent.autopilot.pinning import Pin, choose_autopilot, request_answered
from agent.autopilot.telemetry import PX4_CLOCK_SOURCES
from agent.autopilot.vehicle_link import SPEED_MARGIN, MavlinkOptions, VehicleLink
from agent.geo import AtHome, Geofence, GeoFrame
from agent.tasks import task_scope

__all__ = ["SPEED_MARGIN", "MavlinkAutopilot", "MavlinkOptions"]

log = logging.getLogger(__name__)

POSITION_ONLY_MASK = 0b110111111000  # ignore velocity, acceleration, yaw and yaw rate
STREAMS_HZ = {  # what we ask for, besides GLOBAL_POSITION_INT at telemetry_hz
    m2.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    m2.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    m2.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    m2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    m2.MAVLINK_MSG_ID_ATTITUDE: 10.0,  # the pose at a real camera's exposure
}


class _CommandTries(TypedDict):
    """How long to wait for each COMMAND_ACK, how many times to send a command, and until when."""

    timeout_s: float
    retries: int
    deadline_s: float


class MavlinkAutopilot(VehicleLink):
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
        described = url if url is not None else link.describe()  # type: ignore[union-attr]
        super().__init__(described, placement=placement, options=options, on_status=on_status)
        self._given_link = link
        self.link: MavlinkLink | None = None
        self.target: Target | None = None
        self._setpoint_sent_s = -math.inf  # when the last ArduCopter position target went (loop time)

    # ---- the transport ------------------------------------------------------------------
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

    def _clock_s(self) -> float | None:
        return None if self.link is None else self.link.clock()

    def _kw(self) -> _CommandTries:
        o = self.options
        return {"timeout_s": o.command_timeout_s, "retries": o.command_retries, "deadline_s": o.command_deadline_s}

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
        link.heartbeat_type = self.flavour.heartbeat_type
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
        await self._ready()

    async def _wait_ready(self) -> None:
        """Asking for HOME_POSITION every 2 s meanwhile (ArduCopter sends it once it has one)."""
        link, target = self._require_link()

        async def ask_home() -> None:
            while True:
                try:
                    await request_message(link, target, m2.MAVLINK_MSG_ID_HOME_POSITION, **self._kw())
                except AutopilotError:
                    pass
                await asyncio.sleep(2.0)

        async with task_scope() as tg:
            asker = tg.create_task(ask_home())
            try:
                await super()._wait_ready()
            finally:
                asker.cancel()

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

    # ---- the commands -------------------------------------------------------------------
    async def _command_long(self, command: int, params: tuple[float, ...], *, watch_link: bool = False) -> None:
        """``watch_link``: in flight, a link lost while it waits for its ACK is a ``LinkLostError``."""
        link, target = self._require_link()
        link_ok = (lambda: self.link_ok) if watch_link else None
        await command_long(link, target, command, params, link_ok=link_ok, **self._kw())

    async def _command_mode(self, name: str) -> None:
        await self._command_long(m2.MAV_CMD_DO_SET_MODE, self.flavour.set_mode_params(name))

    async def _command_arm(self) -> None:
        await self._command_long(m2.MAV_CMD_COMPONENT_ARM_DISARM, (1,))
        self.tm.modes.expect(armed=True)

    async def _command_disarm(self) -> None:
        await self._command_long(m2.MAV_CMD_COMPONENT_ARM_DISARM, (0,))

    async def _command_takeoff(self, alt_m: float) -> None:
        px4 = self.flavour is not ARDUCOPTER
        alt_param = self.tm.home_alt_m + alt_m if px4 else alt_m  # PX4: AMSL
        nan = math.nan if px4 else 0.0
        await self._command_long(m2.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, nan, nan, nan, alt_param))

    async def _command_land(self) -> None:
        await self.set_mode(self.flavour.land_mode)

    async def _command_finish(self) -> None:
        rtl = self.options.finish == "rtl"
        if self.flavour is ARDUCOPTER:
            await self.set_mode(self.flavour.rtl_mode if rtl else self.flavour.land_mode)
            return
        await self._command_long(m2.MAV_CMD_NAV_RETURN_TO_LAUNCH if rtl else m2.MAV_CMD_NAV_LAND, (0, 0, 0, math.nan))
        ending = self.flavour.rtl_mode if rtl else self.flavour.land_mode
        self.tm.modes.expect(custom_mode=self.flavour.custom_mode(ending))

    async def _command_speed(self) -> None:
        await self._command_long(m2.MAV_CMD_DO_CHANGE_SPEED, (1, self.options.speed_m_s, -1), watch_link=True)

    async def _command_goto(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        """ArduCopter: a position target (no ACK: repeated by ``_goto_tick``); PX4:
        MAV_CMD_DO_REPOSITION with the change-mode bit while its HEARTBEAT shows Hold."""
        link, target = self._require_link()
        if self.flavour is ARDUCOPTER:
            self._send_setpoint(lat_deg, lon_deg, alt_m)
            return
        latest = self.tm.modes.latest
        flags = reposition_flags(self.flavour, None if latest is None else latest[0])
        await command_int(
            link,
            target,
            m2.MAV_CMD_DO_REPOSITION,
            frame=m2.MAV_FRAME_GLOBAL_INT,
            params=(self.options.speed_m_s, flags, 0, math.nan),  # PX4 resets its speed with a mode change
            x=round(lat_deg * 1e7),
            y=round(lon_deg * 1e7),
            z=self.tm.home_alt_m + alt_m,
            link_ok=lambda: self.link_ok,  # a link lost before the ACK: ridden out, then sent again
            **self._kw(),
        )

    def _goto_tick(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        if self.flavour is not ARDUCOPTER:
            return
        now = asyncio.get_running_loop().time()
        if now - self._setpoint_sent_s >= self.options.setpoint_resend_s:
            self._send_setpoint(lat_deg, lon_deg, alt_m)

    def _send_setpoint(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        link, target = self._require_link()
        self._setpoint_sent_s = asyncio.get_running_loop().time()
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

    async def close(self) -> None:
        if self.link is not None:
            await self.link.close()
