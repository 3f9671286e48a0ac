"""What differs between autopilots on the wire: custom-mode encoding and mode names.

ArduPilot and PX4 both announce themselves in HEARTBEAT.autopilot and report their flight mode
in HEARTBEAT.custom_mode, but encode it differently; both take MAV_CMD_DO_SET_MODE with
``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED`` in param1. The backends and the simulator share these
tables so that both sides speak the same conventions.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from agent.autopilot.base import PilotOverrideError, ReturnProfile, travel_time_s
from agent.autopilot.codec import mavlink2


@dataclass(frozen=True)
class Flavour:
    """One autopilot family's mode conventions.

    ``agent_modes`` are the modes in which the agent may command the vehicle (ArduPilot GUIDED;
    PX4 Hold, which MAV_CMD_DO_REPOSITION flies in, its takeoff and Offboard). Any other mode
    means a pilot or the autopilot itself is in charge, and the agent keeps its hands off."""

    name: str
    autopilot_type: int
    modes: Mapping[str, int]
    agent_modes: frozenset[str]
    guided_mode: str
    rtl_mode: str
    land_mode: str
    loiter_mode: str
    px4_mode_encoding: bool = False
    arrival_alt_m: float = 0.0
    """The least vertical tolerance of a waypoint's arrival (PX4 holds an AMSL reposition 0.3-0.4 m
    above it, as the home's relative altitude reads it; its own NAV_MC_ALT_RAD is 0.8 m)."""
    rest_from_positions: bool = False
    """Whether "at rest" is judged by how far the positions moved over the last second rather than
    the reported velocity (PX4 SIH reports 0.2-0.5 m/s in a steady hover)."""
    heartbeat_type: int = mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
    """The MAV_TYPE of the agent's own HEARTBEAT. PX4's data link loss failsafe (``NAV_DLL_ACT``)
    watches ground-station heartbeats only (an onboard controller's loss is a warning), so on PX4
    the agent's are a ground station's: a dead agent is a lost link and PX4 acts on it.
    ArduPilot's GCS failsafe watches the heartbeats of ``MAV_GCS_SYSID``, whatever their type."""

    def mode_name(self, custom_mode: int) -> str:
        for name, value in self.modes.items():
            if value == custom_mode:
                return name
        return f"MODE({custom_mode})"

    def custom_mode(self, name: str) -> int:
        try:
            return self.modes[name]
        except KeyError:
            raise ValueError(f"{self.name} has no flight mode {name!r}; known: {', '.join(self.modes)}") from None

    def set_mode_params(self, name: str) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE param1..3 for ``name``: ArduPilot takes custom_mode in param2;
        PX4 takes its main mode in param2 and its sub mode in param3."""
        value = self.custom_mode(name)
        flag = float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        if self.px4_mode_encoding:
            return (flag, float((value >> 16) & 0xFF), float((value >> 24) & 0xFF))
        return (flag, float(value), 0.0)

    def mode_from_set_mode_params(self, param2: float, param3: float) -> int:
        """The custom_mode a MAV_CMD_DO_SET_MODE asks for (the inverse of ``set_mode_params``)."""
        if self.px4_mode_encoding:
            return px4_custom_mode(int(param2), int(param3))
        return int(param2)


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4 packs its mode as bytes [reserved:16 | main_mode:8 | sub_mode:8] of custom_mode."""
    return (main_mode << 16) | (sub_mode << 24)


ARDUCOPTER = Flavour(
    name="ArduPilot",
    autopilot_type=mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
    modes={
        entry.name.removeprefix("COPTER_MODE_"): value
        for value, entry in mavlink2.enums["COPTER_MODE"].items()
        if not entry.name.endswith("ENUM_END")
    },
    agent_modes=frozenset({"GUIDED"}),
    guided_mode="GUIDED",
    rtl_mode="RTL",
    land_mode="LAND",
    loiter_mode="LOITER",
)

_PX4_MAIN = {
    "MANUAL": 1,
    "ALTCTL": 2,
    "POSCTL": 3,
    "AUTO": 4,
    "ACRO": 5,
    "OFFBOARD": 6,
    "STABILIZED": 7,
    "RATTITUDE": 8,
}
_PX4_AUTO = {
    "READY": 1,
    "TAKEOFF": 2,
    "LOITER": 3,
    "MISSION": 4,
    "RTL": 5,
    "LAND": 6,
    "FOLLOW_TARGET": 8,
    "PRECLAND": 9,
}

