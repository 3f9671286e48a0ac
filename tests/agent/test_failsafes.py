"""The mission's failsafes and manners, each fault injected into the MAVLink simulator while a real
mission flies: in memory on a virtual clock (the pymavlink backend; every time below is vehicle
seconds, exact), and over loopback UDP for the MAVSDK backend and the CLI (marked ``udp``; the
vehicle clock 20x the wall clock there)."""

from __future__ import annotations

import asyncio
import math
from typing import Any

import numpy as np
import pytest
import yaml
from mavlink_harness import SMALL, SPEEDUP, Flown, fly_in_memory, fly_over_mavlink, free_udp_port, setpoints, wait_until
from virtual_clock import run_virtual

from agent.area import exclude_around
from agent.autopilot.codec import mavlink2 as m2
from agent.autopilot.commands import CommandRefusedError
from agent.autopilot.mavlink import MavlinkAutopilot
from agent.cli import main
from agent.config import ConfigError, parse_mission
from agent.failsafe import field_outline_m, mission_fence
from agent.geo import Geofence
from agent.journal import read_log
from sim.world import build_world


def fly(data: dict[str, Any], tmp_path, **kw: Any) -> Flown:
    """A mission in memory on the virtual clock."""
    return run_virtual(fly_in_memory(data, tmp_path, **kw))


def repositions(server) -> int:
    """MAV_CMD_DO_REPOSITION commands received: how the MAVSDK backend sends waypoints."""
    return sum(1 for t, c in server.sim.commands_seen if c == m2.MAV_CMD_DO_REPOSITION)


def landed_at_start(flown) -> bool:
    x, y, z = flown.server.sim.vehicle.position_m  # east/north of home, and home is the start point
    return not flown.server.sim.armed and z == 0.0 and math.hypot(x, y) < 0.1


def assert_nothing_lost(flown) -> None:
    """Every frame the camera took is in the journal and in the GP."""
    n_frames = flown.frames_captured
    assert n_frames > 0
    assert flown.observations == n_frames * flown.mission.cells_per_side**2 == flown.result.state.gp.n
    assert sum(1 for r in flown.records if "observations" in r) == n_frames


def test_link_dropped_for_5_s_mid_mission(tmp_path) -> None:
    drop: dict[str, float] = {}

    async def during(server, flight, steps, events) -> None:
        await wait_until(lambda: len(steps) >= 8)
        drop["frames"] = flight.camera.frames_captured
        server.sim.drop_link(20.0)

    data = {**SMALL, "budget_s": 200.0, "failsafe": {"heartbeat_timeout_s": 1.0}}
    flown = fly(data, tmp_path, during=during)
    kinds = [e.kind for e in flown.events]
    assert "link lost" in kinds and "link back" in kinds and kinds.index("link lost") < kinds.index("link back")
    # Nothing was decided, sent or captured between losing the link and getting it back.
    i_lost = next(i for i, r in enumerate(flown.records) if r.get("event") == "link lost")
    i_back = next(i for i, r in enumerate(flown.records) if r.get("event") == "link back")
    assert i_back == i_lost + 1
    back = flown.events[kinds.index("link back")]
    # On the autopilot's clock (silent while the link is down): the 20 s drop, to within its 1 Hz heartbeat.
    assert back.time_s - flown.events[kinds.index("link lost")].time_s == pytest.approx(20.0, abs=1.0)
    assert_nothing_lost(flown)
    assert flown.frames_captured > drop["frames"] + 3  # it flew on afterwards
    assert flown.result.stop_reason in ("budget", "return reserve", "map complete")
    assert flown.records[i_back + 1].get("note") == "resumed after link loss"
    assert landed_at_start(flown)


def test_link_lost_for_good_ends_the_mission_without_commanding(tmp_path) -> None:
    async def during(server, flight, steps, events) -> None:
        await wait_until(lambda: len(steps) >= 5)
        server.sim.drop_link(80.0)

    data = {**SMALL, "failsafe": {"heartbeat_timeout_s": 1.5, "link_lost_give_up_s": 1.0}}
    flown = fly(data, tmp_path, during=during)
    assert flown.result.stop_reason == "link lost"
    kinds = [e.kind for e in flown.events]
    assert kinds[-3:] == ["link lost", "link given up", "no return commanded"]
    assert "autopilot's own failsafe" in flown.events[-1].message
    assert not any(t == "COMMAND_LONG" and c == m2.MAV_CMD_DO_SET_MODE for t, c in flown.server.sim.commands_seen[-3:])
    assert_nothing_lost(flown)


