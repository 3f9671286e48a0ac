"""The kinematic vehicle: straight lines on a simulated clock, at constant speed (the paper's
vehicle) or, with acceleration and jerk limits, along ArduCopter's S-curve.

It stands in for the drone in tests and in the built-in simulator. It knows nothing about
MAVLink or the agent; the in-process autopilot backend and the MAVLink simulator drive it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from agent.autopilot.base import scurve_peak_m_s, scurve_ramp, travel_time_s


def _ramp_m_s(t_s: float, peak_m_s: float, a_max: float | None, j_max: float | None) -> tuple[float, float]:
    """Speed and distance ``t_s`` into the ramp from rest to ``peak_m_s`` (``scurve_ramp``'s)."""
    t_ramp, d_ramp = scurve_ramp(peak_m_s, a_max, j_max)
    t = min(max(t_s, 0.0), t_ramp)
    if j_max is None:  # constant acceleration
        a = a_max if a_max is not None else math.inf
        return a * t, a * t * t / 2.0
    t1 = t_ramp / 2.0 if a_max is None or peak_m_s <= a_max * a_max / j_max else a_max / j_max  # jerk phase
    if t <= t1:
        return j_max * t * t / 2.0, j_max * t**3 / 6.0
    if t <= t_ramp - t1:  # constant acceleration between the jerk phases
        v1, d1 = j_max * t1 * t1 / 2.0, j_max * t1**3 / 6.0
        a = j_max * t1
        return v1 + a * (t - t1), d1 + v1 * (t - t1) + a * (t - t1) ** 2 / 2.0
    left = t_ramp - t  # the last jerk phase, mirrored from the end of the ramp
    return peak_m_s - j_max * left * left / 2.0, d_ramp - (peak_m_s * left - j_max * left**3 / 6.0)


@dataclass(frozen=True)
class _Leg:
    """One rest-to-rest S-curve from ``start`` to ``end``, entered ``t0_s`` into its ramp (the
    vehicle was already moving at that ramp's speed when the leg began)."""

    start: tuple[float, float]
    end: tuple[float, float]
    v_max: float
    a_max: float | None
    j_max: float | None
    length_m: float  # of the whole S-curve, the part already behind (d0_m) included
    d0_m: float
    t0_s: float
    peak_m_s: float
    t_ramp_s: float
    d_ramp_m: float

    @classmethod
    def plan(
        cls,
        start: tuple[float, float],
        end: tuple[float, float],
        v0_m_s: float,
        v_max: float,
        a_max: float | None,
        j_max: float | None,
    ) -> _Leg:
        distance = math.hypot(end[0] - start[0], end[1] - start[1])
        v0 = min(max(v0_m_s, 0.0), v_max)
        t0 = 0.0
        if v0 > 0.0:  # where on the ramp to v_max the vehicle already is
            lo, hi = 0.0, scurve_ramp(v_max, a_max, j_max)[0]
            for _ in range(50):
                mid = (lo + hi) / 2.0
                lo, hi = (mid, hi) if _ramp_m_s(mid, v_max, a_max, j_max)[0] < v0 else (lo, mid)
            t0 = lo
        d0 = _ramp_m_s(t0, v_max, a_max, j_max)[1] if t0 > 0 else 0.0
        peak = scurve_peak_m_s(distance + d0, v_max, a_max, j_max)
        if peak < v_max and t0 > 0:  # too close to reach the ramp's speed again: start from rest
            t0, d0, peak = 0.0, 0.0, scurve_peak_m_s(distance, v_max, a_max, j_max)
        t_ramp, d_ramp = scurve_ramp(peak, a_max, j_max)
        return cls(start, end, v_max, a_max, j_max, distance + d0, d0, t0, peak, t_ramp, d_ramp)

    @property
    def duration_s(self) -> float:
        if self.peak_m_s <= 0.0:
            return 0.0
        return 2.0 * self.t_ramp_s + (self.length_m - 2.0 * self.d_ramp_m) / self.peak_m_s - self.t0_s

    def along_m(self, t_s: float) -> float:
        """How far along the leg the vehicle is ``t_s`` after the leg began."""
        total = self.duration_s + self.t0_s
        tau = t_s + self.t0_s
        if self.peak_m_s <= 0.0 or tau >= total:
            return self.length_m - self.d0_m
        if tau < self.t_ramp_s:
            d = _ramp_m_s(tau, self.peak_m_s, self.a_max, self.j_max)[1]
        elif tau <= total - self.t_ramp_s:
            d = self.d_ramp_m + self.peak_m_s * (tau - self.t_ramp_s)
        else:
            d = self.length_m - _ramp_m_s(total - tau, self.peak_m_s, self.a_max, self.j_max)[1]
        return d - self.d0_m

    def point(self, t_s: float) -> tuple[float, float]:
        length = self.length_m - self.d0_m
        if length <= 0.0:
            return self.end
        f = min(1.0, max(0.0, self.along_m(t_s) / length))
        return (self.start[0] + f * (self.end[0] - self.start[0]), self.start[1] + f * (self.end[1] - self.start[1]))


@dataclass
class KinematicVehicle:
    """A point vehicle that flies at ``speed_m_s`` in straight lines and climbs at ``climb_m_s``.

    With ``accel_m_s2`` (and ``jerk_m_s3``) a horizontal leg is an S-curve from rest to rest at
    up to ``speed_m_s``, begun ``response_s`` after the target was given, as ArduCopter's
    position controller flies it; a target or speed changed in flight starts a new S-curve from
    the speed the vehicle has. Without, the speed is reached and lost at once.

    Time only passes when ``advance`` or ``fly_to`` is called: ``time_s`` is simulated.
    """

    start_xy_m: tuple[float, float]
    speed_m_s: float = 2.0
    climb_m_s: float = 1.0
    accel_m_s2: float | None = None
    jerk_m_s3: float | None = None
    response_s: float = 0.0
    x_m: float = field(init=False)
    y_m: float = field(init=False)
    alt_m: float = field(init=False, default=0.0)
    time_s: float = field(init=False, default=0.0)
    distance_m: float = field(init=False, default=0.0)
    target: tuple[float, float, float] | None = field(init=False, default=None)
    velocity_m_s: tuple[float, float] = field(init=False, default=(0.0, 0.0))  # horizontal, S-curve legs
    _leg: _Leg | None = field(init=False, default=None, repr=False)
    _leg_s: float = field(init=False, default=0.0, repr=False)
    _wait_s: float = field(init=False, default=0.0, repr=False)
    _pending: tuple[float, float] | None = field(init=False, default=None, repr=False)

    def __post_init__(self) -> None:
        if not self.speed_m_s > 0:
            raise ValueError(f"expected speed_m_s > 0, got {self.speed_m_s}")
        if not self.climb_m_s > 0:
            raise ValueError(f"expected climb_m_s > 0, got {self.climb_m_s}")
        for name in ("accel_m_s2", "jerk_m_s3"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise ValueError(f"expected {name} > 0 or None, got {value}")
        if not self.response_s >= 0:
            raise ValueError(f"expected response_s >= 0, got {self.response_s}")
        self.x_m, self.y_m = float(self.start_xy_m[0]), float(self.start_xy_m[1])

    @property
    def limited(self) -> bool:
        """True when legs are S-curves (an acceleration or jerk limit is set)."""
        return self.accel_m_s2 is not None or self.jerk_m_s3 is not None

    @property
    def position_m(self) -> tuple[float, float, float]:
        return (self.x_m, self.y_m, self.alt_m)

    def set_target(self, x_m: float, y_m: float, alt_m: float) -> None:
        """Head for a point; ``advance`` moves towards it."""
        self.target = (float(x_m), float(y_m), float(alt_m))

    def time_to(self, x_m: float, y_m: float, alt_m: float | None = None) -> float:
        """Seconds to reach a point from here: horizontal and vertical legs flown in turn."""
        distance_m = math.hypot(x_m - self.x_m, y_m - self.y_m)
        if self.limited and distance_m > 0:
            horizontal_s = self.response_s + travel_time_s(distance_m, self.speed_m_s, self.accel_m_s2, self.jerk_m_s3)
        else:
            horizontal_s = distance_m / self.speed_m_s
        vertical_s = 0.0 if alt_m is None else abs(alt_m - self.alt_m) / self.climb_m_s
        return horizontal_s + vertical_s

    @property
    def at_target(self) -> bool:
        return self.target is None or self.time_to(*self.target) == 0.0

    def advance(self, dt_s: float) -> None:
        """Let ``dt_s`` seconds pass, moving towards the target (climb first, then cruise)."""
        if dt_s < 0:
            raise ValueError(f"expected dt_s >= 0, got {dt_s}")
        self.time_s += dt_s
        if self.target is None:
            return
        tx, ty, talt = self.target
        left_s = dt_s
        dz = talt - self.alt_m
        if dz != 0.0:
            climb_s = abs(dz) / self.climb_m_s
            step_s = min(left_s, climb_s)
            self.alt_m += math.copysign(step_s * self.climb_m_s, dz)
            if step_s == climb_s:
                self.alt_m = talt
            left_s -= step_s
        dx, dy = tx - self.x_m, ty - self.y_m
        dist_m = math.hypot(dx, dy)
        if self.limited:
            self._advance_leg(left_s, tx, ty)
            return
        if left_s <= 0.0 or dist_m == 0.0:
            return
        step_m = min(dist_m, left_s * self.speed_m_s)
        self.x_m += dx / dist_m * step_m
        self.y_m += dy / dist_m * step_m
        if step_m == dist_m:
            self.x_m, self.y_m = tx, ty
        self.distance_m += step_m

    def _advance_leg(self, dt_s: float, tx: float, ty: float) -> None:
        """``dt_s`` seconds along the S-curve to (tx, ty). A new target is taken up ``response_s``
        later (the vehicle flies on along the leg it had meanwhile), then planned from the speed
        the vehicle has; a new speed is planned with at once."""
        leg = self._leg
        if leg is None or leg.end != (tx, ty):
            if self._pending != (tx, ty):
                self._pending, self._wait_s = (tx, ty), self.response_s
            wait = min(dt_s, self._wait_s)
            if wait > 0.0:
                self._wait_s -= wait
                dt_s -= wait
                if leg is not None:
                    self._fly_leg(leg, wait)
                else:
                    self.velocity_m_s = (0.0, 0.0)
                if dt_s <= 0.0:
                    return
            leg = self._plan(tx, ty)
            self._pending = None
        elif leg.v_max != self.speed_m_s:
            leg = self._plan(tx, ty)
        if dt_s > 0.0:
            self._fly_leg(leg, dt_s)

    def _plan(self, tx: float, ty: float) -> _Leg:
        vx, vy = self.velocity_m_s
        d = math.hypot(tx - self.x_m, ty - self.y_m)
        v0 = max(0.0, (vx * (tx - self.x_m) + vy * (ty - self.y_m)) / d) if d > 0 else 0.0
        self._leg = _Leg.plan((self.x_m, self.y_m), (tx, ty), v0, self.speed_m_s, self.accel_m_s2, self.jerk_m_s3)
        self._leg_s = 0.0
        return self._leg

    def _fly_leg(self, leg: _Leg, dt_s: float) -> None:
        self._leg_s += dt_s
        x, y = leg.point(self._leg_s) if self._leg_s < leg.duration_s else leg.end
        self.distance_m += math.hypot(x - self.x_m, y - self.y_m)
        self.velocity_m_s = (0.0, 0.0) if (x, y) == leg.end else ((x - self.x_m) / dt_s, (y - self.y_m) / dt_s)
        self.x_m, self.y_m = x, y

    def fly_to(self, x_m: float, y_m: float, alt_m: float) -> float:
        """Fly to a point and return the seconds it took."""
        self.set_target(x_m, y_m, alt_m)
        dt_s = self.time_to(x_m, y_m, alt_m)
        self.advance(dt_s)
        self.x_m, self.y_m, self.alt_m = x_m, y_m, alt_m
        return dt_s

    def hold(self, dt_s: float) -> None:
        """Hover in place for ``dt_s`` seconds."""
        self.target = None
        self.velocity_m_s, self._leg, self._pending = (0.0, 0.0), None, None
        self.advance(dt_s)
