"""Injected MAVLink traffic, in memory on a virtual clock: what an unsigned radio link lets anyone
send. Spoofed positions (the int32 extremes among them), a foreign autopilot's HEARTBEAT heard
before the agent connects, spoofed HEARTBEATs flapping the mode, and a forged DENIED
COMMAND_ACK for the mode change of the return. The mission flies as the clean one does (its
figures within 5 %), lands at home, and the summary counts each injection."""

from __future__ import annotations

import asyncio
import math
from typing import Any

import pytest
from mavlink_harness import SMALL, Flown, fly_in_memory, wait_until
from rich.console import Console
from virtual_clock import run_virtual

from agent.autopilot.codec import MavlinkCodec, MAVLinkMessage
from agent.autopilot.codec import mavlink2 as m2
from agent.cli import _summary_table
from agent.report import summarize
from sim.mavlink_vehicle import MavlinkVehicleServer

INT32_MAX, INT32_MIN = 2**31 - 1, -(2**31)
DATA = {**SMALL, "budget_s": 150.0}
SPOOFER = MavlinkCodec(system_id=1, component_id=1)  # the vehicle's own ids, unsigned
STRANGER = MavlinkCodec(system_id=7, component_id=1)


def to_agent(server: MavlinkVehicleServer, codec: MavlinkCodec, msg: MAVLinkMessage) -> None:
    """``msg`` reaches the agent's end of the link at once, as if the vehicle's radio carried it."""
    transport = server.links[0].transport
    assert transport is not None and transport.deliver is not None  # type: ignore[attr-defined]
    transport.deliver(codec.encode(msg))  # type: ignore[attr-defined]


def stranger_heartbeat() -> MAVLinkMessage:
    return STRANGER.mav.heartbeat_encode(
        m2.MAV_TYPE_QUADROTOR, m2.MAV_AUTOPILOT_ARDUPILOTMEGA, m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3
    )


def spoofed_positions(server: MavlinkVehicleServer) -> list[MAVLinkMessage]:
    sim, mav = server.sim, SPOOFER.mav
    ms = round(sim.boot_s * 1000)
    lat, lon = (round(float(v) * 1e7) for v in sim.geo.field_to_wgs84(*sim.vehicle.position_m[:2]))
    return [
        mav.global_position_int_encode(INT32_MAX, lat, lon, 591_000, 7000, 0, 0, 0, 0),  # clock 2,147,483 s
        mav.global_position_int_encode(ms, INT32_MAX, INT32_MAX, INT32_MAX, INT32_MAX, 0, 0, 0, 0),
        mav.global_position_int_encode(ms, INT32_MIN, INT32_MIN, INT32_MIN, INT32_MIN, 0, 0, 0, 0),
        mav.global_position_int_encode(ms, lat + 9_000, lon, 591_000, 7000, 0, 0, 0, 0),  # 100 m north, at once
        mav.global_position_int_encode(max(0, ms - 60_000), lat, lon, 591_000, 7000, 0, 0, 0, 0),  # a minute back
    ]


def inject(counts: dict[str, int]):
    async def during(server, flight, steps, events) -> None:
        await wait_until(lambda: len(steps) >= 3)
        for i in range(5):  # one a second: dropped, each, and never a sustained stream
            to_agent(server, SPOOFER, spoofed_positions(server)[i])
            counts["positions"] += 1
            await asyncio.sleep(1.0)
        loiter = server.sim.flavour.custom_mode("LOITER")
        armed = m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | m2.MAV_MODE_FLAG_SAFETY_ARMED
        for _ in range(7):  # a HEARTBEAT claiming LOITER between the autopilot's own, 7 times
            to_agent(server, SPOOFER, SPOOFER.mav.heartbeat_encode(m2.MAV_TYPE_QUADROTOR, 3, armed, loiter, 4))
            counts["flaps"] += 1
            to_agent(server, STRANGER, stranger_heartbeat())
            counts["stranger"] += 1
            await asyncio.sleep(2.0)

    return during


def forge_denied_return(server: MavlinkVehicleServer, counts: dict[str, int]) -> None:
    """Answer the agent's mode change to RTL with a forged DENIED before the vehicle answers."""
    rtl = server.sim.flavour.custom_mode("RTL")

    def on_command(msg: MAVLinkMessage) -> None:
        if msg.get_type() == "COMMAND_LONG" and msg.command == m2.MAV_CMD_DO_SET_MODE and int(msg.param2) == rtl:
            if counts["denied"] == 0:
                ack = SPOOFER.mav.command_ack_encode(msg.command, m2.MAV_RESULT_DENIED, 0, 0, 1, 191)
                to_agent(server, SPOOFER, ack)
                counts["denied"] += 1

    server.links[0].add_listener(on_command)


def fly(data: dict[str, Any], tmp_path, **kw: Any) -> Flown:
    return run_virtual(fly_in_memory(data, tmp_path, **kw))


def landed_at_home(flown: Flown) -> bool:
    x, y, z = flown.server.sim.vehicle.position_m
    return not flown.server.sim.armed and z == 0.0 and math.hypot(x, y) < 0.1