PX4 = Flavour(
    name="PX4",
    autopilot_type=mavlink2.MAV_AUTOPILOT_PX4,
    modes={
        **{name: px4_custom_mode(main) for name, main in _PX4_MAIN.items() if name != "AUTO"},
        **{f"AUTO_{name}": px4_custom_mode(_PX4_MAIN["AUTO"], sub) for name, sub in _PX4_AUTO.items()},
    },
    agent_modes=frozenset({"AUTO_LOITER", "AUTO_TAKEOFF", "OFFBOARD"}),
    guided_mode="AUTO_LOITER",
    rtl_mode="AUTO_RTL",
    land_mode="AUTO_LAND",
    loiter_mode="POSCTL",
    px4_mode_encoding=True,
    arrival_alt_m=0.8,
    rest_from_positions=True,
    heartbeat_type=mavlink2.MAV_TYPE_GCS,
)


def reposition_flags(flavour: Flavour, latest_custom_mode: int | None) -> int:
    """MAV_CMD_DO_REPOSITION's param2 for a waypoint, or ``PilotOverrideError`` when none may go.

    ArduPilot flies a reposition in GUIDED with the flags at 0 and refuses it in any other mode:
    0, so a waypoint never changes the mode. PX4 (commander, since 2023) answers flags 0 with
    MAV_RESULT_UNSUPPORTED and accepts only the change-mode bit, which would put a vehicle the
    pilot just switched to Position back into Hold; so the bit goes only while the latest
    HEARTBEAT, debounced or not, still shows one of the agent's own modes."""
    if flavour is not PX4:
        return 0
    if latest_custom_mode is None or flavour.mode_name(latest_custom_mode) not in flavour.agent_modes:
        shown = "nothing" if latest_custom_mode is None else flavour.mode_name(latest_custom_mode)
        raise PilotOverrideError(
            f"goto: the latest HEARTBEAT shows {shown}, not {'/'.join(sorted(flavour.agent_modes))}: "
            "nothing sent (a reposition would switch the mode back)"
        )
    return int(mavlink2.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE)


_INT_TYPES = {  # MAV_PARAM_TYPE -> struct format of the integer in PARAM_VALUE.param_value's four bytes
    mavlink2.MAV_PARAM_TYPE_UINT8: "<B",
    mavlink2.MAV_PARAM_TYPE_INT8: "<b",
    mavlink2.MAV_PARAM_TYPE_UINT16: "<H",
    mavlink2.MAV_PARAM_TYPE_INT16: "<h",
    mavlink2.MAV_PARAM_TYPE_UINT32: "<I",
    mavlink2.MAV_PARAM_TYPE_INT32: "<i",
}


def param_value(flavour: Flavour, value: float, param_type: int) -> float:
    """A PARAM_VALUE's number. PX4 encodes bytewise (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE):
    an integer parameter's bits sit in the float field as they are (COM_LOW_BAT_ACT 3 arrives as
    4.2e-45), to be read back by ``param_type``. ArduPilot casts (C_CAST): the float is the value."""
    fmt = _INT_TYPES.get(param_type)
    if flavour is not PX4 or fmt is None:
        return float(value)
    raw = struct.pack("<f", value)
    return float(struct.unpack(fmt, raw[: struct.calcsize(fmt)])[0])


def flavour_of(autopilot_type: int) -> Flavour:
    """The conventions for HEARTBEAT.autopilot; ArduPilot's for anything but PX4."""
    return PX4 if autopilot_type == mavlink2.MAV_AUTOPILOT_PX4 else ARDUCOPTER


ARDUCOPTER_RETURN_PARAMS = (
    "RTL_ALT",
    "RTL_SPEED",
    "WPNAV_SPEED",
    "WPNAV_ACCEL",
    "WPNAV_JERK",
    "RTL_LOIT_TIME",
    "LAND_SPEED",
)
# Measured on ArduCopter SITL (RTL from 13 m at 7 m, RTL_ALT 7 m, 10 m/s, loiter 5 s, land
# 0.5 m/s): the return began 1.5 s after the agent's decision (its climb stage runs even at
# RTL_ALT), the hover began 0.6 s after the vehicle stopped, the descent 0.4 s late, and the motors
# disarmed 3.3-3.9 s after touchdown (the land detector, then the HEARTBEAT that shows it).
ARDUCOPTER_SETTLE_S = 4.0  # touchdown detected and motors disarmed after the descent
ARDUCOPTER_PHASES_S = 3.0  # taking the return, stopping before the hover, starting the descent


def arducopter_return(params: dict[str, float | None]) -> ReturnProfile:
    """ArduCopter's RTL from its parameters: climb to RTL_ALT (cm), fly home at RTL_SPEED (cm/s;
    0: WPNAV_SPEED) accelerating at WPNAV_ACCEL (cm/s²) with WPNAV_JERK (m/s³), hover
    RTL_LOIT_TIME (ms), descend at
    LAND_SPEED (cm/s). A parameter not given (None) keeps the built-in vehicle's behaviour."""

    def cm(name: str) -> float | None:
        value = params.get(name)
        return None if value is None else value / 100.0

    return ReturnProfile(
        rtl_alt_m=cm("RTL_ALT"),
        speed_m_s=cm("RTL_SPEED") or cm("WPNAV_SPEED"),
        accel_m_s2=cm("WPNAV_ACCEL"),
        jerk_m_s3=params.get("WPNAV_JERK"),
        loiter_s=(params.get("RTL_LOIT_TIME") or 0.0) / 1000.0,
        land_speed_m_s=cm("LAND_SPEED"),
        settle_s=ARDUCOPTER_SETTLE_S,
        phases_s=ARDUCOPTER_PHASES_S,
    )


