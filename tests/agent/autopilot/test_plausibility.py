"""Telemetry judged before it is believed: the plausibility filter, the mode debounce and the
autopilot failsafe parameters, as pure logic over numbers."""

from __future__ import annotations

import pytest

from agent.autopilot.debounce import FLAPS_KEPT, ModeDebounce
from agent.autopilot.failsafe_params import judge_failsafes, missing
from agent.autopilot.plausibility import Fix, PlausibilityFilter, PlausibilityLimits, ground_distance_m

INT32_MAX = 2**31 - 1
LAT, LON = -35.363262, 149.165237
M_PER_DEG_LAT = 111_195.0  # on the 6371 km sphere


def fix(t_s: float, north_m: float = 0.0, alt_m: float = 7.0) -> Fix:
    return Fix(round(t_s * 1000), LAT + north_m / M_PER_DEG_LAT, LON, alt_m)


def clean_track(f: PlausibilityFilter, seconds: int = 20, speed_m_s: float = 10.0) -> float:
    """A vehicle flying north at ``speed_m_s``, 10 fixes a second; returns the last north."""
    north = 0.0
    for i in range(seconds * 10):
        north = speed_m_s * i / 10
        assert f.position(fix(i / 10, north), i / 10) is None
    return north


def test_a_clean_track_is_believed_and_the_int32_extremes_are_not() -> None:
    f = PlausibilityFilter()
    north = clean_track(f)
    assert f.total_rejected == 0 and f.accepted == 200
    t = 20.0
    spoofs = [
        (Fix(INT32_MAX, LAT, LON, 7.0), "clock jump"),  # 2,147,483 s after 20 s
        (Fix(round(t * 1000), INT32_MAX / 1e7, INT32_MAX / 1e7, 7.0), "off the Earth"),  # 214.7°
        (Fix(round(t * 1000), -(2**31) / 1e7, LON, 7.0), "off the Earth"),
        (Fix(round(t * 1000), LAT + north / M_PER_DEG_LAT, LON, INT32_MAX / 1000), "altitude jump"),
        (fix(t, north + 500.0), "position jump"),  # 500 m in 0.1 s
        (fix(5.0, north), "clock backwards"),
    ]
    for spoof, why in spoofs:
        assert f.position(spoof, t) == why
    assert f.total_rejected == len(spoofs)
    # The reference is still the last fix believed: the track goes on as if nothing came.
    assert f.position(fix(20.1, north + 1.0), 20.1) is None


def test_a_sped_up_simulator_clock_passes_and_a_stalled_local_clock_bounds_it() -> None:
    f = PlausibilityFilter()
    assert f.clock(1000, 0.0) is None
    assert f.clock(1000 + 20 * 500, 0.5) is None  # 20x: 10 vehicle s in 0.5 local s
    assert f.clock(11_000 + 200_000, 1.0) == "clock jump"  # 200 s in 0.5 s is 400x
    assert f.clock(11_000 + 1_000, 1.0) is None
    assert f.clock(12_000 + 4_000, 1.0) is None  # a 4 s backlog delivered at once: within the 5 s slack
    assert f.clock(16_000 + 6_000, 1.0) == "clock jump"


def test_a_reading_that_repeats_the_clock_does_not_move_the_reference_on() -> None:
    f = PlausibilityFilter()
    assert f.position(fix(10.0), 0.0) is None
    for i in range(1, 50):  # positions stamped with the same, last clock, for 4.9 s
        assert f.position(fix(10.0), i * 0.1) is None
    assert f.clock(10_000 + 400_000, 4.95) is None  # 400 s: within 100x the 4.95 s since it was first seen


def test_no_fix_yet_is_not_a_reference_and_a_reference_outside_the_field_is_forgotten() -> None:
    f = PlausibilityFilter()
    for i in range(20):  # ArduPilot before its EKF has an origin: lat = lon = 0, no fix, not implausible
        assert f.position(Fix(i * 100, 0.0, 0.0, 0.0), i * 0.1) == "no fix"
    assert f.position(fix(2.0), 2.0) is None  # the first fix, thousands of km from (0, 0)
    assert f.no_fix == 20 and f.total_rejected == 0
    g = PlausibilityFilter()
    assert g.position(Fix(0, 1.0, 1.0, 0.0), 0.0) is None  # believed before the field was known
    assert g.position(fix(0.1), 0.1) == "position jump"
    g.set_neighbourhood(LAT, LON, 300.0)  # the reference is outside: forgotten
    assert g.position(fix(0.2), 0.2) is None and g.position(fix(0.3, 1.0), 0.3) is None


