"""The kinematic vehicle behind a real MAVLink endpoint, behaving like ArduCopter 4.x SITL where
the agent can tell (or like PX4, with ``flavour="px4"``).

What it does as ArduCopter 4.7 SITL does (the defaults are SITL's, measured): HEARTBEAT with
MAV_AUTOPILOT_ARDUPILOTMEGA and Copter custom modes at 1 Hz; no other telemetry until a peer asks
with SET_MESSAGE_INTERVAL (or REQUEST_DATA_STREAM), unless ``default_stream_hz`` is set; home and
position from the EKF origin at ``gps_lock_s`` (20 s); arming refused in every mode with a
``PreArm:`` STATUSTEXT until ``prearm_s`` (23 s), then allowed in STABILIZE but refused in
GUIDED/LOITER/RTL ("Arm: Need Position Estimate") until the EKF uses GPS at ``ekf_gps_s``
(41.5 s), and a switch to those modes while armed refused until then ("requires position"); any
mode while disarmed; NAV_TAKEOFF in GUIDED; SET_POSITION_TARGET_GLOBAL_INT and DO_REPOSITION in
GUIDED, flown as S-curves (WPNAV_ACCEL, PSC_JERK_XY, a 0.5 s response), the first of them
resetting the speed to WPNAV_SPEED; DO_CHANGE_SPEED; RTL (climb to RTL_ALT, an S-curve home at
WPNAV_SPEED with WPNAV_JERK, RTL_LOIT_TIME above home, the descent ending at LAND_SPEED) and
LAND, disarming on touchdown, and disarming after ``disarm_delay_s`` armed on the ground;
COMMAND_ACK for every command, MAV_RESULT_UNSUPPORTED for those it does not know; a battery of
BATT_CAPACITY mAh drained by the current drawn (28 A armed: a 15 % reserve after about 360 s);
time_boot_ms runs ``speedup`` times faster than the wall clock. ``INSTANT_BOOT`` is the settings
for a vehicle ready at boot.

As PX4 (``flavour="px4"``), as PX4 SITL SIH (main of 2026-03) answers, each checked against it:
a COMMAND_INT in any frame but MAV_FRAME_GLOBAL_INT is answered with MAV_RESULT 9 (unsupported
frame); MAV_CMD_DO_REPOSITION without the change-mode bit is answered UNSUPPORTED and flown all
the same in Hold, with it ACCEPTED (entering Hold); integer parameters (the failsafe actions) are
sent bytewise in PARAM_VALUE as MAV_PARAM_TYPE_INT32.

The fence as ArduCopter holds it: the MAVLink mission protocol with ``MAV_MISSION_TYPE_FENCE``
(MISSION_COUNT answered with a MISSION_REQUEST for each item, as ArduCopter 4.7 asks, then a
MISSION_ACK: ERROR for a polygon of fewer than 3 vertices or a vertex count that does not match
its run, UNSUPPORTED for another command), and its read-back (MISSION_REQUEST_LIST, MISSION_COUNT,
MISSION_ITEM_INT for each MISSION_REQUEST_INT in MAV_FRAME_GLOBAL); ``fence`` holds what it stores.

Fault switches for tests: ``drop_link(s)``, ``pilot_mode(name)``, ``refuse(command, ...)``,
``refuse_fence(result)``, ``drop_incoming(type, seq)``, ``corrupt_fence(seq, ...)`` and
``MavlinkVehicleServer.send_raw(garbage)``. ``CopterSim`` holds no I/O: ``handle(msg)`` and
``step(dt_s)`` drive it, and everything it says goes through ``send``.
"""

from __future__ import annotations

import asyncio
import math
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from agent.autopilot.codec import MavlinkCodec, MAVLinkMessage, mavlink2
from agent.autopilot.endpoint import parse_endpoint
from agent.autopilot.flavour import ARDUCOPTER, PX4, Px4Return, px4_return
from agent.autopilot.link import MavlinkLink
from agent.autopilot.transport import MemoryTransport, open_transport
from agent.geo import GeoFrame
from agent.tasks import Background
from sim.vehicle import KinematicVehicle

m2 = mavlink2

# Behaviour of each flight mode the simulator flies.
_BEHAVIOUR = {
    "ardupilot": {
        "GUIDED": "guided",
        "LOITER": "hold",
        "POSHOLD": "hold",
        "ALT_HOLD": "hold",
        "STABILIZE": "hold",
        "BRAKE": "hold",
        "RTL": "rtl",
        "SMART_RTL": "rtl",
        "LAND": "land",
    },
    "px4": {
        "AUTO_LOITER": "guided",
        "AUTO_TAKEOFF": "guided",
        "POSCTL": "hold",
        "ALTCTL": "hold",
        "MANUAL": "hold",
        "STABILIZED": "hold",
        "AUTO_RTL": "rtl",
        "AUTO_LAND": "land",
    },
}
_POSITION_MODES = {"LOITER", "POSHOLD", "POSCTL"}  # besides every guided/rtl mode: need a position once armed
_STREAMS = (
    "GLOBAL_POSITION_INT",
    "HOME_POSITION",
    "SYS_STATUS",
    "BATTERY_STATUS",
    "EXTENDED_SYS_STATE",
    "SYSTEM_TIME",
    "ATTITUDE",
)
_STREAM_IDS = {getattr(m2, f"MAVLINK_MSG_ID_{n}"): n for n in _STREAMS}
_MISSION_MESSAGES = frozenset({"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT",
                               "MISSION_REQUEST", "MISSION_ACK"})  # fmt: skip