@pytest.mark.parametrize(
    ("backend", "flight"),
    [
        ("pymavlink", {}),
        ("pymavlink", {"accounting": "overlapped"}),
        ("pymavlink", {"planner": {"kind": "lawnmower"}}),
        pytest.param("mavsdk", {}, marks=pytest.mark.udp),
    ],
    ids=["serial", "overlapped", "lawnmower", "mavsdk"],
)
def test_pilot_takes_over_and_hands_back(tmp_path, backend, flight) -> None:
    seen: dict[str, int] = {}

    async def during(server, flight, steps, events) -> None:
        await wait_until(lambda: len(steps) >= 6)
        server.sim.pilot_mode("LOITER")
        await wait_until(lambda: any(e.kind == "pilot override" for e in events))
        sent = setpoints if backend == "pymavlink" else repositions
        seen["at_override"] = sent(server)
        await asyncio.sleep(20.0 / server.speedup)  # 20 vehicle seconds in LOITER
        seen["before_guided"] = sent(server)
        seen["steps"] = len(steps)
        server.sim.pilot_mode("GUIDED")

    data = {**SMALL, "budget_s": 120.0, **flight}
    if backend == "mavsdk":
        flown = asyncio.run(fly_over_mavlink(data, tmp_path, backend=backend, during=during))
    else:
        flown = fly(data, tmp_path, during=during)
    sent = setpoints if backend == "pymavlink" else repositions
    assert seen["before_guided"] == seen["at_override"]  # not one waypoint while the pilot had it
    assert sent(flown.server) > seen["before_guided"]  # and on it went once GUIDED was back
    assert len(flown.result.steps) > seen["steps"] + 3
    kinds = [e.kind for e in flown.events]
    assert kinds.index("pilot override") < kinds.index("control back")
    assert flown.result.stop_reason in ("budget", "return reserve", "map complete")
    assert_nothing_lost(flown)
    assert landed_at_start(flown)


def test_pilot_takes_over_and_the_policy_says_end(tmp_path) -> None:
    async def during(server, flight, steps, events) -> None:
        await wait_until(lambda: len(steps) >= 4)
        server.sim.pilot_mode("LOITER")

    data = {**SMALL, "failsafe": {"on_pilot_override": "end"}}
    flown = fly(data, tmp_path, during=during)
    assert flown.result.stop_reason == "pilot override"
    assert flown.events[-1].kind == "no return commanded"
    # The agent left the vehicle to the pilot: still in LOITER, in the air, no mode change asked for.
    assert flown.server.sim.mode == "LOITER" and flown.server.sim.armed and flown.server.sim.alt_m > 6.0
    after = flown.server.sim.commands_seen[-3:]
    assert not any(c == m2.MAV_CMD_DO_SET_MODE for _, c in after)
    assert_nothing_lost(flown)


def test_arming_refused_for_10_s_then_armed(tmp_path) -> None:
    flown = fly({**SMALL, "budget_s": 60.0}, tmp_path, prearm_s=10.0)
    refusals = [s for s in flown.statuses if s.startswith("arming refused (PreArm: Gyros inconsistent)")]
    assert len(refusals) >= 2
    first = flown.result.steps[0]
    assert first.time_s >= 10.0 + 7.0 - 0.1  # armed after 10 s, then climbed 7 m at 1 m/s
    assert len(flown.result.steps) >= 5 and flown.result.stop_reason in ("budget", "return reserve", "map complete")
    assert landed_at_start(flown)


def test_takeoff_refused_is_a_clear_error_and_nothing_flies(tmp_path) -> None:
    seen: dict[str, Any] = {}

    def setup(server, flight) -> None:
        server.sim.refuse(m2.MAV_CMD_NAV_TAKEOFF, m2.MAV_RESULT_DENIED, "Takeoff: rejected by the test")
        seen.update(server=server, flight=flight)

    with pytest.raises(CommandRefusedError, match="Takeoff: rejected by the test") as info:
        fly(SMALL, tmp_path, setup=setup)
    assert info.value.command == m2.MAV_CMD_NAV_TAKEOFF and info.value.result == m2.MAV_RESULT_DENIED
    server, flight = seen["server"], seen["flight"]
    assert server.sim.alt_m == 0.0 and setpoints(server) == 0 and flight.camera.frames_captured == 0
    (run,) = tmp_path.glob("*-mavlink")
    assert [r["kind"] for r in read_log(run / "log.jsonl")] == ["header", "flight"]  # and not one step


