"""Telemetry checked before it is believed: every position and clock reading the autopilot sends
is held against what a multicopter can do since the last one believed (no I/O).

A message is implausible, dropped and counted, when

- its clock (``time_boot_ms``) runs backwards, or forward faster than ``max_clock_rate`` times
  the local clock (a simulator at 20x passes; a jump to 2,147,483 s does not);
- its position is not on Earth (latitude beyond ±90°, longitude beyond ±180°), or it moved
  farther than ``max_speed_m_s`` (horizontal) or ``max_climb_m_s`` (vertical) allow over the
  vehicle seconds since the last position believed, plus ``slack_m`` for GPS noise;
- its position is farther than ``neighbourhood_m`` from the field (``set_neighbourhood``).

A position at exactly 0°, 0° is no fix yet (ArduPilot streams it until the EKF has an origin):
dropped, counted in ``no_fix``, never the reference and never implausible.

Many of them in a short while (``sustained_count`` within ``window_s`` local seconds) is a
sustained stream: the telemetry as a whole cannot be believed, and the mission holds, then
returns (``agent.failsafe.Commander``). The reference is the last message believed, so a stream
of spoofed positions never drags the reference along with it.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass

EARTH_RADIUS_M = 6_371_000.0


@dataclass(frozen=True)
class PlausibilityLimits:
    """What a believable stream looks like. Speeds are the airframe's, not the mission's: the
    autopilot's own return flies at WPNAV_SPEED."""

    max_speed_m_s: float = 30.0
    max_climb_m_s: float = 15.0
    slack_m: float = 5.0  # GPS noise and an EKF correction between two fixes
    max_clock_rate: float = 100.0  # vehicle seconds per local second (SITL speed-ups stay well under)
    clock_slack_s: float = 5.0  # a backlog delivered at once (a stalled radio, MAVSDK's own queue)
    neighbourhood_m: float | None = None  # None: anywhere (until ``set_neighbourhood``)
    sustained_count: int = 10
    window_s: float = 5.0

    def __post_init__(self) -> None:
        for name in ("max_speed_m_s", "max_climb_m_s", "max_clock_rate", "window_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value}")
        if not (math.isfinite(self.slack_m) and self.slack_m >= 0) or not (
            math.isfinite(self.clock_slack_s) and self.clock_slack_s >= 0
        ):
            raise ValueError(
                f"slack_m and clock_slack_s must be finite and >= 0, got {self.slack_m}, {self.clock_slack_s}"
            )
        if self.sustained_count < 1:
            raise ValueError(f"sustained_count must be >= 1, got {self.sustained_count}")


@dataclass(frozen=True)
class Fix:
    """One position report: WGS84 degrees, metres above home, the autopilot's clock (ms)."""

    time_boot_ms: int
    lat_deg: float
    lon_deg: float
    rel_alt_m: float


def ground_distance_m(lat1_deg: float, lon1_deg: float, lat2_deg: float, lon2_deg: float) -> float:
    """Great-circle distance (haversine), metres."""
    p1, p2 = math.radians(lat1_deg), math.radians(lat2_deg)
    dp, dl = p2 - p1, math.radians(lon2_deg - lon1_deg)
    a = math.sin(dp / 2.0) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2.0) ** 2
    return 2.0 * EARTH_RADIUS_M * math.asin(min(1.0, math.sqrt(a)))


