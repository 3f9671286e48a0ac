"""The pymavlink backend end to end against the MAVLink simulator: in memory on a virtual clock
(times are vehicle seconds, exact), and over loopback UDP where the socket is the point (a ground
station on a second port, no autopilot at all; marked ``udp``, the simulator 20x the wall clock).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket
from collections.abc import AsyncIterator
from typing import Any

import pytest
from pymavlink import mavutil
from virtual_clock import run_virtual

from agent.autopilot.base import AutopilotError, LinkLostError, PilotOverrideError
from agent.autopilot.codec import mavlink2 as m2
from agent.autopilot.commands import CommandRefusedError, command_int
from agent.autopilot.flavour import PX4
from agent.autopilot.mavlink import MavlinkAutopilot, MavlinkOptions
from agent.autopilot.waits import WaitTimeoutError
from agent.geo import AtHome, GeoFrame
from sim.mavlink_vehicle import MavlinkVehicleServer

SPEEDUP = 20.0
FAST = MavlinkOptions(arm_retry_s=0.1, connect_timeout_s=5.0, ready_timeout_s=10.0, flight_timeout_s=30.0)
SETPOINT = "SET_POSITION_TARGET_GLOBAL_INT"
LEG_S = 120.0  # the bound on each goto, which the Commander gives in a mission
PX4_WAITS = MavlinkOptions(arm_retry_s=0.1, connect_timeout_s=5.0, ready_timeout_s=10.0, flight_timeout_s=120.0)
# (PX4's return: the climb to RTL_RETURN_ALT, the landing speeds, its land detector: about a minute)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.asynccontextmanager
async def flight(
    *,
    options: MavlinkOptions = FAST,
    placement: GeoFrame | AtHome = AtHome((5.0, 5.0)),
    extra_listen: tuple[str, ...] = (),
    key: bytes | None = None,
    udp: bool = False,
    **sim: Any,
) -> AsyncIterator[tuple[MavlinkVehicleServer, MavlinkAutopilot, list[str]]]:
    """The simulator and the agent on one in-memory link (run under ``run_virtual``), or, with
    ``udp``, the simulator sending to a fresh port and the agent listening there (as with
    ArduPilot SITL)."""
    sim.setdefault("prearm_s", 0.0)
    sim.setdefault("gps_lock_s", 0.0)
    sim.setdefault("ekf_gps_s", 0.0)
    statuses: list[str] = []
    if udp:
        port = free_udp_port()
        server = MavlinkVehicleServer(
            [f"udpout:127.0.0.1:{port}", *extra_listen], speedup=SPEEDUP, signing_key=key, **sim
        )
        ap = MavlinkAutopilot(
            f"udpin:127.0.0.1:{port}", placement=placement, options=options, on_status=statuses.append
        )
    else:
        server, link = MavlinkVehicleServer.in_memory(agent_signing_key=options.signing_key, signing_key=key, **sim)
        ap = MavlinkAutopilot(link=link, placement=placement, options=options, on_status=statuses.append)
    async with server:
        try:
            yield server, ap, statuses
        finally:
            await ap.close()


def setpoints(server: MavlinkVehicleServer) -> int:
    return sum(1 for t, _ in server.sim.commands_seen if t == SETPOINT)


@pytest.mark.udp
def test_takeoff_gotos_rtl_with_a_ground_station_watching() -> None:
    gcs_port = free_udp_port()

    async def run() -> tuple[list[tuple[float, float, float]], list[int], float]:
        async with flight(extra_listen=(f"udpin:127.0.0.1:{gcs_port}",), udp=True) as (server, ap, statuses):
            gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{gcs_port}", source_system=255, source_component=190)
            seen: list[int] = []

            async def watch() -> None:
                while True:
                    gcs.mav.heartbeat_send(m2.MAV_TYPE_GCS, m2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                    while (msg := gcs.recv_match(type="HEARTBEAT", blocking=False)) is not None:
                        seen.append(int(msg.custom_mode))
                    await asyncio.sleep(0.02)

            watcher = asyncio.create_task(watch())
            try:
                while not seen:  # the ground station is up first
                    await asyncio.sleep(0.02)
                await ap.connect()
                t0 = await ap.time_s()
                await ap.takeoff(7.0)
                visited = []
                for x, y in [(15.0, 5.0), (15.0, 15.0), (5.0, 15.0)]:
                    await ap.goto(x, y, 7.0, limit_s=LEG_S)
                    s = await ap.state()
                    assert s.in_control and s.link_ok and s.armed and s.in_air and s.mode == "GUIDED"
                    visited.append((s.x_m, s.y_m, s.alt_m))
                await ap.return_to_launch()
                flown_s = await ap.time_s() - t0
                final = await ap.state()
                assert not final.armed and not final.in_air
                assert (final.x_m, final.y_m, final.alt_m) == pytest.approx((5.0, 5.0, 0.0), abs=0.05)
                assert any("found ArduPilot" in s for s in statuses) and "landed and disarmed" in statuses
                return visited, seen, flown_s
            finally:
                watcher.cancel()
                gcs.close()

    visited, seen, flown_s = asyncio.run(run())
    for (x, y, alt), want in zip(visited, [(15.0, 5.0), (15.0, 15.0), (5.0, 15.0)]):
        assert abs(x - want[0]) <= 0.5 and abs(y - want[1]) <= 0.5 and alt == pytest.approx(7.0, abs=0.3)
    # The GCS saw the vehicle throughout: STABILIZE, GUIDED and RTL heartbeats, 1 Hz of vehicle time.
    assert {0, 4, 6} <= set(seen)
    assert len(seen) >= 0.8 * flown_s
    # 7 m climb + 30 m legs at 2 m/s, settling at each waypoint + ArduCopter's RTL (8 m up, 14 m
    # back, 5 s loiter, 15 m down at 0.5 m/s): ~75 s of vehicle time.
    assert 60.0 < flown_s < 85.0


def test_arming_refused_until_prearm_passes() -> None:
    async def run() -> tuple[list[str], float]:
        async with flight(prearm_s=10.0) as (server, ap, statuses):
            await ap.connect()
            await ap.takeoff(7.0)
            return statuses, await ap.time_s()

    statuses, t = run_virtual(run())
    refusals = [s for s in statuses if s.startswith("arming refused (PreArm: Gyros inconsistent)")]
    assert len(refusals) >= 2
    assert t >= 10.0 + 7.0 - 0.5  # armed after 10 s, then climbed 7 m at 1 m/s


def test_takeoff_refused_is_a_typed_error_and_nothing_flies() -> None:
    async def run() -> tuple[CommandRefusedError, MavlinkVehicleServer]:
        async with flight() as (server, ap, _):
            server.sim.refuse(m2.MAV_CMD_NAV_TAKEOFF, m2.MAV_RESULT_DENIED, "Takeoff: rejected by the test")
            await ap.connect()
            with pytest.raises(CommandRefusedError) as info:
                await ap.takeoff(7.0)
            assert not server.sim.armed  # disarmed at once (ArduCopter itself would wait 10 s)
            await asyncio.sleep(6.0)
            assert server.sim.alt_m == 0.0 and setpoints(server) == 0
            return info.value, server

    err, _ = run_virtual(run())
    assert err.command == m2.MAV_CMD_NAV_TAKEOFF and err.result == m2.MAV_RESULT_DENIED
    assert "Takeoff: rejected by the test" in str(err)


def arms(server: MavlinkVehicleServer) -> int:
    return sum(1 for t, c in server.sim.commands_seen if t == "COMMAND_LONG" and c == m2.MAV_CMD_COMPONENT_ARM_DISARM)


def test_a_takeoff_that_comes_after_the_autopilot_disarmed_itself_arms_again_once() -> None:
    async def run() -> tuple[list[str], MavlinkVehicleServer, float]:
        async with flight() as (server, ap, statuses):
            await ap.connect()
            server.sim.arrive_late(m2.MAV_CMD_NAV_TAKEOFF)
            await ap.takeoff(7.0)
            return statuses, server, (await ap.state()).alt_m

    statuses, server, alt_m = run_virtual(run())
    assert alt_m >= 7.0 - 0.5
    assert arms(server) == 2
    assert any(s.startswith("takeoff refused") and s.endswith("disarmed on the ground; arming again") for s in statuses)


def test_a_takeoff_refused_twice_with_the_vehicle_disarmed_is_a_typed_error_and_nothing_flies() -> None:
    async def run() -> tuple[MavlinkVehicleServer, list[str]]:
        async with flight() as (server, ap, statuses):
            await ap.connect()
            server.sim.arrive_late(m2.MAV_CMD_NAV_TAKEOFF, times=2)
            with pytest.raises(CommandRefusedError):
                await ap.takeoff(7.0)
            assert not server.sim.armed and server.sim.alt_m == 0.0
            return server, statuses

    server, statuses = run_virtual(run())
    assert sum("arming again" in s for s in statuses) == 1 and setpoints(server) == 0


def test_garbage_and_truncated_bytes_are_counted_and_ignored() -> None:
    async def run() -> tuple[int, int, tuple[float, float]]:
        async with flight() as (server, ap, _):
            await ap.connect()
            await ap.takeoff(7.0)
            hb = server.sim.heartbeat().pack(m2.MAVLink(None, srcSystem=1, srcComponent=1))
            for _ in range(20):
                server.send_raw(b"\x00\x01garbage\xff" * 3)
                server.send_raw(hb[:7])  # a datagram ending inside a frame
                server.send_raw(bytes(range(256)))
            await ap.goto(12.0, 5.0, 7.0, limit_s=LEG_S)
            s = await ap.state()
            c = ap.link.codec.counters  # type: ignore[union-attr]
            return c.bad_data, c.truncated, (s.x_m, s.y_m)

    bad, truncated, xy = run_virtual(run())
    assert bad >= 20 and truncated >= 20
    assert xy == pytest.approx((12.0, 5.0), abs=0.5)


def test_pilot_takes_over_then_hands_back() -> None:
    async def run() -> None:
        async with flight() as (server, ap, _):
            await ap.connect()
            await ap.takeoff(7.0)
            goto = asyncio.create_task(ap.goto(45.0, 5.0, 7.0, limit_s=LEG_S))  # 20 s of flight
            await asyncio.sleep(4.0)
            server.sim.pilot_mode("LOITER")
            t_switch = asyncio.get_running_loop().time()
            with pytest.raises(PilotOverrideError, match="LOITER"):
                await goto
            # believed at the second 1 Hz heartbeat that shows it (one alone may be spoofed: debounced)
            assert asyncio.get_running_loop().time() - t_switch <= 2.0
            sent = setpoints(server)
            with pytest.raises(PilotOverrideError):
                await ap.goto(5.0, 5.0, 7.0, limit_s=LEG_S)
            await asyncio.sleep(6.0)
            assert setpoints(server) == sent  # nothing was sent while the pilot had it
            s = await ap.state()
            assert not s.in_control and s.mode == "LOITER"
            server.sim.pilot_mode("GUIDED")
            while not (await ap.state()).in_control:
                await asyncio.sleep(0.02)
            await ap.goto(5.0, 5.0, 7.0, limit_s=LEG_S)
            assert setpoints(server) > sent

    run_virtual(run())


def test_link_loss_raises_and_the_flight_resumes() -> None:
    async def run() -> None:
        opts = MavlinkOptions(arm_retry_s=0.1, heartbeat_timeout_s=1.5, flight_timeout_s=30.0)
        async with flight(options=opts) as (server, ap, _):
            await ap.connect()
            await ap.takeoff(7.0)
            goto = asyncio.create_task(ap.goto(25.0, 5.0, 7.0, limit_s=LEG_S))
            await asyncio.sleep(2.0)
            server.sim.drop_link(40.0)
            with pytest.raises(LinkLostError):
                await goto
            assert not (await ap.state()).link_ok
            with pytest.raises(LinkLostError, match="nothing sent"):
                await ap.goto(5.0, 5.0, 7.0, limit_s=LEG_S)
            while not (await ap.state()).link_ok:
                await asyncio.sleep(0.05)
            await ap.goto(25.0, 5.0, 7.0, limit_s=LEG_S)  # the autopilot kept flying to the last target meanwhile
            assert (await ap.state()).x_m == pytest.approx(25.0, abs=0.5)

    run_virtual(run())


def test_field_placed_by_origin_and_heading() -> None:
    """A GeoFrame placement: field (0, 10) with heading 90 is 10 m east of the origin."""

    async def run() -> tuple[float, float]:
        geo = GeoFrame(-35.363262, 149.165237, 584.0, heading_deg=90.0)
        async with flight(placement=geo) as (server, ap, _):
            await ap.connect()
            await ap.takeoff(7.0)
            await ap.goto(0.0, 10.0, 7.0, limit_s=LEG_S)
            return server.sim.vehicle.x_m, server.sim.vehicle.y_m  # simulator: east/north of home

    east, north = run_virtual(run())
    assert (east, north) == pytest.approx((10.0, 0.0), abs=0.5)


def test_on_px4_the_agents_heartbeat_is_a_ground_stations() -> None:
    """PX4's data link loss failsafe watches ground-station heartbeats: there the agent's are one's,
    so a dead agent is a lost link. ArduPilot hears an onboard controller."""

    async def run(flavour: str) -> set[int]:
        options = PX4_WAITS if flavour == "px4" else FAST
        async with flight(flavour=flavour, options=options) as (server, ap, _):
            await ap.connect()
            server.sim.peer_heartbeat_types.clear()
            await asyncio.sleep(2.5)  # two heartbeats of the agent's at 1 Hz
            return set(server.sim.peer_heartbeat_types)

    assert run_virtual(run("px4")) == {m2.MAV_TYPE_GCS}
    assert run_virtual(run("ardupilot")) == {m2.MAV_TYPE_ONBOARD_CONTROLLER}


def test_px4_conventions() -> None:
    async def run() -> list[tuple[str, int]]:
        async with flight(flavour="px4", options=PX4_WAITS) as (server, ap, statuses):
            await ap.connect()
            assert ap.flavour.name == "PX4"
            await ap.takeoff(7.0)
            await ap.goto(15.0, 5.0, 7.0, limit_s=LEG_S)
            s = await ap.state()
            assert s.mode == "AUTO_LOITER" and s.in_control
            assert (s.x_m, s.y_m) == pytest.approx((15.0, 5.0), abs=0.5)
            await ap.return_to_launch()
            assert not (await ap.state()).armed
            return server.sim.commands_seen

    seen = run_virtual(run())
    assert ("COMMAND_INT", m2.MAV_CMD_DO_REPOSITION) in seen
    assert ("COMMAND_LONG", m2.MAV_CMD_NAV_RETURN_TO_LAUNCH) in seen
    assert not any(t == SETPOINT for t, _ in seen)


def test_signed_link() -> None:
    key = bytes(range(1, 33))

    async def run() -> None:
        opts = MavlinkOptions(arm_retry_s=0.1, signing_key=key, flight_timeout_s=30.0)
        async with flight(options=opts, key=key) as (server, ap, _):
            await ap.connect()
            await ap.takeoff(7.0)
            await ap.goto(8.0, 5.0, 7.0, limit_s=LEG_S)
            assert ap.link.codec.counters.signature_rejects == 0  # type: ignore[union-attr]

    run_virtual(run())


def test_unsigned_agent_against_a_signing_autopilot_says_so() -> None:
    async def run() -> None:
        opts = MavlinkOptions(command_timeout_s=0.1, command_retries=1, connect_timeout_s=2.0)
        async with flight(options=opts, key=bytes(range(32))) as (_, ap, _):
            # its HEARTBEATs are heard, but it never answers an unsigned request
            with pytest.raises(AutopilotError, match="heard system 1 component 1, but no .*signing key"):
                await ap.connect()

    run_virtual(run())


@pytest.mark.udp
def test_no_autopilot_is_a_clear_error() -> None:
    async def run() -> None:
        ap = MavlinkAutopilot(
            f"udpin:127.0.0.1:{free_udp_port()}", placement=AtHome(), options=MavlinkOptions(connect_timeout_s=0.3)
        )
        try:
            with pytest.raises(AutopilotError, match="no autopilot heartbeat within 0.3 s on udpin"):
                await ap.connect()
        finally:
            await ap.close()

    asyncio.run(run())


def test_the_speed_holds_on_a_long_leg_after_arducopter_resets_it() -> None:
    """ArduCopter resets the speed to WPNAV_SPEED (10 m/s) at the first position target in GUIDED
    and after each mode change: the backend sets its speed again, so a 40 m leg is flown at 2 m/s,
    before and after a pilot's LOITER."""

    async def run() -> list[float]:
        async with flight() as (server, ap, _):
            await ap.connect()
            await ap.takeoff(7.0)
            speeds: list[float] = []

            async def watch() -> None:
                while True:
                    await asyncio.sleep(0.1)
                    speeds.append(server.sim.vehicle.speed_m_s if server.sim.vehicle.target else 0.0)

            watcher = asyncio.create_task(watch())
            t0 = asyncio.get_running_loop().time()
            await ap.goto(45.0, 5.0, 7.0, limit_s=LEG_S)
            leg_s = asyncio.get_running_loop().time() - t0
            server.sim.pilot_mode("LOITER")
            await asyncio.sleep(3.0)  # heartbeats show LOITER
            server.sim.pilot_mode("GUIDED")
            await asyncio.sleep(2.5)  # ... and GUIDED again (two heartbeats: believed)
            await ap.goto(5.0, 5.0, 7.0, limit_s=LEG_S)
            server.sim.pilot_mode("LOITER")
            server.sim.pilot_mode("GUIDED")  # too quick for a heartbeat to show: the speed tells
            await ap.goto(45.0, 5.0, 7.0, limit_s=LEG_S)
            watcher.cancel()
            assert leg_s == pytest.approx(21.5, abs=0.5)  # as in ArduCopter SITL: 2 m/s, and S-curve ramps
            return speeds

    speeds = run_virtual(run())
    # 2 s at most (the 0.5 s response and the S-curve's time to pass 2.2 m/s, when no heartbeat showed
    # the reset), then 2 m/s again
    assert speeds.count(10.0) <= 20 and speeds[-50:].count(10.0) == 0