@pytest.mark.udp
def test_takeoff_refused_through_the_cli(tmp_path, capsys) -> None:
    from sim.mavlink_vehicle import INSTANT_BOOT, MavlinkVehicleServer

    port = free_udp_port()
    mission = tmp_path / "mission.yaml"
    mission.write_text(yaml.safe_dump({**SMALL, "budget_s": 30.0}))

    async def run() -> int:
        async with MavlinkVehicleServer(f"udpout:127.0.0.1:{port}", speedup=SPEEDUP, **INSTANT_BOOT) as server:
            server.sim.refuse(m2.MAV_CMD_NAV_TAKEOFF, m2.MAV_RESULT_DENIED, "Takeoff: rejected by the test")
            return await asyncio.to_thread(
                main,
                [
                    "run",
                    str(mission),
                    "--connect",
                    f"udpin:127.0.0.1:{port}",
                    "--output-dir",
                    str(tmp_path / "runs"),
                    "--quiet",
                ],
            )

    assert asyncio.run(run()) == 3
    err = capsys.readouterr().err
    assert "autopilot error" in err and "Takeoff: rejected by the test" in err and "Traceback" not in err


def test_garbage_and_truncated_bytes_on_the_link(tmp_path) -> None:
    async def during(server, flight, steps, events) -> None:
        hb = server.sim.heartbeat().pack(m2.MAVLink(None, srcSystem=1, srcComponent=1))
        while True:
            server.send_raw(b"\x00\x01garbage\xff" * 3)
            server.send_raw(hb[:7])  # a datagram ending inside a frame
            server.send_raw(bytes(range(256)))
            await asyncio.sleep(0.02)

    flown = fly({**SMALL, "budget_s": 60.0}, tmp_path, during=during)
    autopilot = flown.flight.autopilot
    assert isinstance(autopilot, MavlinkAutopilot) and autopilot.link is not None
    c = autopilot.link.codec.counters
    assert c.bad_data >= 100 and c.truncated >= 100
    assert flown.result.stop_reason in ("budget", "return reserve", "map complete") and not flown.events
    assert (flown.result.steps[-1].weed_coverage_pct or 0.0) > 0
    assert_nothing_lost(flown)
    assert landed_at_start(flown)


def test_waypoints_outside_the_geofence_are_never_sent(tmp_path) -> None:
    # The fence keeps the western 16 m of the 30 m field; the planner wants the east too.
    polygon = [[0.0, 0.0], [16.0, 0.0], [16.0, 30.0], [0.0, 30.0]]
    data = {
        **SMALL,
        "budget_s": 90.0,
        "vehicle": {"start_m": [8.0, 15.0]},
        "failsafe": {"fence_polygon_m": polygon, "geofence_margin_m": 0.5},
    }
    flown = fly(data, tmp_path)
    fence = Geofence(tuple((x, y) for x, y in polygon), margin_m=0.5)
    blocked = flown.journal_events("waypoint blocked")
    assert blocked, "the planner never proposed a waypoint outside the fence"
    assert all(not fence.contains(r["waypoint_m"][0], r["waypoint_m"][1], 7.0) for r in blocked)
    # What reached the vehicle: every target inside the fence (simulator east/north of home = start).
    sent = np.asarray(flown.server.sim.setpoints)
    assert len(sent) > 10
    field_xy = sent[:, :2] + np.asarray([8.0, 15.0])
    assert all(fence.contains(x, y, 7.0) for x, y in field_xy)
    assert np.allclose(sent[:, 2], 7.0, atol=0.01)
    for r in blocked:
        assert np.min(np.hypot(*(field_xy - np.asarray(r["waypoint_m"])).T)) > 0.5
    assert flown.result.stop_reason in ("budget", "return reserve", "map complete")
    assert_nothing_lost(flown)


def test_battery_reserve_returns_to_launch(tmp_path) -> None:
    # 1 % of battery per armed second (28 A from 778 mAh): the 40 % reserve is reached 60 s after arming.
    data = {**SMALL, "failsafe": {"battery_reserve_pct": 40.0}}
    flown = fly(data, tmp_path, battery_mah=28.0 * 100.0 / 3.6)
    assert flown.result.stop_reason == "battery reserve"
    assert flown.events[-1].kind == "battery reserve"
    assert 55.0 < flown.result.steps[-1].budget_used_s < 65.0 < flown.mission.budget_s
    assert ("COMMAND_LONG", m2.MAV_CMD_DO_SET_MODE) in flown.server.sim.commands_seen[-4:]  # RTL
    assert landed_at_start(flown)
    assert_nothing_lost(flown)


