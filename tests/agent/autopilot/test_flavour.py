"""PX4's conventions on the wire, as PX4 SITL SIH (main of 2026-03) showed them: the reposition's
change-mode bit only while the latest HEARTBEAT shows the agent's mode, integer parameters sent
bytewise, and its RTL timed from its parameters against the returns it flew."""

from __future__ import annotations

import struct

import pytest

from agent.autopilot.base import PilotOverrideError
from agent.autopilot.codec import mavlink2 as m2
from agent.autopilot.flavour import ARDUCOPTER, PX4, describe_return, param_value, px4_return, reposition_flags


def test_px4_gets_the_change_mode_bit_only_while_the_latest_heartbeat_shows_the_agents_mode() -> None:
    assert reposition_flags(PX4, PX4.custom_mode("AUTO_LOITER")) == m2.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
    assert reposition_flags(PX4, PX4.custom_mode("AUTO_TAKEOFF")) == m2.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
    for pilot in ("POSCTL", "ALTCTL", "AUTO_RTL", "MANUAL"):
        with pytest.raises(PilotOverrideError, match=f"shows {pilot}.*nothing sent"):
            reposition_flags(PX4, PX4.custom_mode(pilot))
    with pytest.raises(PilotOverrideError, match="shows nothing"):
        reposition_flags(PX4, None)
    # ArduPilot: never the bit, whatever the mode (it refuses a reposition outside GUIDED)
    assert reposition_flags(ARDUCOPTER, ARDUCOPTER.custom_mode("LOITER")) == 0


def bytewise(value: int) -> float:
    return float(struct.unpack("<f", struct.pack("<i", value))[0])


def test_px4_integer_parameters_are_read_by_their_type_and_floats_and_ardupilot_as_they_come() -> None:
    # as PX4 SIH sent COM_LOW_BAT_ACT (3) and GF_ACTION (2): 4.2039e-45 and 2.8026e-45
    assert bytewise(3) == pytest.approx(4.2039e-45, rel=1e-3)
    assert param_value(PX4, bytewise(3), m2.MAV_PARAM_TYPE_INT32) == 3.0
    assert param_value(PX4, bytewise(2), m2.MAV_PARAM_TYPE_INT32) == 2.0
    assert param_value(PX4, bytewise(-1), m2.MAV_PARAM_TYPE_INT32) == -1.0
    assert param_value(PX4, struct.unpack("<f", bytes([200, 0, 0, 0]))[0], m2.MAV_PARAM_TYPE_UINT8) == 200.0
    assert param_value(PX4, 30.0, m2.MAV_PARAM_TYPE_REAL32) == 30.0
    assert param_value(ARDUCOPTER, 3.0, m2.MAV_PARAM_TYPE_INT8) == 3.0  # ArduPilot casts


@pytest.mark.parametrize(
    ("distance_m", "return_alt_m", "flown_s"),
    # PX4 SIH at x5, default parameters, from 7 m: RTL commanded to disarmed, vehicle seconds
    [(35.7, 30.0, 59.4), (10.7, 30.0, 51.4), (9.9, 30.0, 48.8), (6.2, 7.0, 21.8)],
)
def test_px4s_return_is_timed_at_or_a_little_above_what_it_flew(
    distance_m: float, return_alt_m: float, flown_s: float
) -> None:
    profile = px4_return({})  # PX4's defaults, as this build answers them
    assert profile.return_alt_m(distance_m, 7.0) == pytest.approx(return_alt_m)
    reserved_s = profile.time_s(distance_m, 7.0, speed_m_s=2.0, climb_m_s=1.0)
    assert flown_s <= reserved_s <= flown_s + 7.0, reserved_s


def test_px4s_return_altitude_follows_its_cone_near_home_and_its_parameters() -> None:
    p = px4_return({"RTL_RETURN_ALT": 30.0, "RTL_MIN_DIST": 20.0, "RTL_CONE_ANG": 45.0, "NAV_ACC_RAD": 2.0})
    assert p.return_alt_m(1.0, 0.5) == pytest.approx(2.0)  # within NAV_ACC_RAD: twice the distance
    assert p.return_alt_m(12.0, 7.0) == pytest.approx(12.0)  # on the cone
    assert p.return_alt_m(3.0, 7.0) == pytest.approx(7.0)  # never below where it is
    assert p.return_alt_m(25.0, 7.0) == pytest.approx(30.0)  # beyond RTL_MIN_DIST: RTL_RETURN_ALT
    assert px4_return({"RTL_CONE_ANG": 0.0}).return_alt_m(3.0, 7.0) == pytest.approx(30.0)  # no cone
    # a lower return altitude, a delay above home: both in the time
    low = px4_return({"RTL_RETURN_ALT": 10.0, "RTL_LAND_DELAY": 5.0})
    assert low.time_s(30.0, 7.0, speed_m_s=2.0, climb_m_s=1.0) < p.time_s(30.0, 7.0, speed_m_s=2.0, climb_m_s=1.0)
    assert low.loiter_s == 5.0
    assert describe_return(p).startswith("RTL: at up to 30 m (cone 45°, at least")