PX4_RETURN_PARAMS = (
    "RTL_RETURN_ALT",
    "RTL_DESCEND_ALT",
    "RTL_CONE_ANG",
    "RTL_MIN_DIST",
    "NAV_ACC_RAD",
    "RTL_LAND_DELAY",
    "MPC_XY_CRUISE",
    "MPC_ACC_HOR",
    "MPC_JERK_AUTO",
    "MPC_Z_V_AUTO_UP",
    "MPC_Z_V_AUTO_DN",
    "MPC_LAND_SPEED",
    "MPC_LAND_ALT1",
    "MPC_LAND_ALT2",
    "COM_DISARM_LAND",
)
# From the end of the descent to disarmed, besides COM_DISARM_LAND: PX4's land detector (ground
# contact, maybe landed, landed) on SIH took 9-10 s of vehicle time; and each of the return's
# phases (climb, return, descent, landing) starts only once the one before is within its
# acceptance, about 1 s each.
PX4_LAND_DETECT_S = 10.0
PX4_PHASE_S = 1.0
# Where the return starts is known to the arrival tolerance and PX4's own position estimate: near
# RTL_MIN_DIST the reserve takes the climb to RTL_RETURN_ALT (from 9.9 m away by the agent's
# reckoning, PX4 SIH climbed from 7 m to 30 m).
PX4_DISTANCE_MARGIN_M = 1.0


@dataclass(frozen=True)
class Px4Return(ReturnProfile):
    """PX4's RTL (navigator, RTL_TYPE 0, a multicopter), as its parameters say: climb at
    MPC_Z_V_AUTO_UP to the return altitude, fly home at MPC_XY_CRUISE (MPC_ACC_HOR, MPC_JERK_AUTO),
    descend at MPC_Z_V_AUTO_DN to RTL_DESCEND_ALT, hover RTL_LAND_DELAY, land (MPC_Z_V_AUTO_DN
    above MPC_LAND_ALT1, MPC_LAND_SPEED below MPC_LAND_ALT2, in between a linear blend), detect
    the landing and disarm after COM_DISARM_LAND. The return altitude is RTL_RETURN_ALT limited by
    the cone of RTL_CONE_ANG over home within RTL_MIN_DIST of it (d / tan(angle) at d metres from
    home, at least twice NAV_ACC_RAD; twice d within NAV_ACC_RAD), and never below the altitude
    the return starts at: beyond RTL_MIN_DIST it is RTL_RETURN_ALT (PX4 SIH from 10.7 m away
    climbed from 7 m to 30 m, from 6.2 m away it stayed at 7 m). Climbs and the return are S-curves (MPC_ACC_HOR,
    MPC_JERK_AUTO). ``rtl_alt_m`` is
    RTL_RETURN_ALT; ``loiter_s`` RTL_LAND_DELAY; ``land_speed_m_s`` MPC_LAND_SPEED."""

    descend_alt_m: float = 10.0
    cone_deg: float = 45.0
    min_dist_m: float = 10.0
    acceptance_m: float = 2.0
    climb_speed_m_s: float = 3.0
    descend_speed_m_s: float = 1.5
    land_alt1_m: float = 10.0
    land_alt2_m: float = 5.0

    def return_alt_m(self, distance_m: float, alt_m: float) -> float:
        """The altitude PX4's RTL flies home at, starting at ``alt_m`` ``distance_m`` from home."""
        top = self.rtl_alt_m if self.rtl_alt_m is not None else alt_m
        if 0.0 < self.cone_deg < 90.0 and distance_m + PX4_DISTANCE_MARGIN_M <= self.min_dist_m:
            if distance_m <= self.acceptance_m:
                top = min(top, 2.0 * distance_m)
            else:
                cone_m = distance_m / math.tan(math.radians(self.cone_deg))
                top = min(top, max(2.0 * self.acceptance_m, cone_m))
        return max(alt_m, top)

    def landing_speed_m_s(self, alt_m: float) -> float:
        """PX4's descent speed at ``alt_m`` above home: MPC_Z_V_AUTO_DN above MPC_LAND_ALT1,
        MPC_LAND_SPEED below MPC_LAND_ALT2, a linear blend between."""
        fast, slow = self.descend_speed_m_s, self.land_speed_m_s or self.descend_speed_m_s
        hi, lo = max(self.land_alt1_m, self.land_alt2_m), min(self.land_alt1_m, self.land_alt2_m)
        if alt_m >= hi:
            return fast
        if alt_m <= lo or hi <= lo:
            return slow
        return slow + (fast - slow) * (alt_m - lo) / (hi - lo)

    def _descent_s(self, from_m: float, to_m: float) -> float:
        """From ``from_m`` down to ``to_m`` at PX4's landing speeds for each altitude."""
        fast, slow = self.descend_speed_m_s, self.land_speed_m_s or self.descend_speed_m_s
        hi, lo = max(self.land_alt1_m, self.land_alt2_m), min(self.land_alt1_m, self.land_alt2_m)

        def span_s(a: float, b: float, speed: Callable[[float], float], blend: bool) -> float:
            a, b = min(a, from_m), max(b, to_m)
            if a <= b:
                return 0.0
            if not blend or abs(fast - slow) < 1e-9 or hi <= lo:
                return (a - b) / speed(a)
            # speed linear in altitude between lo (slow) and hi (fast): the integral of dh / v(h)
            k = (fast - slow) / (hi - lo)
            return math.log(speed(a) / speed(b)) / k

        def blend(h: float) -> float:
            return slow + (fast - slow) * (h - lo) / (hi - lo) if hi > lo else slow

        return (
            span_s(math.inf, hi, lambda _h: fast, False)
            + span_s(hi, lo, blend, True)
            + span_s(lo, 0.0, lambda _h: slow, False)
        )

    def time_s(self, distance_m: float, alt_m: float, *, speed_m_s: float, climb_m_s: float) -> float:
        top_m = self.return_alt_m(distance_m, alt_m)
        climb_s = travel_time_s(top_m - alt_m, self.climb_speed_m_s or climb_m_s, self.accel_m_s2, self.jerk_m_s3)
        back_s = travel_time_s(distance_m, self.speed_m_s or speed_m_s, self.accel_m_s2, self.jerk_m_s3)
        low_m = min(top_m, self.descend_alt_m)
        down_s = self._descent_s(top_m, low_m) + self._descent_s(low_m, 0.0)
        phases_s = PX4_PHASE_S * (4 if top_m > alt_m else 3)
        return climb_s + back_s + down_s + self.loiter_s + phases_s + self.settle_s


