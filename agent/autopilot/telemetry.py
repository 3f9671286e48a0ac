"""What the autopilot last said about itself, updated one MAVLink message at a time (no I/O).

Units at the wire are MAVLink's (degE7, mm, cdeg); here they are degrees and metres.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from agent.autopilot.codec import MAVLinkMessage, mavlink2
from agent.autopilot.debounce import ModeDebounce

# The messages whose time_boot_ms is the mission clock. Others carry the time each was made, and
# an autopilot interleaves its streams (ATTITUDE, VFR_HUD, SCALED_PRESSURE, ... through a router
# that asked for them) a few milliseconds out of order: they neither set nor test the clock.
CLOCK_SOURCES = frozenset({"GLOBAL_POSITION_INT", "SYSTEM_TIME"})
# PX4 stamps GLOBAL_POSITION_INT with the time of its estimate and SYSTEM_TIME with the time it is
# sent, a few milliseconds later: read as one clock, a position after a SYSTEM_TIME runs backwards.
# Its mission clock is the positions' alone.
PX4_CLOCK_SOURCES = frozenset({"GLOBAL_POSITION_INT"})


M_PER_DEG = 111_195.0  # metres per degree of latitude (and of longitude at the equator)


@dataclass
class Track:
    """The last few positions (autopilot ms, degrees), for the speed they show: how far the vehicle
    moved over the last ``window_ms`` of its clock. PX4 SIH's velocity estimate reads 0.2-0.5 m/s
    in a steady hover (the positions move a few centimetres): "at rest" is judged by this there."""

    window_ms: int = 1000
    points: deque[tuple[int, float, float]] = field(default_factory=lambda: deque(maxlen=200))

    def add(self, time_boot_ms: int, lat_deg: float, lon_deg: float) -> None:
        if self.points and time_boot_ms <= self.points[-1][0]:
            return
        self.points.append((time_boot_ms, lat_deg, lon_deg))
        while len(self.points) > 2 and self.points[1][0] <= time_boot_ms - self.window_ms:
            self.points.popleft()

    def speed_m_s(self) -> float | None:
        """The horizontal speed over the window, or None before a full window of positions."""
        if len(self.points) < 2:
            return None
        (t0, lat0, lon0), (t1, lat1, lon1) = self.points[0], self.points[-1]
        if t1 - t0 < self.window_ms:
            return None
        north = (lat1 - lat0) * M_PER_DEG
        east = (lon1 - lon0) * M_PER_DEG * math.cos(math.radians(lat1))
        return math.hypot(north, east) / ((t1 - t0) / 1000.0)


@dataclass
class Telemetry:
    autopilot_type: int | None = None
    custom_mode: int | None = None
    mode_changes: int = 0  # how many times the heartbeat showed another mode
    ground_speed_m_s: float = 0.0  # horizontal, from GLOBAL_POSITION_INT's velocity
    base_mode: int = 0
    heartbeats: int = 0
    lat_deg: float = math.nan
    lon_deg: float = math.nan
    alt_amsl_m: float = math.nan
    rel_alt_m: float = math.nan
    positions: int = 0
    time_boot_ms: int | None = None
    home_lat_deg: float = math.nan
    home_lon_deg: float = math.nan
    home_alt_m: float = math.nan
    landed_state: int | None = None
    battery_pct: float | None = None
    roll_deg: float | None = None  # ATTITUDE, when the autopilot streams it
    pitch_deg: float | None = None
    yaw_deg: float | None = None  # compass: clockwise from north
    modes: ModeDebounce = field(default_factory=ModeDebounce)  # what HEARTBEATs say, debounced
    track: Track = field(default_factory=Track)  # the last second of positions
    clock_sources: frozenset[str] = CLOCK_SOURCES  # the messages whose time_boot_ms is the clock

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def has_home(self) -> bool:
        return math.isfinite(self.home_lat_deg)

    @property
    def has_position(self) -> bool:
        return self.positions > 0 and math.isfinite(self.lat_deg)

    @property
    def in_air(self) -> bool:
        """From EXTENDED_SYS_STATE when the autopilot sends it, else armed and above 0.3 m."""
        if self.landed_state not in (None, mavlink2.MAV_LANDED_STATE_UNDEFINED):
            return self.landed_state != mavlink2.MAV_LANDED_STATE_ON_GROUND
        return self.armed and self.rel_alt_m > 0.3

    def heartbeat(self, custom_mode: int, armed: bool) -> bool:
        """Fold one HEARTBEAT's mode in, debounced (``ModeDebounce``); returns the arming state
        believed (a backend that learns arming elsewhere passes False and sets ``armed``)."""
        mode, believed_armed = self.modes.heartbeat(custom_mode, armed)
        if self.custom_mode != mode:
            self.mode_changes += 1
        self.custom_mode = mode
        self.heartbeats += 1
        return believed_armed

    def set_armed(self, armed: bool) -> None:
        """The arming state as a backend's own telemetry reports it (MAVSDK's)."""
        flag = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        self.base_mode = (self.base_mode & ~flag) | (flag if armed else 0)

    def set_in_air(self, in_air: bool) -> None:
        """Landed or not, as a backend's own telemetry reports it (MAVSDK's)."""
        self.landed_state = mavlink2.MAV_LANDED_STATE_IN_AIR if in_air else mavlink2.MAV_LANDED_STATE_ON_GROUND

    def update(self, msg: MAVLinkMessage) -> None:
        """Fold one message from the autopilot into the snapshot."""
        mtype = msg.get_type()
        if mtype in self.clock_sources:
            self.time_boot_ms = int(msg.time_boot_ms)
        if mtype == "HEARTBEAT":
            self.autopilot_type = int(msg.autopilot)
            armed_flag = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
            armed = self.heartbeat(int(msg.custom_mode), bool(int(msg.base_mode) & armed_flag))
            self.base_mode = (int(msg.base_mode) & ~armed_flag) | (armed_flag if armed else 0)
        elif mtype == "GLOBAL_POSITION_INT":
            self.lat_deg, self.lon_deg = msg.lat / 1e7, msg.lon / 1e7
            self.alt_amsl_m, self.rel_alt_m = msg.alt / 1000.0, msg.relative_alt / 1000.0
            self.ground_speed_m_s = math.hypot(msg.vx, msg.vy) / 100.0
            self.track.add(int(msg.time_boot_ms), self.lat_deg, self.lon_deg)
            self.positions += 1
        elif mtype == "HOME_POSITION":
            self.home_lat_deg, self.home_lon_deg = msg.latitude / 1e7, msg.longitude / 1e7
            self.home_alt_m = msg.altitude / 1000.0
        elif mtype == "ATTITUDE":
            self.roll_deg, self.pitch_deg = math.degrees(msg.roll), math.degrees(msg.pitch)
            self.yaw_deg = math.degrees(msg.yaw) % 360.0
        elif mtype == "EXTENDED_SYS_STATE":
            self.landed_state = int(msg.landed_state)
        elif mtype == "SYS_STATUS":
            if msg.battery_remaining >= 0:
                self.battery_pct = float(msg.battery_remaining)
        elif mtype == "BATTERY_STATUS":
            if msg.battery_remaining >= 0 and msg.id == 0:
                self.battery_pct = float(msg.battery_remaining)
