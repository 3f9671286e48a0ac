"""The stop and abandon decisions: one policy, one ``StopReason``, today's words in the journal."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from agent.autopilot.base import VehicleState
from agent.mission.policy import FailsafePolicy, before_leg, while_passing
from agent.stop_reason import StopReason

POLICY = FailsafePolicy(link_lost_give_up_s=30.0, on_pilot_override="resume", battery_reserve_pct=20.0)
AIR = VehicleState(x_m=1.0, y_m=2.0, alt_m=7.0, time_s=0.0, armed=True, in_air=True, mode="LOITER", in_control=False)


def test_the_stop_reasons_write_the_journals_words() -> None:
    words = {
        "budget", "return reserve", "battery reserve", "map complete", "map certain", "no admissible waypoint",
        "camera failed", "lawnmower complete", "random complete", "oracle complete", "link lost", "pilot override",
        "telemetry implausible", "autopilot error", "interrupted", "disk full", "journal error", "error",
    }  # fmt: skip
    assert {r.value for r in StopReason} == words
    assert StopReason("map complete") is StopReason.MAP_COMPLETE
    assert f"{StopReason.RETURN_RESERVE}" == "return reserve" == str(StopReason.RETURN_RESERVE)
    assert json.dumps({"stop_reason": StopReason.LINK_LOST}) == '{"stop_reason": "link lost"}'


def _before(**kw):
    args = dict(
        left_s=100.0,
        frames_failed=0,
        max_failed_frames=10,
        needed_s=50.0,
        battery_pct=90.0,
        mean_variance_below=None,
        mean_variance=lambda: pytest.fail("asked without a threshold"),
    )
    return before_leg(POLICY, **{**args, **kw})


@pytest.mark.parametrize(
    ("kw", "reason"),
    [
        ({}, None),
        ({"left_s": 0.0, "frames_failed": 10, "battery_pct": 5.0}, StopReason.BUDGET),  # the budget first
        ({"frames_failed": 10, "needed_s": 500.0}, StopReason.CAMERA_FAILED),
        ({"needed_s": 100.5, "battery_pct": 5.0}, StopReason.RETURN_RESERVE),
        ({"battery_pct": 20.0}, StopReason.BATTERY_RESERVE),  # at the reserve
        ({"battery_pct": None}, None),  # not reported
        ({"mean_variance_below": 0.1, "mean_variance": lambda: 0.1}, StopReason.MAP_CERTAIN),
        ({"mean_variance_below": 0.1, "mean_variance": lambda: 0.2}, None),
    ],
)
def test_what_ends_a_mission_before_a_leg(kw, reason) -> None:
    assert _before(**kw) is reason


@pytest.mark.parametrize(
    ("policy", "vehicle", "lost_s", "left_s", "reason"),
    [
        (POLICY, replace(AIR, link_ok=False), 30.5, 10.0, StopReason.LINK_LOST),
        (POLICY, replace(AIR, link_ok=False), 29.5, -1.0, None),  # lost, not yet given up: nothing else counts
        (POLICY, AIR, None, 10.0, None),
        (POLICY, AIR, None, 0.0, StopReason.BUDGET),
        (POLICY, replace(AIR, battery_remaining_pct=19.0), None, 10.0, StopReason.BATTERY_RESERVE),
        (replace(POLICY, on_pilot_override="end"), AIR, None, 10.0, StopReason.PILOT_OVERRIDE),
        (replace(POLICY, on_pilot_override="end"), replace(AIR, in_control=True), None, 0.0, None),
    ],
)
def test_what_ends_a_mission_while_someone_else_flies(policy, vehicle, lost_s, left_s, reason) -> None:
    why = while_passing(policy, vehicle, lost_s, left_s)
    assert (None if why is None else why[0]) is reason
    if why is not None:
        assert why[1]  # a message for the journal


def test_the_battery_reserve_is_one_rule() -> None:
    assert POLICY.at_battery_reserve(20.0) and POLICY.at_battery_reserve(3.0)
    assert not POLICY.at_battery_reserve(20.1) and not POLICY.at_battery_reserve(None)
    assert POLICY.telemetry_given_up(10.01) and not POLICY.telemetry_given_up(10.0)