class PlausibilityFilter:
    """Judges messages one at a time; ``rejected`` counts the reasons (``"position jump"``,
    ``"clock jump"``, ``"clock backwards"``, ``"off the Earth"``, ``"altitude jump"``,
    ``"outside the neighbourhood"``). Local times are the caller's monotonic clock."""

    def __init__(self, limits: PlausibilityLimits | None = None) -> None:
        self.limits = limits if limits is not None else PlausibilityLimits()
        self.rejected: Counter[str] = Counter()
        self.accepted = 0
        self.no_fix = 0
        self._clock: tuple[int, float] | None = None  # (time_boot_ms, local s) last believed
        self._fix: Fix | None = None
        self._centre: tuple[float, float] | None = None
        self._recent: deque[float] = deque()

    def set_neighbourhood(self, lat_deg: float, lon_deg: float, radius_m: float | None = None) -> None:
        """Positions farther than ``radius_m`` (default: the limits') from this point are dropped;
        a reference outside it is forgotten (the next position inside becomes the reference)."""
        self._centre = (lat_deg, lon_deg)
        if radius_m is not None:
            self.limits = PlausibilityLimits(**{**self.limits.__dict__, "neighbourhood_m": radius_m})
        f, r = self._fix, self.limits.neighbourhood_m
        if f is not None and r is not None and ground_distance_m(lat_deg, lon_deg, f.lat_deg, f.lon_deg) > r:
            self._fix = None

    @property
    def total_rejected(self) -> int:
        return sum(self.rejected.values())

    def sustained(self, now_s: float) -> bool:
        """Whether ``sustained_count`` messages were dropped within the last ``window_s``."""
        self._forget(now_s)
        return len(self._recent) >= self.limits.sustained_count

    def _forget(self, now_s: float) -> None:
        while self._recent and self._recent[0] < now_s - self.limits.window_s:
            self._recent.popleft()

    def _reject(self, why: str, now_s: float) -> str:
        self.rejected[why] += 1
        self._recent.append(now_s)
        self._forget(now_s)
        return why

    def clock(self, time_boot_ms: int, now_s: float) -> str | None:
        """Why a clock reading is implausible, or None (and it becomes the reference)."""
        why = self._clock_problem(time_boot_ms, now_s)
        if why is not None:
            return self._reject(why, now_s)
        self._advance_clock(time_boot_ms, now_s)
        return None

    def _advance_clock(self, time_boot_ms: int, now_s: float) -> None:
        """The reference is when each vehicle time was first seen: a reading that repeats it
        (a position stamped with the last clock) does not move the local time on."""
        if self._clock is None or time_boot_ms > self._clock[0]:
            self._clock = (time_boot_ms, now_s)

    def _clock_problem(self, time_boot_ms: int, now_s: float) -> str | None:
        if self._clock is None:
            return None
        last_ms, last_s = self._clock
        if time_boot_ms < last_ms:
            return "clock backwards"
        allowed_s = self.limits.max_clock_rate * max(0.0, now_s - last_s) + self.limits.clock_slack_s
        if (time_boot_ms - last_ms) / 1000.0 > allowed_s:
            return "clock jump"
        return None

    def position(self, fix: Fix, now_s: float) -> str | None:
        """Why a position report is implausible, or None (it and its clock become the reference).
        Latitude and longitude both 0 is an autopilot without a fix yet (ArduPilot before its
        EKF has an origin): "no fix", not counted as implausible, never the reference."""
        lim = self.limits
        if fix.lat_deg == 0.0 and fix.lon_deg == 0.0:
            self.no_fix += 1
            return "no fix"
        why = self._clock_problem(fix.time_boot_ms, now_s)
        if why is None and not (
            math.isfinite(fix.lat_deg)
            and math.isfinite(fix.lon_deg)
            and math.isfinite(fix.rel_alt_m)
            and abs(fix.lat_deg) <= 90.0
            and abs(fix.lon_deg) <= 180.0
        ):
            why = "off the Earth"
        if why is None and self._centre is not None and lim.neighbourhood_m is not None:
            if ground_distance_m(*self._centre, fix.lat_deg, fix.lon_deg) > lim.neighbourhood_m:
                why = "outside the neighbourhood"
        last = self._fix
        if why is None and last is not None:
            dt_s = max(0.0, (fix.time_boot_ms - last.time_boot_ms) / 1000.0)
            moved_m = ground_distance_m(last.lat_deg, last.lon_deg, fix.lat_deg, fix.lon_deg)
            if moved_m > lim.max_speed_m_s * dt_s + lim.slack_m:
                why = "position jump"
            elif abs(fix.rel_alt_m - last.rel_alt_m) > lim.max_climb_m_s * dt_s + lim.slack_m:
                why = "altitude jump"
        if why is not None:
            return self._reject(why, now_s)
        self._advance_clock(fix.time_boot_ms, now_s)
        self._fix = fix
        self.accepted += 1
        return None
