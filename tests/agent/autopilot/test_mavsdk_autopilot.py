"""The MAVSDK backend: the real MAVSDK 4.x library over loopback UDP against the MAVLink simulator."""

from __future__ import annotations

import asyncio
import contextlib
import socket
from collections.abc import AsyncIterator
from typing import Any

import pytest

from agent.autopilot.base import PilotOverrideError
from agent.autopilot.codec import mavlink2 as m2
from agent.autopilot.commands import CommandRefusedError
from agent.autopilot.mavlink import MavlinkOptions
from agent.autopilot.mavsdk import MavsdkAutopilot
from agent.geo import AtHome
from sim.mavlink_vehicle import MavlinkVehicleServer

pytestmark = pytest.mark.udp  # the MAVSDK backend over real loopback sockets

FAST = MavlinkOptions(arm_retry_s=0.1, connect_timeout_s=5.0, ready_timeout_s=10.0, flight_timeout_s=30.0)
LEG_S = 30.0  # the bound on each goto, which the Commander gives in a mission


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.asynccontextmanager
async def flight(**sim: Any) -> AsyncIterator[tuple[MavlinkVehicleServer, MavsdkAutopilot, list[str]]]:
    port = free_udp_port()
    sim.setdefault("prearm_s", 0.0)
    sim.setdefault("gps_lock_s", 0.0)
    sim.setdefault("ekf_gps_s", 0.0)
    statuses: list[str] = []
    async with MavlinkVehicleServer(f"udpout:127.0.0.1:{port}", speedup=20.0, **sim) as server:
        ap = MavsdkAutopilot(
            f"udpin:127.0.0.1:{port}", placement=AtHome((5.0, 5.0)), options=FAST, on_status=statuses.append
        )
        try:
            yield server, ap, statuses
        finally:
            await ap.close()


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_takeoff_gotos_rtl(flavour: str) -> None:
    async def run() -> tuple[list[tuple[float, float, float, str | None]], float, list[tuple[str, int]]]:
        async with flight(flavour=flavour) as (server, ap, statuses):
            await ap.connect()
            # Refusals, whatever the time the connection took on a loaded machine, then arming (two
            # answers; MAVSDK may re-send a command whose ACK is late, and a re-send takes one):
            server.sim.refuse(m2.MAV_CMD_COMPONENT_ARM_DISARM, m2.MAV_RESULT_FAILED, "PreArm: Gyros inconsistent", 2)
            t0 = await ap.time_s()
            await ap.takeoff(7.0)
            assert any(s.startswith("arming refused (PreArm: Gyros inconsistent)") for s in statuses)
            visited = []
            for x, y in [(15.0, 5.0), (15.0, 15.0)]:
                await ap.goto(x, y, 7.0, limit_s=LEG_S)
                s = await ap.state()
                assert s.in_control and s.link_ok and s.armed and s.in_air
                visited.append((s.x_m, s.y_m, s.alt_m, s.mode))
            await ap.return_to_launch()
            final = await ap.state()
            assert not final.armed and not final.in_air
            assert (final.x_m, final.y_m, final.alt_m) == pytest.approx((5.0, 5.0, 0.0), abs=0.05)
            return visited, await ap.time_s() - t0, server.sim.commands_seen

    visited, flown_s, seen = asyncio.run(run())
    guided = "GUIDED" if flavour == "ardupilot" else "AUTO_LOITER"
    for (x, y, alt, mode), want in zip(visited, [(15.0, 5.0), (15.0, 15.0)]):
        assert (
            abs(x - want[0]) <= 0.5
            and abs(y - want[1]) <= 0.5
            and alt == pytest.approx(7.0, abs=0.3)
            and mode == guided
        )
    assert ("COMMAND_INT", m2.MAV_CMD_DO_REPOSITION) in seen  # the waypoints
    assert ("COMMAND_LONG", m2.MAV_CMD_SET_MESSAGE_INTERVAL) in seen  # the rates we asked for
    # 7 m up, two 10 m S-curve legs, RTL (8 m up, home, 5 s loiter, 15 m down at 0.5 m/s): ~75 s; the
    # constant-speed vehicle's 80 s bound grows by the S-curves' ramps and three 0.5 s responses (5 s)
    assert 30.0 < flown_s < 85.0


def test_takeoff_refused_is_a_typed_error() -> None:
    async def run() -> CommandRefusedError:
        async with flight() as (server, ap, statuses):
            server.sim.refuse(m2.MAV_CMD_NAV_TAKEOFF, m2.MAV_RESULT_DENIED, "Takeoff: rejected by the test")
            await ap.connect()
            with pytest.raises(CommandRefusedError) as info:
                await ap.takeoff(7.0)
            assert server.sim.alt_m == 0.0
            assert not server.sim.armed  # disarmed at once, not left armed on the ground
            assert any(s.startswith("take-off failed") and "disarmed on the ground" in s for s in statuses)
            return info.value

    err = asyncio.run(run())
    assert err.command == m2.MAV_CMD_NAV_TAKEOFF and err.result == m2.MAV_RESULT_DENIED
    assert "Takeoff: rejected by the test" in str(err)


def test_a_waypoint_sent_just_after_the_pilot_took_over_leaves_the_pilot_in_charge() -> None:
    """The pilot switches to LOITER; the next heartbeat has not reached the agent, so the waypoint
    goes out. Without MAVSDK's change-mode flag the vehicle refuses it and stays in LOITER."""

    async def run() -> tuple[str, str, int]:
        async with flight() as (server, ap, _):
            await ap.connect()
            await ap.takeoff(7.0)
            await ap.goto(10.0, 5.0, 7.0, limit_s=LEG_S)
            server.sim.pilot_mode("LOITER")
            before = sum(1 for _, c in server.sim.commands_seen if c == m2.MAV_CMD_DO_REPOSITION)
            with pytest.raises(PilotOverrideError) as info:
                await ap.goto(15.0, 5.0, 7.0, limit_s=LEG_S)  # no await in between: the agent still believes GUIDED
            sent = sum(1 for _, c in server.sim.commands_seen if c == m2.MAV_CMD_DO_REPOSITION) - before
            await asyncio.sleep(0.2)  # a few vehicle seconds: nothing takes the vehicle back
            return server.sim.mode, str(info.value), sent

    mode, message, sent = asyncio.run(run())
    assert sent == 1  # it did go out, and was refused
    assert mode == "LOITER"
    assert "LOITER" in message


def test_a_start_just_after_boot_flies() -> None:
    """A vehicle booted 5 s before the agent, as ArduCopter SITL boots: home at 20 s, STABILIZE
    arming from 23 s, the EKF on GPS at 41.5 s. GUIDED is set while disarmed and arming in it
    is retried until the position estimate is there; take-off and a leg follow."""

    async def run() -> tuple[list[str], float, str | None]:
        async with flight(gps_lock_s=20.0, prearm_s=23.0, ekf_gps_s=41.5) as (server, ap, statuses):
            await asyncio.sleep(5.0 / server.speedup)
            await ap.connect()
            await ap.takeoff(7.0)
            armed_at_s = server.sim.boot_s
            await ap.goto(10.0, 5.0, 7.0, limit_s=LEG_S)
            await ap.return_to_launch()
            return statuses, armed_at_s, server.sim.mode

    statuses, armed_at_s, mode = asyncio.run(run())
    refusals = [s for s in statuses if s.startswith("arming refused")]
    assert any("Need Position Estimate" in s for s in refusals)
    assert armed_at_s >= 41.5 and "landed and disarmed" in statuses and mode == "RTL"
