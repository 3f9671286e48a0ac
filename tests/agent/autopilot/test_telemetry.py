"""Telemetry folded in one message at a time: the speed the positions show, and a frame of a
message id the dialect does not know attributed to its sender (PX4's EVENT and its kin)."""

from __future__ import annotations

from typing import Any

import pytest

from agent.autopilot.codec import MavlinkCodec
from agent.autopilot.codec import mavlink2 as m2
from agent.autopilot.telemetry import M_PER_DEG, Telemetry, Track


def test_the_track_gives_the_speed_over_its_last_second() -> None:
    track = Track()
    assert track.speed_m_s() is None
    for ms in range(0, 1001, 100):  # 1 m north in one second
        track.add(ms, 47.0 + (ms / 1000.0) / M_PER_DEG, 8.5)
    assert track.speed_m_s() == pytest.approx(1.0, rel=1e-3)
    for ms in range(1100, 2201, 100):  # then still
        track.add(ms, 47.0 + 1.0 / M_PER_DEG, 8.5)
    assert track.speed_m_s() == pytest.approx(0.0, abs=1e-6)
    track.add(2200, 48.0, 8.5)  # a repeated clock is not a new point
    assert track.speed_m_s() == pytest.approx(0.0, abs=1e-6)


def test_an_unknown_message_id_is_attributed_to_its_sender_and_counted() -> None:
    px4 = m2.MAVLink(None, srcSystem=7, srcComponent=1)
    frame = bytearray(px4.heartbeat_encode(2, 12, 0, 0, 0).pack(px4))
    frame[7:10] = (411).to_bytes(3, "little")  # CURRENT_EVENT_SEQUENCE, not in the dialect
    agent = MavlinkCodec(system_id=1, component_id=191)
    (msg,) = agent.feed(bytes(frame))
    assert msg.get_type() == "UNKNOWN_411"
    assert (msg.get_srcSystem(), msg.get_srcComponent()) == (7, 1)
    assert agent.counters.unknown == 1
    # with a key its signature cannot be checked: it is dropped
    signed = MavlinkCodec(system_id=1, component_id=191, signing_key=bytes(32))
    assert signed.feed(bytes(frame)) == [] and signed.counters.unknown == 1


def test_px4s_clock_is_its_positions_alone_so_a_system_time_ahead_of_them_drops_nothing() -> None:
    from agent.autopilot.guard import TelemetryGuard
    from agent.autopilot.telemetry import PX4_CLOCK_SOURCES, Telemetry

    mav = m2.MAVLink(None, srcSystem=1, srcComponent=1)

    def gpi(ms: int) -> Any:
        return mav.global_position_int_encode(ms, 473977430, 85455930, 496000, 7000, 0, 0, 0, 0)

    # PX4: SYSTEM_TIME is stamped when it is sent, a position with its estimate's time, a little earlier
    stream = [gpi(1000), mav.system_time_encode(0, 1012), gpi(1008), gpi(1104)]
    for sources, dropped in ((None, 1), (PX4_CLOCK_SOURCES, 0)):
        guard, tm = TelemetryGuard(), Telemetry()
        if sources is not None:
            guard.clock_sources = tm.clock_sources = sources
        for i, msg in enumerate(stream):
            if guard.admit(msg, now_s=i * 0.1):
                tm.update(msg)
        assert guard.filter.rejected.get("clock backwards", 0) == dropped
        assert tm.time_boot_ms == 1104


def test_one_model_fed_by_messages_or_by_a_backends_own_streams() -> None:
    """The pymavlink backend folds HEARTBEATs in whole; MAVSDK folds in the mode alone (debounced
    the same way) and sets arming and landed state from its own streams: the same answers."""
    ap = m2.MAVLink(None, srcSystem=1, srcComponent=1)
    guided, loiter = 4, 5
    by_message, by_streams = Telemetry(), Telemetry()
    for tm in (by_message, by_streams):
        assert not tm.has_position and not tm.armed and not tm.in_air
    by_message.update(ap.heartbeat_encode(2, 3, m2.MAV_MODE_FLAG_SAFETY_ARMED, guided, 4))
    by_streams.heartbeat(guided, False)
    by_streams.set_armed(True)
    by_message.update(ap.extended_sys_state_encode(0, m2.MAV_LANDED_STATE_IN_AIR))
    by_streams.set_in_air(True)
    for tm in (by_message, by_streams):
        tm.heartbeat(loiter, tm.armed)  # a pilot's switch: believed at its second HEARTBEAT
        assert tm.custom_mode == guided
        tm.heartbeat(loiter, tm.armed)
        assert (tm.custom_mode, tm.mode_changes, tm.armed, tm.in_air) == (loiter, 2, True, True)
    by_streams.set_armed(False)
    by_streams.set_in_air(False)
    assert not by_streams.armed and not by_streams.in_air
    by_streams.positions += 1  # a position report before the fix: NaN degrees are no position
    assert not by_streams.has_position