_FENCE_VERTICES = (m2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, m2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION)
PX4_UNSUPPORTED_MAV_FRAME = 9  # MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME, newer than the dialect
PX4_INT_PARAMS = frozenset({"NAV_DLL_ACT", "COM_OBL_RC_ACT", "COM_LOW_BAT_ACT", "GF_ACTION"})  # INT32 on PX4
FORCE_MAGIC = 21196  # param2 of COMPONENT_ARM_DISARM that skips checks
# The failsafes that cover a dead companion computer, set as a careful operator sets them
# (``agent.autopilot.failsafe_params``); SimSettings.failsafe_params replaces them. The fence:
# FENCE_TYPE 7 (max altitude, circle, polygon), FENCE_ACTION 1 (RTL) and FENCE_MARGIN 2 m are
# ArduCopter 4.7 SITL's defaults; FENCE_ENABLE is 0 there, 1 here.
FAILSAFE_PARAMS = {
    "ardupilot": {"FS_GCS_ENABLE": 1.0, "MAV_GCS_SYSID": 1.0, "FS_OPTIONS": 0.0, "BATT_FS_LOW_ACT": 2.0,
                  "BATT_FS_CRT_ACT": 1.0, "FENCE_ENABLE": 1.0, "FENCE_ACTION": 1.0, "FENCE_TYPE": 7.0,
                  "FENCE_MARGIN": 2.0},
    "px4": {"NAV_DLL_ACT": 2.0, "COM_OBL_RC_ACT": 2.0, "COM_OF_LOSS_T": 1.0, "COM_LOW_BAT_ACT": 3.0, "GF_ACTION": 3.0},
}  # fmt: skip


@dataclass
class SimSettings:
    """Everything a user or test may tune. Times are in vehicle seconds."""

    home_lat_deg: float = -35.363262  # ArduPilot SITL's default home (CMAC)
    home_lon_deg: float = 149.165237
    home_alt_m: float = 584.0  # AMSL
    start_xy_m: tuple[float, float] = (0.0, 0.0)  # east/north of home where the vehicle boots
    speed_m_s: float = 2.0  # the horizontal speed until a command sets one
    wpnav_speed_m_s: float = 10.0  # ArduCopter's WPNAV_SPEED: what GUIDED's position control resets the speed to
    wpnav_accel_m_s2: float = 2.5  # WPNAV_ACCEL: every horizontal move accelerates at up to this
    wpnav_jerk_m_s3: float = 1.0  # WPNAV_JERK: the jerk of RTL's S-curve home
    psc_jerk_xy_m_s3: float = 5.0  # PSC_JERK_XY: the jerk of GUIDED's moves to a position target
    response_s: float = 0.5  # a GUIDED target starts the vehicle moving this much later
    scurve: bool = True  # False: GUIDED moves at constant speed, as the in-process simulator's vehicle flies
    attitude: bool = True  # False: no ATTITUDE stream (an autopilot that does not report it)
    climb_m_s: float = 1.0
    rtl_alt_m: float = 15.0  # ArduCopter RTL_ALT default
    rtl_loiter_s: float = 5.0  # ArduCopter RTL_LOIT_TIME default: the hover above home before the descent
    land_speed_m_s: float = 0.5  # ArduCopter LAND_SPEED default: the last part of the descent
    gps_lock_s: float = 20.0  # EKF origin set: home and positions from then on (SITL: 20 s after boot)
    prearm_s: float = 23.0  # arming refused in every mode until then (SITL: "Gyros inconsistent" to ~23 s)
    prearm_reason: str = "PreArm: Gyros inconsistent"
    ekf_gps_s: float = 41.5  # EKF using GPS: the position estimate that arming in GUIDED needs (SITL: ~41 s)
    disarm_delay_s: float = 10.0
    battery_mah: float = 3300.0  # BATT_CAPACITY, SITL's default battery
    current_armed_a: float = 28.0  # SITL's quad draws 12 % of 3300 mAh in 50 s of flight
    current_idle_a: float = 0.5
    default_stream_hz: float = 0.0
    flavour: str = "ardupilot"
    system_id: int = 1
    component_id: int = 1
    failsafe_params: dict[str, float] | None = None  # None: FAILSAFE_PARAMS of the flavour


# The settings for a vehicle ready at boot (no pre-arm wait, a position at once):
INSTANT_BOOT: dict[str, Any] = {"gps_lock_s": 0.0, "prearm_s": 0.0, "ekf_gps_s": 0.0}


@dataclass
class _Refusal:
    result: int
    reason: str
    times: int | None