def test_the_attitude_is_reported_in_the_field_frame() -> None:
    """ATTITUDE is asked for and reported as the camera pose needs it: yaw clockwise from the
    field's +y axis (a field whose +y points east: a leg east is flown nose along +y)."""

    async def run() -> list[tuple[float | None, float | None, float | None]]:
        seen = []
        for heading_deg in (0.0, 90.0):
            placement = AtHome((5.0, 5.0), heading_deg=heading_deg)
            async with flight(placement=placement) as (server, ap, _):
                await ap.connect()
                await ap.takeoff(7.0)
                lat, lon = server.sim.geo.field_to_wgs84(10.0, 0.0)  # 10 m east of home
                x, y = ap.geo.wgs84_to_field(lat, lon)  # type: ignore[union-attr]
                await ap.goto(float(x), float(y), 7.0, limit_s=LEG_S)
                s = await ap.state()
                seen.append((s.roll_deg, s.pitch_deg, s.yaw_deg))
        return seen

    (r0, p0, y0), (r1, p1, y1) = run_virtual(run())
    assert y0 == pytest.approx(90.0, abs=1.0) and y1 == pytest.approx(0.0, abs=1.0)
    # Still braking as the leg ends: nose up, never steeper than WPNAV_ACCEL's tilt (atan(2.5 / 9.81) = 14.3°)
    assert r0 is not None and p0 is not None and abs(r0) < 1.0 and 0.0 <= p0 <= 14.4


