"""What differs between autopilots on the wire: custom-mode encoding and mode names.

ArduPilot and PX4 both announce themselves in HEARTBEAT.autopilot and report their flight mode
in HEARTBEAT.custom_mode, but encode it differently; both take MAV_CMD_DO_SET_MODE with
``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED`` in param1. The backends and the simulator share these
tables so that both sides speak the same conventions.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from agent.autopilot.base import ReturnProfile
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
)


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
ARDUCOPTER_SETTLE_S = 3.0  # touchdown detected and motors disarmed after the descent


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
    )


def describe_return(profile: ReturnProfile) -> str:
    def num(v: float | None, unit: str) -> str:
        return "?" if v is None else f"{v:g} {unit}"

    return (
        f"RTL: at {num(profile.rtl_alt_m, 'm')}, {num(profile.speed_m_s, 'm/s')}, "
        f"loiter {profile.loiter_s:g} s, land {num(profile.land_speed_m_s, 'm/s')}"
    )