def test_outside_the_fields_neighbourhood_is_dropped() -> None:
    f = PlausibilityFilter()
    f.set_neighbourhood(LAT, LON, 300.0)
    assert f.position(fix(0.0, 250.0), 0.0) is None
    g = PlausibilityFilter()
    g.set_neighbourhood(LAT, LON, 300.0)
    assert g.position(fix(0.0, 350.0), 0.0) == "outside the neighbourhood"
    assert ground_distance_m(LAT, LON, LAT + 350.0 / M_PER_DEG_LAT, LON) == pytest.approx(350.0, rel=1e-3)


def test_a_sustained_stream_is_told_from_a_few_spoofs() -> None:
    f = PlausibilityFilter(PlausibilityLimits(sustained_count=10, window_s=5.0))
    clean_track(f, seconds=2)
    for i in range(9):  # nine in 4.5 s: dropped, counted, not yet a stream
        f.position(fix(2.0, 1e4), 2.0 + i * 0.5)
    assert f.total_rejected == 9 and not f.sustained(6.0)
    f.position(fix(2.0, 1e4), 6.1)
    assert f.sustained(6.1)
    assert not f.sustained(12.0)  # they age out of the window
    with pytest.raises(ValueError, match="max_speed_m_s must be a finite number > 0"):
        PlausibilityLimits(max_speed_m_s=float("inf"))


GUIDED, LOITER, RTL = 4, 5, 6


def test_a_lone_heartbeat_claiming_another_mode_is_a_flap_and_a_pilots_switch_is_not() -> None:
    d = ModeDebounce()
    assert d.heartbeat(GUIDED, True) == (GUIDED, True)
    for _ in range(7):  # a spoofed LOITER between the autopilot's own GUIDED heartbeats
        assert d.heartbeat(LOITER, True) == (GUIDED, True)
        assert d.heartbeat(GUIDED, True) == (GUIDED, True)
    assert d.flaps == 7 and d.flapped == [(LOITER, True)] * 7  # the words dropped, for the summary
    assert d.heartbeat(LOITER, True) == (GUIDED, True)  # the pilot's switch: the next one confirms it
    assert d.heartbeat(LOITER, True) == (LOITER, True)
    assert d.flaps == 7
    d.expect(custom_mode=RTL)  # commanded and accepted: believed at once
    assert d.heartbeat(RTL, True) == (RTL, True)
    assert d.heartbeat(RTL, False) == (RTL, True)  # touchdown, confirmed by the next one
    assert d.heartbeat(RTL, False) == (RTL, False)
    for _ in range(20):  # the first few flaps are kept by name, all are counted
        d.heartbeat(GUIDED, False)
        d.heartbeat(RTL, False)
    assert d.flaps == 27 and len(d.flapped) == FLAPS_KEPT


def test_the_failsafes_for_a_dead_agent_are_judged_from_the_parameters() -> None:
    good = {"FS_GCS_ENABLE": 1, "MAV_GCS_SYSID": 1, "FS_OPTIONS": 0, "BATT_FS_LOW_ACT": 2, "BATT_FS_CRT_ACT": 1,
            "FENCE_ENABLE": 1, "FENCE_ACTION": 1}  # fmt: skip
    assert missing(judge_failsafes("ArduPilot", good, agent_system_id=1)) == []
    # ArduPilot's defaults: nothing notices a dead agent.
    defaults = {**good, "FS_GCS_ENABLE": 0, "MAV_GCS_SYSID": 255, "BATT_FS_LOW_ACT": 0, "BATT_FS_CRT_ACT": 0,
                "FENCE_ENABLE": 0}  # fmt: skip
    assert [f.name for f in missing(judge_failsafes("ArduPilot", defaults, agent_system_id=1))] == [
        "GCS heartbeat loss",
        "battery",
        "fence",
    ]
    # On, but watching a ground station's heartbeat, not the agent's.
    (gcs,) = missing(judge_failsafes("ArduPilot", {**good, "MAV_GCS_SYSID": 255}, agent_system_id=1))
    assert "it watches system 255, the agent is system 1" in gcs.describe()
    unknown = judge_failsafes("ArduPilot", {}, agent_system_id=1)  # no answer: off
    assert len(missing(unknown)) == 3 and "FS_GCS_ENABLE=?" in unknown[0].describe()
    px4 = {"NAV_DLL_ACT": 2, "COM_OBL_RC_ACT": 2, "COM_OF_LOSS_T": 1.0, "COM_LOW_BAT_ACT": 3, "GF_ACTION": 3}
    assert missing(judge_failsafes("PX4", px4, agent_system_id=1)) == []
    off = missing(judge_failsafes("PX4", {**px4, "NAV_DLL_ACT": 0, "COM_OF_LOSS_T": 0}, agent_system_id=1))
    assert [f.name for f in off] == ["data link loss", "offboard loss"]