def repositions(server: MavlinkVehicleServer) -> int:
    return sum(1 for t, c in server.sim.commands_seen if (t, c) == ("COMMAND_INT", m2.MAV_CMD_DO_REPOSITION))


def test_px4_a_waypoint_goes_with_the_change_mode_bit_and_never_after_a_heartbeat_shows_the_pilot() -> None:
    """As PX4 answers: a reposition without the change-mode bit is UNSUPPORTED (flown in Hold all
    the same), with it ACCEPTED; the agent sends the bit, so only while PX4's latest HEARTBEAT
    still shows Hold: once one HEARTBEAT shows Position, nothing more is sent, before the
    debounce believes the switch."""

    async def run() -> None:
        async with flight(flavour="px4", options=PX4_WAITS) as (server, ap, _):
            await ap.connect()
            await ap.takeoff(7.0)
            await ap.goto(10.0, 5.0, 7.0, limit_s=LEG_S)
            assert repositions(server) == 1 and ap.mode == "AUTO_LOITER"
            server.sim.pilot_mode("POSCTL")
            while ap.tm.modes.latest is None or ap.tm.modes.latest[0] != PX4.custom_mode("POSCTL"):
                await asyncio.sleep(0.05)  # one HEARTBEAT shows it: not yet believed
            assert ap.in_control
            with pytest.raises(PilotOverrideError, match="latest HEARTBEAT shows POSCTL.*nothing sent"):
                await ap.goto(5.0, 5.0, 7.0, limit_s=LEG_S)
            assert repositions(server) == 1 and server.sim.mode == "POSCTL"
            server.sim.pilot_mode("AUTO_LOITER")
            while not (await ap.state()).in_control or ap.tm.modes.latest[0] != PX4.custom_mode("AUTO_LOITER"):
                await asyncio.sleep(0.05)
            await ap.goto(5.0, 5.0, 7.0, limit_s=LEG_S)
            assert repositions(server) == 2

    run_virtual(run())