def px4_return(params: dict[str, float | None]) -> Px4Return:
    """PX4's RTL from its parameters (``PX4_RETURN_PARAMS``, SI units); a parameter not given
    (None) keeps PX4's default."""

    def get(name: str, default: float) -> float:
        value = params.get(name)
        return default if value is None else float(value)

    return Px4Return(
        rtl_alt_m=get("RTL_RETURN_ALT", 30.0),
        speed_m_s=get("MPC_XY_CRUISE", 5.0),
        accel_m_s2=get("MPC_ACC_HOR", 3.0),
        jerk_m_s3=get("MPC_JERK_AUTO", 4.0),
        loiter_s=max(0.0, get("RTL_LAND_DELAY", 0.0)),  # < 0: PX4 hovers until told (reported)
        land_speed_m_s=get("MPC_LAND_SPEED", 0.7),
        settle_s=PX4_LAND_DETECT_S + get("COM_DISARM_LAND", 2.0),
        descend_alt_m=get("RTL_DESCEND_ALT", 10.0),
        cone_deg=get("RTL_CONE_ANG", 45.0),
        min_dist_m=get("RTL_MIN_DIST", 10.0),
        acceptance_m=get("NAV_ACC_RAD", 2.0),
        climb_speed_m_s=get("MPC_Z_V_AUTO_UP", 3.0),
        descend_speed_m_s=get("MPC_Z_V_AUTO_DN", 1.5),
        land_alt1_m=get("MPC_LAND_ALT1", 10.0),
        land_alt2_m=get("MPC_LAND_ALT2", 5.0),
    )


def describe_return(profile: ReturnProfile) -> str:
    def num(v: float | None, unit: str) -> str:
        return "?" if v is None else f"{v:g} {unit}"

    if isinstance(profile, Px4Return):
        return (
            f"RTL: at up to {num(profile.rtl_alt_m, 'm')} (cone {profile.cone_deg:g}°, at least "
            f"{profile.descend_alt_m:g} m), {num(profile.speed_m_s, 'm/s')}, climb {profile.climb_speed_m_s:g} m/s, "
            f"descend {profile.descend_speed_m_s:g} m/s, loiter {profile.loiter_s:g} s, "
            f"land {num(profile.land_speed_m_s, 'm/s')}"
        )
    return (
        f"RTL: at {num(profile.rtl_alt_m, 'm')}, {num(profile.speed_m_s, 'm/s')}, "
        f"loiter {profile.loiter_s:g} s, land {num(profile.land_speed_m_s, 'm/s')}"
    )
