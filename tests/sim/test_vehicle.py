import math

import pytest

from agent.autopilot.base import travel_time_s
from sim.vehicle import KinematicVehicle


def test_flies_straight_at_constant_speed():
    v = KinematicVehicle(start_xy_m=(0.0, 0.0), speed_m_s=2.0)
    v.alt_m = 7.0
    dt = v.fly_to(30.0, 40.0, 7.0)
    assert dt == pytest.approx(25.0)
    assert v.time_s == pytest.approx(25.0)
    assert v.distance_m == pytest.approx(50.0)
    assert (v.x_m, v.y_m) == (30.0, 40.0)


def test_advance_moves_part_way_and_climbs_first():
    v = KinematicVehicle(start_xy_m=(0.0, 0.0), speed_m_s=2.0, climb_m_s=1.0)
    v.set_target(10.0, 0.0, 2.0)
    v.advance(1.0)
    assert v.alt_m == pytest.approx(1.0) and v.x_m == 0.0
    v.advance(2.0)
    assert v.alt_m == pytest.approx(2.0) and v.x_m == pytest.approx(2.0)
    v.advance(100.0)
    assert v.x_m == 10.0 and v.at_target


def test_hold_only_passes_time():
    v = KinematicVehicle(start_xy_m=(1.0, 2.0))
    v.hold(3.5)
    assert v.time_s == 3.5 and (v.x_m, v.y_m) == (1.0, 2.0)


def test_rejects_bad_speed_and_negative_time():
    with pytest.raises(ValueError, match="speed_m_s"):
        KinematicVehicle(start_xy_m=(0, 0), speed_m_s=0)
    v = KinematicVehicle(start_xy_m=(0, 0))
    with pytest.raises(ValueError, match="dt_s"):
        v.advance(-1)


def test_time_to_matches_fly_to():
    v = KinematicVehicle(start_xy_m=(0.0, 0.0), speed_m_s=2.0)
    expected = v.time_to(3.0, 4.0, 7.0)
    assert expected == pytest.approx(2.5 + 7.0)
    assert v.fly_to(3.0, 4.0, 7.0) == pytest.approx(expected)
    assert math.isclose(v.time_s, expected)


def test_an_scurve_leg_arrives_in_its_travel_time_and_replans_smoothly() -> None:
    v = KinematicVehicle((0.0, 0.0), speed_m_s=2.0, accel_m_s2=2.5, jerk_m_s3=5.0, response_s=0.35)
    v.alt_m = 7.0
    assert v.time_to(12.0, 0.0, 7.0) == pytest.approx(0.35 + travel_time_s(12.0, 2.0, 2.5, 5.0))
    v.set_target(12.0, 0.0, 7.0)
    steps = round(v.time_to(12.0, 0.0, 7.0) / 0.01)
    xs = []
    for _ in range(steps - 5):
        v.advance(0.01)
        xs.append(v.x_m)
    assert not v.at_target and 11.9 < v.x_m < 12.0
    v.advance(0.06)
    assert v.position_m == (12.0, 0.0, 7.0) and v.at_target and v.velocity_m_s == (0.0, 0.0)
    assert all(b >= a for a, b in zip(xs, xs[1:]))  # never backwards
    assert v.distance_m == pytest.approx(12.0)
    # A speed change in flight: a new S-curve from the speed the vehicle has, no jump in position or speed.
    v.set_target(40.0, 0.0, 7.0)
    for _ in range(300):
        v.advance(0.01)
    before = (v.x_m, v.velocity_m_s[0])
    v.speed_m_s = 1.0
    v.advance(0.01)
    assert v.x_m - before[0] == pytest.approx(before[1] * 0.01, abs=0.01)
    for _ in range(200):
        v.advance(0.01)
    assert v.velocity_m_s[0] == pytest.approx(1.0, abs=1e-6)
