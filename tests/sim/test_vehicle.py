import math

import pytest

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