def test_injected_traffic_is_dropped_counted_and_the_mission_flies_as_the_clean_one(tmp_path) -> None:
    clean = fly(DATA, tmp_path / "clean")
    counts = {"positions": 0, "flaps": 0, "stranger": 0, "denied": 0}

    def setup(server, flight) -> None:
        to_agent(server, STRANGER, stranger_heartbeat())  # heard before the agent connects
        counts["stranger"] += 1
        forge_denied_return(server, counts)

    flown = fly(DATA, tmp_path / "injected", setup=setup, during=inject(counts))
    assert counts == {"positions": 5, "flaps": 7, "stranger": 8, "denied": 1}
    assert flown.flight.autopilot.target.system_id == 1  # type: ignore[attr-defined]
    assert any("ignoring system 7 component 1" in s for s in flown.statuses)
    assert flown.result.stop_reason == clean.result.stop_reason
    a, b = clean.result.steps[-1], flown.result.steps[-1]
    for key in ("weed_coverage_pct", "map_coverage_pct", "distance_m"):
        assert getattr(b, key) == pytest.approx(getattr(a, key), rel=0.05), key
    assert len(flown.result.steps) == pytest.approx(len(clean.result.steps), rel=0.05)
    assert flown.result.budget_used_s == pytest.approx(clean.result.budget_used_s, rel=0.05)
    assert landed_at_home(flown) and landed_at_home(clean)
    print(
        f"\nclean: {len(clean.result.steps)} steps, weed {a.weed_coverage_pct:.1f} %, map {a.map_coverage_pct:.1f} %, "
        f"{a.distance_m:.1f} m; injected: {len(flown.result.steps)} steps, weed {b.weed_coverage_pct:.1f} %, "
        f"map {b.map_coverage_pct:.1f} %, {b.distance_m:.1f} m"
    )
    # Every injection is in the summary.
    summary = summarize(flown.result, flown.mission.budget_s)
    t = summary["telemetry"]
    assert t["implausible_dropped"] == 5, t
    assert set(t["implausible_by_reason"]) == {"clock jump", "off the Earth", "position jump", "clock backwards"}
    assert t["mode_flaps_debounced"] == 7 and t["mode_flaps_shown"] == ["LOITER"] * 7
    console = Console(width=200, record=True)
    console.print(_summary_table(summary))
    assert "5 implausible, 7 foreign, 7 mode flaps (LOITER x7)" in console.export_text()
    assert t["foreign_heartbeats"] == 7 and t["foreign_systems"] == ["7/1"]  # 7 in flight, 1 before connect
    assert summary["events"].get("return refused") == 1
    assert "pilot override" not in summary["events"] and "telemetry implausible" not in summary["events"]
    clean_t = summarize(clean.result, clean.mission.budget_s)["telemetry"]
    assert clean_t["implausible_dropped"] == clean_t["mode_flaps_debounced"] == clean_t["foreign_messages"] == 0
    assert [r["event"] for r in flown.journal_events("return refused")] == ["return refused"]
    # No spoofed number reached the journal: every step is in the field, its clock within the budget.
    for r in flown.records:
        if r["kind"] == "step":
            assert -10 < r["x_m"] < 40 and -10 < r["y_m"] < 40 and 0 <= r["budget_used_s"] <= 152


def test_a_sustained_stream_of_implausible_positions_holds_then_returns(tmp_path) -> None:
    async def during(server, flight, steps, events) -> None:
        await wait_until(lambda: len(steps) >= 3)
        while server.sim.armed:  # ten a second, 100 m away: the stream itself cannot be believed
            to_agent(server, SPOOFER, spoofed_positions(server)[3])
            await asyncio.sleep(0.1)

    flown = fly({**SMALL, "budget_s": 300.0}, tmp_path, during=during)
    kinds = [e.kind for e in flown.events]
    assert "telemetry implausible" in kinds and "telemetry given up" in kinds
    held = (
        flown.events[kinds.index("telemetry given up")].time_s
        - flown.events[kinds.index("telemetry implausible")].time_s
    )
    assert held == pytest.approx(10.0, abs=0.5)  # the hold, on the vehicle clock
    assert flown.result.stop_reason == "telemetry implausible"
    assert landed_at_home(flown)  # the autopilot's own RTL, which needs none of our telemetry


def test_on_a_signed_link_the_injections_never_arrive(tmp_path) -> None:
    key = bytes(range(32))
    counts = {"positions": 0, "flaps": 0, "stranger": 0, "denied": 0}

    def setup(server, flight) -> None:
        to_agent(server, STRANGER, stranger_heartbeat())
        counts["stranger"] += 1
        forge_denied_return(server, counts)

    flown = fly(DATA, tmp_path, setup=setup, during=inject(counts), signing_key=key, agent_signing_key=key)
    sent = sum(counts.values())
    assert sent == 21
    c = flown.flight.autopilot.link.codec.counters  # type: ignore[attr-defined]
    assert c.signature_rejects == sent  # every forged frame, and nothing the vehicle signed
    t = summarize(flown.result, flown.mission.budget_s)["telemetry"]
    assert t["implausible_dropped"] == t["mode_flaps_debounced"] == t["foreign_messages"] == 0
    assert not flown.journal_events("return refused") and landed_at_home(flown)
    assert not any("system 7" in s for s in flown.statuses)