def test_the_px4_simulator_answers_frames_and_flags_as_px4_does() -> None:
    async def run() -> list[int]:
        async with flight(flavour="px4", options=PX4_WAITS) as (server, ap, _):
            await ap.connect()
            await ap.takeoff(7.0)
            assert ap.link is not None and ap.target is not None
            lat, lon = (round(float(v) * 1e7) for v in ap.geo.field_to_wgs84(8.0, 5.0))  # type: ignore[union-attr]
            results = []
            for frame, flags in ((m2.MAV_FRAME_GLOBAL, 1), (m2.MAV_FRAME_GLOBAL_INT, 0), (m2.MAV_FRAME_GLOBAL_INT, 1)):
                try:
                    await command_int(
                        ap.link, ap.target, m2.MAV_CMD_DO_REPOSITION, frame=frame,
                        params=(-1, flags, 0, math.nan), x=lat, y=lon, z=ap.tm.home_alt_m + 7.0,
                    )  # fmt: skip
                    results.append(m2.MAV_RESULT_ACCEPTED)
                except CommandRefusedError as exc:
                    results.append(exc.result)
            # the integer failsafe parameters arrive bytewise and are read as integers
            assert await ap.read_param("GF_ACTION") == 3.0
            return results

    assert run_virtual(run()) == [9, m2.MAV_RESULT_UNSUPPORTED, m2.MAV_RESULT_ACCEPTED]