class CopterSim:
    """The vehicle's state machine. ``send`` receives every message it emits."""

    def __init__(self, settings: SimSettings, send: Callable[[MAVLinkMessage], None]) -> None:
        if settings.flavour not in _BEHAVIOUR:
            raise ValueError(f"expected flavour 'ardupilot' or 'px4', got {settings.flavour!r}")
        self.s = settings
        self.flavour = PX4 if settings.flavour == "px4" else ARDUCOPTER
        self._behaviour = _BEHAVIOUR[settings.flavour]
        self._send_out = send
        self.mav = m2.MAVLink(None, srcSystem=settings.system_id, srcComponent=settings.component_id)
        self.geo = GeoFrame(settings.home_lat_deg, settings.home_lon_deg, settings.home_alt_m)
        self.vehicle = KinematicVehicle(settings.start_xy_m, settings.speed_m_s, settings.climb_m_s)
        self._guided_kinematics()
        self.boot_s = 0.0
        self.armed = False
        self.mode = "STABILIZE" if settings.flavour == "ardupilot" else "POSCTL"
        self.home_set = False
        self.rtl_phase = ""
        self.px4_takeoff_alt_m = 2.5  # PX4's MIS_TAKEOFF_ALT default
        self.px4_cruise_m_s = 5.0  # PX4's MPC_XY_CRUISE default: the speed of its return
        self._touchdown_s: float | None = None  # PX4: when the descent reached the ground (its land detector)
        self.position_control = False  # ArduCopter GUIDED: flying a position target (the speed was reset)
        self._loiter_until_s = 0.0
        self.battery_used_mah = 0.0
        self._ekf_said = ""  # the EKF news told so far
        self.drop_until_s = -1.0
        self.commands_seen: list[tuple[str, int]] = []  # (message type, command or 0), for tests
        self.setpoints: list[tuple[float, float, float]] = []  # every goto target accepted (east, north, alt)
        self._intervals: dict[int, float] = {}
        self._due: dict[int, float] = {}
        self._next_heartbeat_s = 0.0
        self.peer_heartbeat_types: set[int] = set()  # the MAV_TYPEs of the heartbeats heard
        self._on_ground_since_s = 0.0
        self._refusals: dict[int, _Refusal] = {}
        self._late: dict[int, int] = {}  # commands that come after the disarm timer, times left
        self.fence: list[tuple[int, float, int, int]] = []  # the fence held: (command, param1, lat e7, lon e7)
        self._fence_upload: list[tuple[int, float, int, int] | None] | None = None
        self._fence_refusal: int | None = None
        self._fence_corruptions: dict[int, tuple[int, int]] = {}
        self._drops: list[list[Any]] = []  # [message type, seq or None, times left]
        self.mission_seen: list[tuple[str, int]] = []  # (message type, seq or count), the fence protocol's
        self._last_xyz = self.vehicle.position_m
        self._vel = (0.0, 0.0, 0.0)
        self._yaw_rad = 0.0  # the nose: along the last move (ArduCopter's WP_YAW_BEHAVIOR faces the target)
        self._pitch_rad = 0.0  # nose down while accelerating forward
        if settings.default_stream_hz > 0:
            for mid in _STREAM_IDS:
                self._intervals[mid] = 1.0 / settings.default_stream_hz

    # ---- fault switches -----------------------------------------------------------------
    def drop_link(self, duration_s: float) -> None:
        """Say nothing and hear nothing for ``duration_s`` vehicle seconds."""
        self.drop_until_s = self.boot_s + duration_s

    def pilot_mode(self, name: str) -> None:
        """Switch mode as a pilot's RC switch would: no checks, no ACK."""
        self._enter_mode(self.flavour.mode_name(self.flavour.custom_mode(name)))

    def refuse(
        self, command: int, result: int = m2.MAV_RESULT_DENIED, reason: str = "", times: int | None = None
    ) -> None:
        """Answer ``command`` with ``result`` (and a STATUSTEXT ``reason``), ``times`` times or for ever."""
        self._refusals[command] = _Refusal(result, reason, times)

    def arrive_late(self, command: int, times: int = 1) -> None:
        """The next ``times`` ``command``s arrive after the timer that disarms a vehicle armed on the
        ground (``disarm_delay_s``) has run out, as from an agent slower than the autopilot: a
        vehicle armed on the ground disarms before it handles them."""
        self._late[command] = self._late.get(command, 0) + times

    def refuse_fence(self, result: int | None = m2.MAV_MISSION_NO_SPACE) -> None:
        """Answer every fence upload's MISSION_COUNT with a MISSION_ACK of ``result`` (None: accept)."""
        self._fence_refusal = result

    def drop_incoming(self, message_type: str, seq: int | None = None, times: int = 1) -> None:
        """Lose the next ``times`` fence-protocol messages of ``message_type`` (with ``seq``, if given)."""
        self._drops.append([message_type, seq, times])

    def corrupt_fence(self, seq: int, dlat_e7: int = 1, dlon_e7: int = 0) -> None:
        """Store fence item ``seq`` moved by these many 1e-7 degrees (an autopilot that loses precision)."""
        self._fence_corruptions[seq] = (dlat_e7, dlon_e7)

    # ---- state --------------------------------------------------------------------------
    @property
    def link_up(self) -> bool:
        return self.boot_s >= self.drop_until_s

    @property
    def alt_m(self) -> float:
        return self.vehicle.alt_m

    @property
    def in_air(self) -> bool:
        return self.vehicle.alt_m > 0.05 or (
            self.vehicle.target is not None and self.vehicle.target[2] > 0.05 and self.armed
        )

    @property
    def position_ok(self) -> bool:
        """The EKF has an origin: home and positions are reported."""
        return self.boot_s >= self.s.gps_lock_s

    @property
    def position_estimate(self) -> bool:
        """The EKF uses GPS: what arming in, or switching to, a position mode needs."""
        return self.boot_s >= max(self.s.gps_lock_s, self.s.ekf_gps_s)

    @property
    def current_a(self) -> float:
        return self.s.current_armed_a if self.armed else self.s.current_idle_a

    @property
    def battery_pct(self) -> float:
        return max(0.0, 100.0 * (1.0 - self.battery_used_mah / self.s.battery_mah))

    def behaviour(self) -> str:
        return self._behaviour.get(self.mode, "hold")

    def _send(self, msg: MAVLinkMessage) -> None:
        if self.link_up:
            self._send_out(msg)

    def statustext(self, severity: int, text: str) -> None:
        self._send(self.mav.statustext_encode(severity, text.encode()[:50]))

    # ---- time ---------------------------------------------------------------------------
    def step(self, dt_s: float) -> None:
        """Let ``dt_s`` vehicle seconds pass: fly, land, drain, and stream what is due."""
        if dt_s <= 0:
            return
        self.boot_s += dt_s
        self.battery_used_mah += self.current_a * dt_s / 3.6
        if not self.home_set and self.position_ok:
            self.home_set = True
        if self.flavour is ARDUCOPTER:
            self._ekf_news()
        self._fly(dt_s)
        x, y, z = self.vehicle.position_m
        before = self._vel
        self._vel = tuple((a - b) / dt_s for a, b in zip((x, y, z), self._last_xyz))  # type: ignore[assignment]
        self._last_xyz = (x, y, z)
        if math.hypot(self._vel[0], self._vel[1]) > 0.1:
            self._yaw_rad = math.atan2(self._vel[0], self._vel[1]) % (2 * math.pi)  # clockwise from north
        forward_m_s2 = (
            (self._vel[0] - before[0]) * math.sin(self._yaw_rad) + (self._vel[1] - before[1]) * math.cos(self._yaw_rad)
        ) / dt_s
        self._pitch_rad = -math.atan2(forward_m_s2, 9.81)
        self._stream()

    def _ekf_news(self) -> None:
        """The INFO texts ArduCopter sends as its EKF comes up."""
        for stage, ready in (("origin", self.position_ok), ("gps", self.position_estimate)):
            if ready and stage not in self._ekf_said:
                self._ekf_said += stage + " "
                for imu in (0, 1):
                    what = "origin set" if stage == "origin" else "is using GPS"
                    self.statustext(m2.MAV_SEVERITY_INFO, f"EKF3 IMU{imu} {what}")

    def _fly(self, dt_s: float) -> None:
        v, b = self.vehicle, self.behaviour()
        if not self.armed:
            v.target = None
        elif b == "rtl":
            self._rtl_step()
        landing = b == "land" or (b == "rtl" and self.rtl_phase == "descend")
        arducopter = self.flavour is ARDUCOPTER
        v.climb_m_s = self.s.land_speed_m_s if landing and arducopter else self.s.climb_m_s
        if landing and not arducopter:  # PX4's landing speed by altitude (MPC_LAND_ALT1/2)
            v.climb_m_s = self.px4_return.landing_speed_m_s(v.alt_m)
        v.advance(dt_s)
        if self.flavour is PX4 and self.mode == "AUTO_TAKEOFF" and v.at_target:
            self.mode = "AUTO_LOITER"
        down = self.armed and b in ("land", "rtl") and v.alt_m <= 0.0 and v.at_target
        if down and self.rtl_phase in ("", "descend"):
            if arducopter:
                self._disarm("Land complete")
            elif self._touchdown_s is None:
                self._touchdown_s = self.boot_s
            elif self.boot_s - self._touchdown_s >= self.px4_return.settle_s:  # its land detector, COM_DISARM_LAND
                self._disarm("Disarmed by landing")
        if self.armed and not self.in_air:
            if self.boot_s - self._on_ground_since_s >= self.s.disarm_delay_s:
                self._disarm("Disarming: not flying")
        else:
            self._on_ground_since_s = self.boot_s

    def _rtl_step(self) -> None:
        v = self.vehicle
        hx, hy = self.s.start_xy_m
        if self.rtl_phase == "climb" and v.at_target:
            self.rtl_phase = "return"
            if self.flavour is ARDUCOPTER:  # RTL flies its S-curve home with WPNAV_ACCEL and WPNAV_JERK
                v.accel_m_s2, v.jerk_m_s3 = self.s.wpnav_accel_m_s2, self.s.wpnav_jerk_m_s3
            else:  # PX4: home at MPC_XY_CRUISE, not the speed the mission set
                v.speed_m_s = self.px4_return.speed_m_s or v.speed_m_s
            v.set_target(hx, hy, v.alt_m)
        elif self.rtl_phase == "return" and v.at_target:
            self.rtl_phase = "loiter"
            self._loiter_until_s = self.boot_s + (self.s.rtl_loiter_s if self.flavour is ARDUCOPTER else 0.0)
        elif self.rtl_phase == "loiter" and self.boot_s >= self._loiter_until_s:
            self.rtl_phase = "descend"
            v.set_target(hx, hy, 0.0)

    def _guided_kinematics(self) -> None:
        """ArduCopter's position controller: S-curves with WPNAV_ACCEL and PSC_JERK_XY, begun
        ``response_s`` after the target (PX4, or ``scurve`` off: constant speed)."""
        v, s = self.vehicle, self.s
        if self.flavour is ARDUCOPTER and s.scurve:
            v.accel_m_s2, v.jerk_m_s3, v.response_s = s.wpnav_accel_m_s2, s.psc_jerk_xy_m_s3, s.response_s
        else:
            v.accel_m_s2, v.jerk_m_s3, v.response_s = None, None, 0.0

    @property
    def px4_return(self) -> Px4Return:
        """PX4's return as the parameters this vehicle answers say, and as it flies it."""
        return px4_return({name: get() for name, (get, _) in self._params().items()})

    def _disarm(self, why: str) -> None:
        self._touchdown_s = None
        self.armed = False
        self.vehicle.target = None
        self.rtl_phase = ""
        self.statustext(m2.MAV_SEVERITY_INFO, why)

    def _enter_mode(self, name: str) -> None:
        self.mode = name
        self.position_control = False
        v, b = self.vehicle, self._behaviour.get(name, "hold")
        self._guided_kinematics()
        self.rtl_phase = ""
        if not self.armed:
            return
        if b in ("guided", "hold"):
            v.set_target(*v.position_m)  # stop where we are
        elif b == "land":
            v.set_target(v.x_m, v.y_m, 0.0)
        elif b == "rtl":
            self.rtl_phase = "climb"
            if self.flavour is ARDUCOPTER:  # RTL_SPEED 0: WPNAV_SPEED
                v.speed_m_s = self.s.wpnav_speed_m_s
            if self.flavour is ARDUCOPTER:
                v.set_target(v.x_m, v.y_m, max(v.alt_m, self.s.rtl_alt_m))
            else:  # PX4: RTL_RETURN_ALT, or its cone near home (``flavour.Px4Return``)
                d_m = math.hypot(v.x_m - self.s.start_xy_m[0], v.y_m - self.s.start_xy_m[1])
                v.set_target(v.x_m, v.y_m, self.px4_return.return_alt_m(d_m, v.alt_m))

    # ---- telemetry ----------------------------------------------------------------------
    def _stream(self) -> None:
        if self.boot_s >= self._next_heartbeat_s:
            self._next_heartbeat_s = self.boot_s + 1.0
            self._send(self.heartbeat())
        for mid, interval_s in list(self._intervals.items()):
            if self.boot_s >= self._due.get(mid, 0.0):
                self._due[mid] = self.boot_s + interval_s
                msg = self.telemetry(_STREAM_IDS[mid])
                if msg is not None:
                    self._send(msg)

    def heartbeat(self) -> MAVLinkMessage:
        base = m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | m2.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.behaviour() == "guided":
            base |= m2.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= m2.MAV_MODE_FLAG_SAFETY_ARMED
        status = m2.MAV_STATE_ACTIVE if self.armed else m2.MAV_STATE_STANDBY
        return self.mav.heartbeat_encode(
            m2.MAV_TYPE_QUADROTOR, self.flavour.autopilot_type, base, self.flavour.custom_mode(self.mode), status
        )

    def telemetry(self, name: str) -> MAVLinkMessage | None:
        """One message of a streamed kind, or None when there is nothing to say yet."""
        ms = round(self.boot_s * 1000) & 0xFFFFFFFF
        if name == "GLOBAL_POSITION_INT":
            if not self.position_ok:  # as ArduCopter streams it before the EKF has an origin
                return self.mav.global_position_int_encode(ms, 0, 0, 0, 0, 0, 0, 0, 65535)
            x, y, z = self.vehicle.position_m
            lat, lon = self.geo.field_to_wgs84(x, y)
            vx, vy, vz = self._vel
            hdg = int(math.degrees(math.atan2(vx, vy)) % 360 * 100) if math.hypot(vx, vy) > 0.1 else 65535
            return self.mav.global_position_int_encode(
                ms,
                round(float(lat) * 1e7),
                round(float(lon) * 1e7),
                round((self.s.home_alt_m + z) * 1000),
                round(z * 1000),
                round(vy * 100),
                round(vx * 100),
                round(-vz * 100),
                hdg,
            )
        if name == "HOME_POSITION":
            if not self.home_set:
                return None
            lat, lon = self.geo.field_to_wgs84(*self.s.start_xy_m)
            return self.mav.home_position_encode(
                round(float(lat) * 1e7),
                round(float(lon) * 1e7),
                round(self.s.home_alt_m * 1000),
                0,
                0,
                0,
                [1, 0, 0, 0],
                0,
                0,
                0,
                int(self.boot_s * 1e6),
            )
        pct = self.battery_pct
        volt_mv = round(12600 - 2100 * (1 - pct / 100))
        current_ca = round(self.current_a * 100)
        if name == "SYS_STATUS":
            return self.mav.sys_status_encode(0, 0, 0, 100, volt_mv, current_ca, round(pct), 0, 0, 0, 0, 0, 0)
        if name == "BATTERY_STATUS":
            cells = [volt_mv] + [65535] * 9
            used_mah = round(self.battery_used_mah)
            return self.mav.battery_status_encode(0, 0, 0, 2500, cells, current_ca, used_mah, -1, round(pct))
        if name == "EXTENDED_SYS_STATE":
            return self.mav.extended_sys_state_encode(m2.MAV_VTOL_STATE_UNDEFINED, self.landed_state())
        if name == "ATTITUDE":
            return self.mav.attitude_encode(
                ms, 0.0, self._pitch_rad, self._yaw_rad - 2 * math.pi * (self._yaw_rad > math.pi), 0, 0, 0
            )
        return self.mav.system_time_encode(0, ms)  # SYSTEM_TIME

    def landed_state(self) -> int:
        if not self.in_air:
            return m2.MAV_LANDED_STATE_ON_GROUND
        target = self.vehicle.target
        if (
            target is not None
            and target[2] < self.vehicle.alt_m
            and self.behaviour() in ("land", "rtl")
            and self.rtl_phase != "climb"
        ):
            return m2.MAV_LANDED_STATE_LANDING
        if target is not None and target[2] > self.vehicle.alt_m and self.vehicle.alt_m < 1.0:
            return m2.MAV_LANDED_STATE_TAKEOFF
        return m2.MAV_LANDED_STATE_IN_AIR

    # ---- incoming -----------------------------------------------------------------------
    def handle(self, msg: MAVLinkMessage) -> None:
        """React to one message from a peer (ignored while the link is dropped)."""
        if not self.link_up:
            return
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            self.peer_heartbeat_types.add(int(msg.type))
        elif mtype in ("COMMAND_LONG", "COMMAND_INT"):
            self.commands_seen.append((mtype, int(msg.command)))
            result = self._command(msg)
            self._send(
                self.mav.command_ack_encode(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
            )
        elif mtype == "SET_MODE":
            self.commands_seen.append((mtype, 0))
            result = self._set_mode(self.flavour.mode_name(int(msg.custom_mode)))
            self._send(
                self.mav.command_ack_encode(
                    m2.MAVLINK_MSG_ID_SET_MODE, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
                )
            )
        elif mtype == "SET_POSITION_TARGET_GLOBAL_INT":
            self.commands_seen.append((mtype, 0))
            self._position_target(msg)
        elif mtype == "REQUEST_DATA_STREAM":
            rate = float(msg.req_message_rate) if msg.start_stop else 0.0
            for mid in _STREAM_IDS:
                self._set_interval(mid, 1.0 / rate if rate > 0 else -1.0)
        elif mtype in ("PARAM_REQUEST_READ", "PARAM_SET", "PARAM_REQUEST_LIST"):
            self._param(msg)
        elif mtype in _MISSION_MESSAGES and getattr(msg, "mission_type", 0) == m2.MAV_MISSION_TYPE_FENCE:
            self._fence_message(msg)

    def _command(self, msg: MAVLinkMessage) -> int:
        cmd = int(msg.command)
        if self._late.get(cmd, 0) > 0:
            self._late[cmd] -= 1
            if self.armed and not self.in_air:
                self._disarm("Disarming: not flying")
        refusal = self._refusals.get(cmd)
        if refusal is not None:
            if refusal.times is not None:
                refusal.times -= 1
                if refusal.times <= 0:
                    del self._refusals[cmd]
            if refusal.reason:
                self.statustext(m2.MAV_SEVERITY_CRITICAL, refusal.reason)
            return refusal.result
        p = [float(getattr(msg, f"param{i}")) for i in range(1, 5)]
        if msg.get_type() == "COMMAND_LONG":
            p += [float(msg.param5), float(msg.param6), float(msg.param7)]
            lat, lon, alt, frame = p[4], p[5], p[6], m2.MAV_FRAME_GLOBAL_RELATIVE_ALT
        else:
            lat, lon, alt, frame = msg.x / 1e7, msg.y / 1e7, float(msg.z), int(msg.frame)
            p += [lat, lon, alt]
            if self.flavour is PX4 and frame != m2.MAV_FRAME_GLOBAL_INT:
                return PX4_UNSUPPORTED_MAV_FRAME  # PX4: "frame invalid for command"
        if cmd == m2.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm(p[0] == 1.0, p[1] == FORCE_MAGIC)
        if cmd == m2.MAV_CMD_DO_SET_MODE:
            if not int(p[0]) & m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return m2.MAV_RESULT_DENIED
            return self._set_mode(self.flavour.mode_name(self.flavour.mode_from_set_mode_params(p[1], p[2])))
        if cmd == m2.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff(p[6])
        if cmd == m2.MAV_CMD_DO_CHANGE_SPEED:
            if p[1] > 0:
                self.vehicle.speed_m_s = p[1]
                return m2.MAV_RESULT_ACCEPTED
            return m2.MAV_RESULT_ACCEPTED if p[1] == -1 else m2.MAV_RESULT_FAILED
        if cmd == m2.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self._set_mode(self.flavour.rtl_mode)
        if cmd == m2.MAV_CMD_NAV_LAND:
            return self._set_mode(self.flavour.land_mode)
        if cmd == m2.MAV_CMD_DO_REPOSITION:
            result = self._reposition(lat, lon, alt, frame, int(p[1]) & m2.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE)
            if self.flavour is PX4 and p[0] > 0 and result in (m2.MAV_RESULT_ACCEPTED, m2.MAV_RESULT_UNSUPPORTED):
                self.vehicle.speed_m_s = p[0]  # PX4 flies a reposition at its ground speed (param1)
            return result
        if cmd == m2.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(int(p[0]), p[1] / 1e6 if p[1] > 0 else p[1])
        if cmd == m2.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(int(p[0]))
        if cmd == m2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self._request_message(m2.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        return m2.MAV_RESULT_UNSUPPORTED

    def _arm(self, arm: bool, force: bool) -> int:
        if not arm:
            if self.in_air and not force:
                return m2.MAV_RESULT_FAILED
            if self.armed:
                self._disarm("Disarming motors")
            return m2.MAV_RESULT_ACCEPTED
        if self.armed:
            return m2.MAV_RESULT_ACCEPTED
        if not force and self.boot_s < self.s.prearm_s:
            self.statustext(m2.MAV_SEVERITY_CRITICAL, self.s.prearm_reason)
            return m2.MAV_RESULT_FAILED
        if not force and self._needs_position(self.mode) and not self.position_estimate:
            self.statustext(m2.MAV_SEVERITY_CRITICAL, "Arm: Need Position Estimate")
            return m2.MAV_RESULT_FAILED
        if not force and self.behaviour() in ("rtl", "land"):
            self.statustext(m2.MAV_SEVERITY_CRITICAL, "Arm: Mode not armable")
            return m2.MAV_RESULT_FAILED
        self.armed = True
        self._on_ground_since_s = self.boot_s
        self.vehicle.set_target(*self.vehicle.position_m)
        return m2.MAV_RESULT_ACCEPTED

    def _set_mode(self, name: str) -> int:
        if name not in self._behaviour:
            self.statustext(m2.MAV_SEVERITY_WARNING, f"Mode change to {name} failed: not in this simulator")
            return m2.MAV_RESULT_FAILED
        if self.armed and self._needs_position(name) and not self.position_estimate:
            self.statustext(m2.MAV_SEVERITY_WARNING, f"Mode change to {name} failed: requires position")
            return m2.MAV_RESULT_FAILED
        if name != self.mode:
            self._enter_mode(name)
        return m2.MAV_RESULT_ACCEPTED

    def _needs_position(self, mode: str) -> bool:
        return self._behaviour.get(mode) in ("guided", "rtl") or mode in _POSITION_MODES

    def _takeoff(self, alt_param: float) -> int:
        px4 = self.flavour is PX4
        if (
            not self.armed
            or self.in_air
            or (not px4 and self.behaviour() != "guided")
            or (px4 and self.behaviour() in ("rtl", "land"))
        ):
            return m2.MAV_RESULT_FAILED
        if px4:  # PX4 takes AMSL, and NaN means its MIS_TAKEOFF_ALT
            alt_m = alt_param - self.s.home_alt_m if math.isfinite(alt_param) else self.px4_takeoff_alt_m
        else:
            alt_m = alt_param
        if not alt_m > 0:
            return m2.MAV_RESULT_FAILED
        if px4:
            self.mode = "AUTO_TAKEOFF"
        self.vehicle.set_target(self.vehicle.x_m, self.vehicle.y_m, alt_m)
        return m2.MAV_RESULT_ACCEPTED

    def _local(self, lat: float, lon: float, alt: float, frame: int) -> tuple[float, float, float]:
        x, y = self.geo.wgs84_to_field(lat, lon)
        if frame in (m2.MAV_FRAME_GLOBAL, m2.MAV_FRAME_GLOBAL_INT):
            alt -= self.s.home_alt_m
        return float(x), float(y), alt if math.isfinite(alt) else self.vehicle.alt_m

    def _reposition(self, lat: float, lon: float, alt: float, frame: int, change_mode: int) -> int:
        if not (self.armed and self.in_air and self.position_ok):
            return m2.MAV_RESULT_FAILED
        if self.behaviour() != "guided" and not change_mode:
            return m2.MAV_RESULT_UNSUPPORTED if self.flavour is PX4 else m2.MAV_RESULT_DENIED
        # PX4's commander answers a reposition without the change-mode bit UNSUPPORTED, and its
        # navigator flies it all the same when the vehicle is in Hold
        result = m2.MAV_RESULT_UNSUPPORTED if self.flavour is PX4 and not change_mode else m2.MAV_RESULT_ACCEPTED
        if self.mode != self.flavour.guided_mode:
            self._enter_mode(self.flavour.guided_mode)  # PX4 flies repositions in Hold, ends a takeoff too
        self._enter_position_control()
        target = self._local(lat, lon, alt, frame)
        self.setpoints.append(target)
        self.vehicle.set_target(*target)
        return result

    def _position_target(self, msg: MAVLinkMessage) -> None:
        pos_ignored = (
            m2.POSITION_TARGET_TYPEMASK_X_IGNORE
            | m2.POSITION_TARGET_TYPEMASK_Y_IGNORE
            | m2.POSITION_TARGET_TYPEMASK_Z_IGNORE
        )
        if self.flavour is PX4 or self.behaviour() != "guided" or not self.armed or not self.in_air:
            return  # ArduCopter ignores position targets outside GUIDED
        if int(msg.type_mask) & pos_ignored:
            return
        target = self._local(msg.lat_int / 1e7, msg.lon_int / 1e7, float(msg.alt), int(msg.coordinate_frame))
        self._enter_position_control()
        self.setpoints.append(target)
        self.vehicle.set_target(*target)

    def _enter_position_control(self) -> None:
        """ArduCopter's first position target (or reposition) in GUIDED starts its position
        controller, which resets the speed to WPNAV_SPEED: a DO_CHANGE_SPEED sent before is lost."""
        if self.flavour is ARDUCOPTER and not self.position_control:
            self.position_control = True
            self.vehicle.speed_m_s = self.s.wpnav_speed_m_s

    def _set_interval(self, message_id: int, interval_s: float) -> int:
        if message_id not in _STREAM_IDS or (message_id == m2.MAVLINK_MSG_ID_ATTITUDE and not self.s.attitude):
            return m2.MAV_RESULT_FAILED
        if interval_s < 0:
            self._intervals.pop(message_id, None)
        else:
            self._intervals[message_id] = interval_s if interval_s > 0 else 1.0  # 0: "default rate"
            self._due[message_id] = self.boot_s
        return m2.MAV_RESULT_ACCEPTED

    def _request_message(self, message_id: int) -> int:
        if message_id == m2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = (
                m2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | m2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | m2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                | m2.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            )
            self._send(self.mav.autopilot_version_encode(caps, 0x04050000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1))
            return m2.MAV_RESULT_ACCEPTED
        name = _STREAM_IDS.get(message_id)
        msg = self.telemetry(name) if name else None
        if msg is None:
            return m2.MAV_RESULT_FAILED
        self._send(msg)
        return m2.MAV_RESULT_ACCEPTED

    # ---- parameters (the few that matter to a mission) ---------------------------------
    def _params(self) -> dict[str, tuple[Callable[[], float], Callable[[float], None]]]:
        def set_rtl(v: float, scale: float) -> None:
            self.s.rtl_alt_m = v * scale

        if self.flavour is PX4:
            return {
                "RTL_RETURN_ALT": (lambda: self.s.rtl_alt_m, lambda v: set_rtl(v, 1.0)),
                "MIS_TAKEOFF_ALT": (lambda: self.px4_takeoff_alt_m, lambda v: setattr(self, "px4_takeoff_alt_m", v)),
                "MPC_XY_CRUISE": (lambda: self.px4_cruise_m_s, lambda v: setattr(self, "px4_cruise_m_s", v)),
                # its RTL (``flavour.Px4Return``), flown as these say: PX4 SIH's defaults, with the
                # climb and the descent at the simulator's climb rate, the last metres at land_speed_m_s
                **{
                    name: (lambda value=value: value(), lambda v: None)
                    for name, value in {
                        "RTL_DESCEND_ALT": lambda: 10.0,
                        "RTL_CONE_ANG": lambda: 45.0,
                        "RTL_MIN_DIST": lambda: 10.0,
                        "NAV_ACC_RAD": lambda: 2.0,
                        "MPC_ACC_HOR": lambda: 3.0,
                        "MPC_JERK_AUTO": lambda: 4.0,
                        "RTL_LAND_DELAY": lambda: 0.0,
                        "MPC_Z_V_AUTO_UP": lambda: self.s.climb_m_s,
                        "MPC_Z_V_AUTO_DN": lambda: self.s.climb_m_s,
                        "MPC_LAND_SPEED": lambda: min(self.s.land_speed_m_s, self.s.climb_m_s),
                        "MPC_LAND_ALT1": lambda: 10.0,
                        "MPC_LAND_ALT2": lambda: 5.0,
                        "COM_DISARM_LAND": lambda: 2.0,
                    }.items()
                },
            }
        return {
            "RTL_ALT": (lambda: self.s.rtl_alt_m * 100, lambda v: set_rtl(v, 0.01)),
            "RTL_LOIT_TIME": (lambda: self.s.rtl_loiter_s * 1000, lambda v: setattr(self.s, "rtl_loiter_s", v / 1000)),
            "RTL_SPEED": (lambda: 0.0, lambda v: None),  # 0: WPNAV_SPEED
            "BATT_CAPACITY": (lambda: self.s.battery_mah, lambda v: setattr(self.s, "battery_mah", v)),
            "PSC_JERK_XY": (lambda: self.s.psc_jerk_xy_m_s3, lambda v: setattr(self.s, "psc_jerk_xy_m_s3", v)),
            "LAND_SPEED": (lambda: self.s.land_speed_m_s * 100, lambda v: setattr(self.s, "land_speed_m_s", v / 100)),
            "WPNAV_ACCEL": (
                lambda: self.s.wpnav_accel_m_s2 * 100,
                lambda v: setattr(self.s, "wpnav_accel_m_s2", v / 100),
            ),
            "WPNAV_JERK": (lambda: self.s.wpnav_jerk_m_s3, lambda v: setattr(self.s, "wpnav_jerk_m_s3", v)),
            "WPNAV_SPEED": (
                lambda: self.s.wpnav_speed_m_s * 100,
                lambda v: setattr(self.s, "wpnav_speed_m_s", v * 0.01),
            ),
        }

    def _failsafe_params(self) -> dict[str, tuple[Callable[[], float], Callable[[float], None]]]:
        if self.s.failsafe_params is None:
            self.s.failsafe_params = dict(FAILSAFE_PARAMS[self.s.flavour])
        values = self.s.failsafe_params
        return {n: (lambda n=n: values[n], lambda v, n=n: values.__setitem__(n, v)) for n in values}  # type: ignore[misc]

    def _param(self, msg: MAVLinkMessage) -> None:
        table = {**self._params(), **self._failsafe_params()}
        names = list(table)
        mtype = msg.get_type()
        if mtype == "PARAM_REQUEST_LIST":
            wanted = names
        else:
            pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            if mtype == "PARAM_REQUEST_READ" and msg.param_index >= 0:
                wanted = names[msg.param_index : msg.param_index + 1]
            else:
                wanted = [pid] if pid in table else []
            if mtype == "PARAM_SET" and wanted:
                table[pid][1](float(msg.param_value))
        for name in wanted:
            value, param_type = float(table[name][0]()), m2.MAV_PARAM_TYPE_REAL32
            if self.flavour is PX4 and name in PX4_INT_PARAMS:  # bytewise: the integer's bits in the float
                value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
                param_type = m2.MAV_PARAM_TYPE_INT32
            self._send(self.mav.param_value_encode(name.encode(), value, param_type, len(names), names.index(name)))

    # ---- the fence (the mission protocol, MAV_MISSION_TYPE_FENCE) --------------------------
    def _dropped(self, msg: MAVLinkMessage) -> bool:
        seq = getattr(msg, "seq", None)
        for drop in self._drops:
            if drop[0] == msg.get_type() and drop[1] in (None, seq) and drop[2] > 0:
                drop[2] -= 1
                return True
        return False

    def _fence_message(self, msg: MAVLinkMessage) -> None:
        mtype = msg.get_type()
        self.mission_seen.append((mtype, int(getattr(msg, "seq", getattr(msg, "count", 0)))))
        if self._dropped(msg):
            return
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        fence = m2.MAV_MISSION_TYPE_FENCE

        def ack(result: int) -> None:
            self._send(self.mav.mission_ack_encode(*peer, result, fence))

        def request(seq: int) -> None:
            self._send(self.mav.mission_request_encode(*peer, seq, fence))

        if mtype == "MISSION_COUNT":
            if self._fence_refusal is not None:
                self._fence_upload = None
                ack(self._fence_refusal)
            elif msg.count == 0:
                self._fence_upload, self.fence = None, []
                ack(m2.MAV_MISSION_ACCEPTED)
            else:
                self._fence_upload = [None] * int(msg.count)
                request(0)
        elif mtype == "MISSION_ITEM_INT":
            upload = self._fence_upload
            if upload is None:
                return
            expected = upload.index(None)
            if msg.seq != expected:
                request(expected)
                return
            dlat, dlon = self._fence_corruptions.get(expected, (0, 0))
            upload[expected] = (int(msg.command), float(msg.param1), int(msg.x) + dlat, int(msg.y) + dlon)
            if expected + 1 < len(upload):
                request(expected + 1)
                return
            self._fence_upload = None
            result = self._fence_check(upload)  # type: ignore[arg-type]
            if result == m2.MAV_MISSION_ACCEPTED:
                self.fence = list(upload)  # type: ignore[arg-type]
            ack(result)
        elif mtype == "MISSION_REQUEST_LIST":
            self._send(self.mav.mission_count_encode(*peer, len(self.fence), fence))
        elif mtype in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if not 0 <= msg.seq < len(self.fence):
                ack(m2.MAV_MISSION_INVALID_SEQUENCE)
                return
            command, param1, lat_e7, lon_e7 = self.fence[msg.seq]
            self._send(
                self.mav.mission_item_int_encode(
                    *peer, msg.seq, m2.MAV_FRAME_GLOBAL, command, 0, 0, param1, 0, 0, 0, lat_e7, lon_e7, 0, fence
                )
            )

    @staticmethod
    def _fence_check(items: list[tuple[int, float, int, int]]) -> int:
        """ArduCopter's verdict on an uploaded fence: polygons of at least 3 vertices, each vertex
        count matching its run of items."""
        at = 0
        while at < len(items):
            command, count = items[at][0], int(items[at][1])
            if command not in _FENCE_VERTICES:
                return m2.MAV_MISSION_UNSUPPORTED
            run = items[at : at + count]
            if count < 3 or len(run) < count or any((c, int(n)) != (command, count) for c, n, _, _ in run):
                return m2.MAV_MISSION_ERROR
            at += count
        return m2.MAV_MISSION_ACCEPTED


class MavlinkVehicleServer:
    """A ``CopterSim`` on one or more MAVLink endpoints, its clock ``speedup`` times the wall clock."""

    def __init__(
        self,
        listen: str | Sequence[str],
        *,
        speedup: float = 1.0,
        tick_hz: float = 100.0,
        signing_key: bytes | None = None,
        **settings: object,
    ) -> None:
        if not speedup > 0 or not tick_hz > 0:
            raise ValueError(f"expected speedup > 0 and tick_hz > 0, got {speedup}, {tick_hz}")
        self.urls = [listen] if isinstance(listen, str) else list(listen)
        self.speedup, self.tick_hz, self._key = speedup, tick_hz, signing_key
        self.sim = CopterSim(SimSettings(**settings), self._broadcast)  # type: ignore[arg-type]
        self.links: list[MavlinkLink] = []
        self._background = Background()

    def _broadcast(self, msg: MAVLinkMessage) -> None:
        for link in self.links:
            link.send(msg)

    def send_raw(self, data: bytes) -> None:
        """Put raw bytes on every link (garbage, truncated frames) for robustness tests."""
        for link in self.links:
            if link.transport is not None:
                link.transport.send(data)

    async def start(self) -> MavlinkVehicleServer:
        s = self.sim.s
        for url in self.urls:
            codec = MavlinkCodec(system_id=s.system_id, component_id=s.component_id, signing_key=self._key)
            link = MavlinkLink(codec)
            link.transport = await open_transport(parse_endpoint(url), link.receive)
            link.add_listener(self.sim.handle)
            self.links.append(link)
        await self._background.start(self._run(), name="mavlink vehicle")
        return self

    @classmethod
    def in_memory(
        cls,
        *,
        agent_system_id: int = 1,
        agent_component_id: int = 191,
        agent_signing_key: bytes | None = None,
        signing_key: bytes | None = None,
        tick_hz: float = 100.0,
        **settings: Any,
    ) -> tuple[MavlinkVehicleServer, MavlinkLink]:
        """The simulator on an in-memory link, and the agent's end of that link (no sockets), each
        end signing with its key if given. The vehicle clock is the event loop's (``speedup`` 1):
        on a virtual-clock loop a test flies without waiting. Call from a running loop."""
        server = cls([], tick_hz=tick_hz, signing_key=signing_key, **settings)
        loop = asyncio.get_running_loop()
        s = server.sim.s
        agent_codec = MavlinkCodec(
            system_id=agent_system_id, component_id=agent_component_id, signing_key=agent_signing_key
        )
        agent = MavlinkLink(agent_codec, clock=loop.time)
        vehicle_codec = MavlinkCodec(system_id=s.system_id, component_id=s.component_id, signing_key=signing_key)
        vehicle = MavlinkLink(vehicle_codec, clock=loop.time)
        agent.transport = MemoryTransport(vehicle.receive)
        vehicle.transport = MemoryTransport(agent.receive)
        vehicle.add_listener(server.sim.handle)
        server.links.append(vehicle)
        return server, agent

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        last = loop.time()
        self.sim.step(1e-6)
        while True:
            await asyncio.sleep(1.0 / self.tick_hz)
            now = loop.time()
            self.sim.step((now - last) * self.speedup)
            last = now

    async def close(self) -> None:
        await self._background.close()
        for link in self.links:
            await link.close()

    async def __aenter__(self) -> MavlinkVehicleServer:
        return await self.start()

    async def __aexit__(self, *exc: object) -> None:
        await self.close()


async def serve(
    listen: str | Sequence[str],
    *,
    speedup: float = 1.0,
    home_lat_deg: float = -35.363262,
    home_lon_deg: float = 149.165237,
    home_alt_m: float = 584.0,
    **settings: Any,
) -> None:
    """Run the MAVLink simulator until cancelled (``weedmap-agent sim --listen URL --speedup N``)."""
    async with MavlinkVehicleServer(
        listen, speedup=speedup, home_lat_deg=home_lat_deg, home_lon_deg=home_lon_deg, home_alt_m=home_alt_m, **settings
    ):
        await asyncio.Event().wait()