def test_failsafe_and_autopilot_sections_are_validated() -> None:
    cases = [
        ({"failsafe": {"on_pilot_override": "fight"}}, "failsafe.on_pilot_override"),
        ({"failsafe": {"max_alt_m": 5.0}}, "outside failsafe altitude limits [2.0, 5.0]"),
        ({"failsafe": {"min_alt_m": 10.0, "max_alt_m": 8.0}}, "min_alt_m 10.0 is above max_alt_m 8.0"),
        ({"failsafe": {"fence_polygon_m": [[0, 0], [1, 1]]}}, "at least 3"),
        ({"failsafe": {"battery_reserve_pct": 100}}, "failsafe.battery_reserve_pct"),
        ({"autopilot": {"placement": "origin"}}, "needs 'origin"),
        ({"autopilot": {"origin": {"lat_deg": 47.0, "lon_deg": 8.0}}}, "placement is 'at_home'"),
        (
            {"autopilot": {"placement": "origin", "origin": {"lat_deg": 95.0, "lon_deg": 8.0}}},
            "autopilot.origin.lat_deg",
        ),
        ({"autopilot": {"backend": "dronekit"}}, "autopilot.backend"),
        ({"autopilot": {"sysid": 3}}, "unknown key 'sysid' in 'autopilot'"),
    ]
    for data, needle in cases:
        with pytest.raises(ConfigError) as info:
            parse_mission(data)
        assert needle in str(info.value), (needle, str(info.value))


def test_validate_names_a_bad_connection_string(tmp_path, capsys) -> None:
    mission = tmp_path / "mission.yaml"
    mission.write_text(yaml.safe_dump({**SMALL, "autopilot": {"connect": "udp-ish:nowhere"}}))
    assert main(["validate", str(mission)]) == 2
    err = capsys.readouterr().err
    assert "autopilot.connect" in err and "udpin:HOST:PORT" in err
    assert main(["validate", str(mission), "--connect", "tcp:127.0.0.1:5760"]) == 0
    assert "autopilot tcp:127.0.0.1:5760 (pymavlink)" in capsys.readouterr().err


def test_mission_fence_is_the_field_outline_plus_margin() -> None:
    mission = parse_mission({**SMALL, "failsafe": {"geofence_margin_m": 2.0, "max_alt_m": 10.0}})
    area = build_world(mission).area
    fence = mission_fence(mission, area)
    assert (fence.margin_m, fence.min_alt_m, fence.max_alt_m) == (2.0, 2.0, 10.0)
    # The synthetic field fills its 30 m square: the outline is that square, to half a grid cell.
    xs, ys = zip(*field_outline_m(area))
    assert min(xs) == pytest.approx(0.0, abs=0.3) and max(xs) == pytest.approx(30.0, abs=0.3)
    assert min(ys) == pytest.approx(0.0, abs=0.3) and max(ys) == pytest.approx(30.0, abs=0.3)
    assert fence.contains(15.0, 15.0, 7.0) and fence.contains(31.5, 15.0, 7.0)
    assert not fence.contains(33.0, 15.0, 7.0) and not fence.contains(15.0, 15.0, 12.0)
    custom = mission_fence(parse_mission({**SMALL, "failsafe": {"fence_polygon_m": [[0, 0], [10, 0], [0, 10]]}}), area)
    assert custom.polygon_xy_m == ((0.0, 0.0), (10.0, 0.0), (0.0, 10.0))


def test_exclude_around_takes_a_disc_of_cells_off_the_plan() -> None:
    area = build_world(parse_mission(SMALL)).area
    less = exclude_around(area, (15.0, 15.0), 3.0)
    assert less is not None
    removed = area.field_mask & ~less.field_mask
    centres = area.grid.centers_m().reshape(*area.grid.shape, 2)[removed]
    assert np.hypot(centres[:, 0] - 15.0, centres[:, 1] - 15.0).max() <= 3.0
    assert removed.sum() == pytest.approx(math.pi * 3.0**2 / area.grid.cell_m**2, rel=0.1)
    assert exclude_around(area, (15.0, 15.0), 100.0) is None  # nothing left to fly to