def test_a_goto_is_bounded_by_its_callers_limit_and_the_takeoff_by_its_own() -> None:
    """The Commander owns a leg's bound: a goto not there within its ``limit_s`` raises
    ``WaitTimeoutError`` then, whatever ``flight_timeout_s`` says; the take-off keeps
    ``flight_timeout_s``."""

    async def bounded_goto() -> tuple[float, float]:
        async with flight() as (_, ap, _):  # flight_timeout_s 30 s
            await ap.connect()
            await ap.takeoff(7.0)
            loop = asyncio.get_running_loop()
            t0 = loop.time()
            with pytest.raises(WaitTimeoutError, match=r"goto \(45.0, 5.0, 7.0\): not done after 4 s"):
                await ap.goto(45.0, 5.0, 7.0, limit_s=4.0)  # 20 s of flight at 2 m/s
            bounded_s = loop.time() - t0
            await ap.goto(45.0, 5.0, 7.0, limit_s=LEG_S)  # the autopilot flew on to it meanwhile
            return bounded_s, (await ap.state()).x_m

    async def bounded_takeoff() -> None:
        async with flight(options=MavlinkOptions(arm_retry_s=0.1, flight_timeout_s=3.0)) as (_, ap, _):
            await ap.connect()
            with pytest.raises(WaitTimeoutError, match="takeoff: not done after 3 s"):
                await ap.takeoff(7.0)  # 7 s of climb at 1 m/s

    bounded_s, x_m = run_virtual(bounded_goto())
    assert 4.0 <= bounded_s < 4.5  # virtual seconds: the caller's limit
    assert x_m == pytest.approx(45.0, abs=0.6)
    run_virtual(bounded_takeoff())
