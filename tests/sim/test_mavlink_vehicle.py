"""The MAVLink simulator's state machine in memory, then once over loopback UDP with pymavlink."""

from __future__ import annotations

import asyncio
import math
import socket
import time

import pytest
from pymavlink import mavutil
from virtual_clock import run_virtual

from agent.autopilot.base import travel_time_s
from agent.autopilot.codec import MAVLinkMessage
from agent.autopilot.codec import mavlink2 as m2
from agent.autopilot.flavour import ARDUCOPTER, PX4
from agent.geo import GeoFrame
from sim.mavlink_vehicle import INSTANT_BOOT, CopterSim, MavlinkVehicleServer, SimSettings

GCS = m2.MAVLink(None, srcSystem=255, srcComponent=190)
_RX = m2.MAVLink(None)


def wire(msg: MAVLinkMessage) -> MAVLinkMessage:
    """The message as the simulator receives it: packed by the ground station, parsed back."""
    (out,) = _RX.parse_buffer(msg.pack(GCS)) or []
    return out


class Harness:
    def __init__(self, **kw: object) -> None:
        self.out: list[MAVLinkMessage] = []
        self.sim = CopterSim(SimSettings(**kw), self.out.append)  # type: ignore[arg-type]

    def run(self, seconds: float, dt_s: float = 0.05) -> None:
        for _ in range(round(seconds / dt_s)):
            self.sim.step(dt_s)

    def command(self, command: int, *params: float) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.sim.handle(wire(GCS.command_long_encode(1, 1, command, 0, *p)))
        acks = [m for m in self.out if m.get_type() == "COMMAND_ACK" and m.command == command]
        assert acks, f"no COMMAND_ACK for {command}"
        assert (acks[-1].target_system, acks[-1].target_component) == (255, 190)
        return int(acks[-1].result)

    def texts(self) -> list[str]:
        return [m.text for m in self.out if m.get_type() == "STATUSTEXT"]

    def of(self, mtype: str) -> list[MAVLinkMessage]:
        return [m for m in self.out if m.get_type() == mtype]

    def set_mode(self, name: str) -> int:
        return self.command(m2.MAV_CMD_DO_SET_MODE, *ARDUCOPTER.set_mode_params(name))


def target(h: Harness, x_m: float, y_m: float, alt_m: float = 7.0) -> None:
    """A SET_POSITION_TARGET_GLOBAL_INT to field (x, y) at a relative altitude."""
    lat, lon = h.sim.geo.field_to_wgs84(x_m, y_m)
    msg = GCS.set_position_target_global_int_encode(
        0, 1, 1, m2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0b110111111000,
        round(float(lat) * 1e7), round(float(lon) * 1e7), alt_m, 0, 0, 0, 0, 0, 0, 0, 0,
    )  # fmt: skip
    h.sim.handle(wire(msg))


def test_guided_position_control_resets_the_speed_as_arducopter_does() -> None:
    """ArduCopter SITL: DO_CHANGE_SPEED 2 during take-off, then a target 40 m away, flew at up to
    7.7 m/s; sent again after that first target, 2.0 m/s. Each new entry into GUIDED resets it."""
    h = Harness(**INSTANT_BOOT)
    h.run(0.1)
    h.set_mode("GUIDED")
    h.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    h.command(m2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 7)
    h.run(7.5)
    h.command(m2.MAV_CMD_DO_CHANGE_SPEED, 1, 2, -1)
    assert h.sim.vehicle.speed_m_s == 2.0
    target(h, 40.0, 0.0)
    assert h.sim.vehicle.speed_m_s == 10.0  # WPNAV_SPEED: the change of speed is lost
    h.command(m2.MAV_CMD_DO_CHANGE_SPEED, 1, 2, -1)
    target(h, 40.0, 0.0)
    assert h.sim.vehicle.speed_m_s == 2.0  # sent after the first target, it holds
    h.set_mode("LOITER")
    h.set_mode("GUIDED")
    target(h, 0.0, 0.0)
    assert h.sim.vehicle.speed_m_s == 10.0


def test_heartbeat_only_until_asked() -> None:
    h = Harness(gps_lock_s=2.0)
    h.run(3.0)
    assert {m.get_type() for m in h.out} == {"HEARTBEAT", "STATUSTEXT"}  # and the EKF's news
    assert len(h.of("HEARTBEAT")) == 3  # 1 Hz of vehicle time
    hb = h.of("HEARTBEAT")[0]
    assert (hb.type, hb.autopilot, hb.custom_mode) == (m2.MAV_TYPE_QUADROTOR, m2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0)
    assert h.command(m2.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 200_000) == m2.MAV_RESULT_ACCEPTED
    h.out.clear()
    h.run(1.0)
    gpi = h.of("GLOBAL_POSITION_INT")
    assert 4 <= len(gpi) <= 6  # 5 Hz
    assert gpi[-1].time_boot_ms == pytest.approx(3900, abs=110)  # the last one of 3.0 .. 4.0 s
    assert h.command(m2.MAV_CMD_SET_MESSAGE_INTERVAL, 33, -1) == m2.MAV_RESULT_ACCEPTED
    h.out.clear()
    h.run(1.0)
    assert not h.of("GLOBAL_POSITION_INT")
    assert h.command(m2.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1e5) == m2.MAV_RESULT_FAILED


def test_default_stream_rate() -> None:
    h = Harness(default_stream_hz=2.0, gps_lock_s=0.0)
    h.run(2.0)
    assert 3 <= len(h.of("GLOBAL_POSITION_INT")) <= 5 and h.of("SYS_STATUS") and h.of("HOME_POSITION")


def test_prearm_refusal_then_arm_takeoff_goto_rtl() -> None:
    h = Harness(prearm_s=5.0, gps_lock_s=2.0, ekf_gps_s=2.0)
    h.run(1.0)
    assert h.set_mode("GUIDED") == m2.MAV_RESULT_ACCEPTED  # any mode while disarmed
    assert h.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m2.MAV_RESULT_FAILED
    assert "PreArm: Gyros inconsistent" in h.texts()
    assert h.command(m2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 7) == m2.MAV_RESULT_FAILED  # not armed
    h.run(4.5)
    assert h.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m2.MAV_RESULT_ACCEPTED
    assert h.sim.heartbeat().base_mode & m2.MAV_MODE_FLAG_SAFETY_ARMED
    assert h.command(m2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 7) == m2.MAV_RESULT_ACCEPTED
    h.run(7.5)
    assert h.sim.alt_m == pytest.approx(7.0)
    assert h.command(m2.MAV_CMD_DO_CHANGE_SPEED, 1, 2, -1) == m2.MAV_RESULT_ACCEPTED
    # A position target 20 m north, 10 m east, relative altitude.
    lat, lon = h.sim.geo.field_to_wgs84(10.0, 20.0)
    mask = 0b110111111000
    h.sim.handle(
        wire(
            GCS.set_position_target_global_int_encode(
                0,
                1,
                1,
                m2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                mask,
                round(float(lat) * 1e7),
                round(float(lon) * 1e7),
                7.0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        )
    )
    h.run(math.hypot(10, 20) / 2.0 + 0.1)
    x, y, z = h.sim.vehicle.position_m
    assert (x, y, z) == pytest.approx((10.0, 20.0, 7.0), abs=0.02)
    h.command(m2.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 1e5)
    h.run(0.2)
    gpi = h.of("GLOBAL_POSITION_INT")[-1]
    x2, y2 = h.sim.geo.wgs84_to_field(gpi.lat / 1e7, gpi.lon / 1e7)
    assert (float(x2), float(y2), gpi.relative_alt / 1000) == pytest.approx((10.0, 20.0, 7.0), abs=0.02)
    assert gpi.alt == pytest.approx((584.0 + 7.0) * 1000, abs=2)
    # RTL as ArduCopter flies it: climb to RTL_ALT 15 m, fly home in as long as the S-curve of
    # WPNAV_SPEED/ACCEL/JERK (10 m/s, 2.5 m/s², 1 m/s³) takes, hover RTL_LOIT_TIME (5 s), descend
    # at LAND_SPEED (0.5 m/s), disarm.
    assert h.command(m2.MAV_CMD_NAV_RETURN_TO_LAUNCH) == m2.MAV_RESULT_ACCEPTED
    assert ARDUCOPTER.mode_name(h.sim.heartbeat().custom_mode) == "RTL"
    h.run(8.0 + 0.1)
    assert h.sim.alt_m == pytest.approx(15.0)
    h.run(h.sim.s.response_s + travel_time_s(math.hypot(10, 20), 10.0, 2.5, 1.0) + 0.1)
    assert h.sim.vehicle.position_m == pytest.approx((0.0, 0.0, 15.0), abs=1e-6) and h.sim.rtl_phase == "loiter"
    h.run(5.0 + 0.1)
    assert h.sim.rtl_phase == "descend"
    h.run(15.0 / 0.5 - 0.5)
    assert h.sim.armed and h.sim.alt_m > 0.0  # still descending at 0.5 m/s
    h.run(0.6)
    assert h.sim.vehicle.position_m == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
    assert not h.sim.armed and "Land complete" in h.texts()


def test_guided_needs_position_once_armed_and_auto_disarm() -> None:
    h = Harness(prearm_s=1.0, gps_lock_s=30.0, disarm_delay_s=10.0)
    h.run(1.5)
    assert h.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m2.MAV_RESULT_ACCEPTED  # armed in STABILIZE
    assert h.set_mode("GUIDED") == m2.MAV_RESULT_FAILED
    assert "Mode change to GUIDED failed: requires position" in h.texts()
    h.run(10.1)
    assert not h.sim.armed  # nobody took off


def test_takeoff_refused_outside_guided_and_unknown_command() -> None:
    h = Harness(**INSTANT_BOOT)
    h.run(0.1)
    assert h.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m2.MAV_RESULT_ACCEPTED
    assert h.command(m2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 7) == m2.MAV_RESULT_FAILED  # STABILIZE
    assert h.command(m2.MAV_CMD_DO_SET_CAM_TRIGG_DIST, 1) == m2.MAV_RESULT_UNSUPPORTED


def test_fault_switches() -> None:
    h = Harness(**INSTANT_BOOT)
    h.run(0.1)
    h.sim.refuse(m2.MAV_CMD_NAV_TAKEOFF, m2.MAV_RESULT_DENIED, "Takeoff: refused for the test", times=1)
    h.set_mode("GUIDED")
    h.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert h.command(m2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 7) == m2.MAV_RESULT_DENIED
    assert "Takeoff: refused for the test" in h.texts()
    assert h.command(m2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 7) == m2.MAV_RESULT_ACCEPTED
    h.run(8.0)
    # The pilot takes over: LOITER, the vehicle stops, position targets are ignored.
    h.sim.pilot_mode("LOITER")
    assert ARDUCOPTER.mode_name(h.sim.heartbeat().custom_mode) == "LOITER"
    lat, lon = h.sim.geo.field_to_wgs84(30.0, 0.0)
    h.sim.handle(
        wire(
            GCS.set_position_target_global_int_encode(
                0,
                1,
                1,
                6,
                0b110111111000,
                round(float(lat) * 1e7),
                round(float(lon) * 1e7),
                7.0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        )
    )
    h.run(2.0)
    assert h.sim.vehicle.x_m == pytest.approx(0.0)
    # The link drops: nothing out, nothing in, for 3 vehicle seconds.
    h.sim.drop_link(3.0)
    h.out.clear()
    h.sim.handle(wire(GCS.command_long_encode(1, 1, m2.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)))
    h.run(2.9)
    assert h.out == [] and h.sim.mode == "LOITER"
    h.run(1.1)  # heartbeats keep their 1 Hz schedule
    assert h.of("HEARTBEAT")


def test_battery_drains_with_the_current_drawn() -> None:
    h = Harness(**INSTANT_BOOT, battery_mah=28.0 * 100.0 / 3.6)
    h.run(0.1)
    h.set_mode("GUIDED")
    h.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    h.command(m2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5)
    h.run(25.0)
    assert h.sim.battery_pct == pytest.approx(75.0, abs=0.2)
    h.command(m2.MAV_CMD_REQUEST_MESSAGE, m2.MAVLINK_MSG_ID_SYS_STATUS)
    assert h.of("SYS_STATUS")[-1].battery_remaining == 75


def test_px4_flavour_modes_takeoff_and_reposition() -> None:
    h = Harness(flavour="px4", **INSTANT_BOOT)
    h.run(0.1)
    hb = h.sim.heartbeat()
    assert hb.autopilot == m2.MAV_AUTOPILOT_PX4 and PX4.mode_name(hb.custom_mode) == "POSCTL"
    assert h.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m2.MAV_RESULT_ACCEPTED
    assert (
        h.command(m2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 584.0 + 7.0) == m2.MAV_RESULT_ACCEPTED
    )
    assert h.sim.mode == "AUTO_TAKEOFF"
    h.run(7.1)
    assert h.sim.mode == "AUTO_LOITER" and h.sim.alt_m == pytest.approx(7.0)
    lat, lon = h.sim.geo.field_to_wgs84(-6.0, 8.0)
    h.sim.handle(
        wire(
            GCS.command_int_encode(
                1,
                1,
                m2.MAV_FRAME_GLOBAL_INT,
                m2.MAV_CMD_DO_REPOSITION,
                0,
                0,
                -1,
                1,
                0,
                math.nan,
                round(float(lat) * 1e7),
                round(float(lon) * 1e7),
                584.0 + 7.0,
            )
        )
    )
    assert h.of("COMMAND_ACK")[-1].result == m2.MAV_RESULT_ACCEPTED
    h.run(5.1)
    assert h.sim.vehicle.position_m == pytest.approx((-6.0, 8.0, 7.0), abs=0.02)
    assert h.command(m2.MAV_CMD_DO_SET_MODE, *PX4.set_mode_params("AUTO_LAND")) == m2.MAV_RESULT_ACCEPTED
    h.run(14.0)  # 7 m down, the last 5 m at the landing speed
    assert h.sim.armed and h.sim.alt_m == 0.0  # on the ground: PX4's land detector, then COM_DISARM_LAND
    h.run(12.1)
    assert not h.sim.armed


@pytest.mark.parametrize(
    ("east_m", "north_m", "px4_s"),
    # PX4 SIH, default parameters, from 7 m: RTL commanded to disarmed (vehicle seconds)
    [(25.0, 25.0, 59.4), (6.2, 0.0, 21.8), (10.7, 0.0, 51.4)],
)
def test_px4_returns_as_px4_sih_did_and_within_the_reserve(east_m: float, north_m: float, px4_s: float) -> None:
    """With PX4's descent speed (MPC_Z_V_AUTO_DN 1.5 m/s, here also the climb) and MPC_LAND_SPEED
    0.7 m/s: the cone near home, RTL_RETURN_ALT 30 m beyond RTL_MIN_DIST, home at MPC_XY_CRUISE,
    the landing speeds, the land detector; within 2 s of PX4 SIH, and never longer than the
    reserve the agent keeps for it from the parameters the simulator answers."""
    h = Harness(flavour="px4", climb_m_s=1.5, land_speed_m_s=0.7, rtl_alt_m=30.0, **INSTANT_BOOT)
    h.run(0.1)
    h.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    h.command(m2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 584.0 + 7.0)
    h.run(6.0)
    h.sim.vehicle.set_target(east_m, north_m, 7.0)
    h.run(60.0)
    assert h.sim.vehicle.position_m == pytest.approx((east_m, north_m, 7.0), abs=0.01)
    assert h.command(m2.MAV_CMD_NAV_RETURN_TO_LAUNCH) == m2.MAV_RESULT_ACCEPTED
    t0 = h.sim.boot_s
    while h.sim.armed and h.sim.boot_s - t0 < 200.0:
        h.run(0.05)
    flown_s = h.sim.boot_s - t0
    assert h.sim.vehicle.position_m == pytest.approx((0.0, 0.0, 0.0), abs=0.01)
    assert flown_s == pytest.approx(px4_s, abs=2.0)
    reserve_s = h.sim.px4_return.time_s(math.hypot(east_m, north_m), 7.0, speed_m_s=2.0, climb_m_s=1.5)
    assert flown_s <= reserve_s


def test_parameters() -> None:
    h = Harness()
    h.sim.handle(wire(GCS.param_set_encode(1, 1, b"RTL_ALT", 700.0, m2.MAV_PARAM_TYPE_REAL32)))
    assert h.sim.s.rtl_alt_m == pytest.approx(7.0)
    pv = h.of("PARAM_VALUE")[-1]
    assert (pv.param_id, pv.param_value) == ("RTL_ALT", 700.0)
    h.sim.handle(wire(GCS.param_request_list_encode(1, 1)))
    assert {p.param_id for p in h.of("PARAM_VALUE")} >= {
        "RTL_ALT", "RTL_SPEED", "RTL_LOIT_TIME", "LAND_SPEED", "WPNAV_SPEED", "WPNAV_ACCEL", "WPNAV_JERK",
        "PSC_JERK_XY", "BATT_CAPACITY", "FS_GCS_ENABLE", "BATT_FS_LOW_ACT", "FENCE_ENABLE",
    }  # fmt: skip


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.udp
def test_served_over_udp_to_a_pymavlink_ground_station() -> None:
    """mavutil (as a ground station would use it) sees heartbeats, streams and the speed-up."""
    port = free_udp_port()

    async def run() -> tuple[int, list[int]]:
        async with MavlinkVehicleServer(f"udpout:127.0.0.1:{port}", speedup=10.0):
            conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
            try:
                hb = None
                deadline = time.monotonic() + 5.0
                while hb is None and time.monotonic() < deadline:
                    hb = conn.recv_match(type="HEARTBEAT", blocking=False)
                    await asyncio.sleep(0.01)
                assert hb is not None
                conn.mav.command_long_send(1, 1, m2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 2, 100_000, 0, 0, 0, 0, 0)
                times: list[int] = []
                t0 = time.monotonic()
                while time.monotonic() - t0 < 1.0:
                    msg = conn.recv_match(type="SYSTEM_TIME", blocking=False)
                    if msg is not None:
                        times.append(int(msg.time_boot_ms))
                    await asyncio.sleep(0.005)
                return int(hb.autopilot), times
            finally:
                conn.close()

    autopilot, times = asyncio.run(run())
    assert autopilot == m2.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert len(times) > 5 and times == sorted(times) and times[-1] > times[0]


def test_the_vehicle_clock_runs_speedup_times_the_loop_clock() -> None:
    """On a virtual-clock loop, in memory: 1 s of the loop's time is 10 s of ``time_boot_ms``."""

    async def run() -> list[tuple[float, int]]:
        server, link = MavlinkVehicleServer.in_memory(speedup=10.0)
        seen: list[tuple[float, int]] = []
        loop = asyncio.get_running_loop()
        link.add_listener(
            lambda m: seen.append((loop.time(), int(m.time_boot_ms))) if m.get_type() == "SYSTEM_TIME" else None
        )
        async with server:
            link.send(link.mav.command_long_encode(1, 1, m2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 2, 100_000, 0, 0, 0, 0, 0))
            await asyncio.sleep(1.0)
        return seen

    seen = run_virtual(run())
    (t0, b0), (t1, b1) = seen[0], seen[-1]
    assert len(seen) >= 90  # every 0.1 vehicle seconds
    assert (b1 - b0) / 1000 == pytest.approx(10.0 * (t1 - t0), abs=0.02)


def test_geo_of_home() -> None:
    h = Harness(gps_lock_s=0.0, home_lat_deg=47.3977, home_lon_deg=8.5456, home_alt_m=488.0, start_xy_m=(3.0, 4.0))
    h.run(0.1)
    h.command(m2.MAV_CMD_REQUEST_MESSAGE, m2.MAVLINK_MSG_ID_HOME_POSITION)
    home = h.of("HOME_POSITION")[-1]
    lat, lon = GeoFrame(47.3977, 8.5456).field_to_wgs84(3.0, 4.0)
    assert (home.latitude, home.longitude, home.altitude) == (round(float(lat) * 1e7), round(float(lon) * 1e7), 488000)


# ---- ArduCopter SITL's figures (V4.7.0-dev, copter.parm, measured through the pymavlink backend) ----
# Legs at 7 m, 2 m/s: (length m, s to within 0.5 m of the target, s to below 0.3 m/s there), peak 1.95-1.99 m/s.
SITL_LEGS = [(4.0, 2.8, 3.6), (10.0, 5.7, 6.6), (20.0, 10.7, 11.6), (40.0, 20.6, 21.5)]


def guided_at_7m(**kw: object) -> Harness:
    h = Harness(**INSTANT_BOOT, **kw)
    h.run(0.1)
    h.set_mode("GUIDED")
    h.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    h.command(m2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 7)
    h.run(7.5)
    target(h, 0.0, 0.0)  # the first target resets the speed to WPNAV_SPEED ...
    h.command(m2.MAV_CMD_DO_CHANGE_SPEED, 1, 2, -1)  # ... set again after it
    return h


@pytest.mark.parametrize(("length_m", "arrive_s", "settle_s"), SITL_LEGS)
def test_a_leg_takes_as_long_as_in_arducopter_sitl(length_m: float, arrive_s: float, settle_s: float) -> None:
    h = guided_at_7m()
    x0, y0, _ = h.sim.vehicle.position_m
    target(h, x0 + length_m, y0)
    dt_s, t, speeds = 0.02, 0.0, []
    arrived = settled = None
    while settled is None and t < 60.0:
        h.sim.step(dt_s)
        t += dt_s
        x, y, _ = h.sim.vehicle.position_m
        speed = math.hypot(*h.sim._vel[:2])
        speeds.append(speed)
        if arrived is None and math.hypot(x - x0 - length_m, y - y0) <= 0.5:
            arrived = t
        if arrived is not None and speed <= 0.3:
            settled = t
    assert arrived == pytest.approx(arrive_s, rel=0.1) and settled == pytest.approx(settle_s, rel=0.1)
    assert max(speeds) <= 2.0 + 1e-9 and (length_m < 10.0 or max(speeds) >= 1.95)


def test_a_leg_is_smooth_and_accelerates_as_arducopter_does() -> None:
    """SITL on a 40 m leg: barely moving for ~0.5 s, 1.9 m/s at 1.6 s; the S-curve's acceleration
    never above WPNAV_ACCEL (2.5 m/s²), its jerk never above PSC_JERK_XY (5 m/s³)."""
    h = guided_at_7m()
    x0, y0, _ = h.sim.vehicle.position_m
    target(h, x0 + 40.0, y0)
    speeds = []
    for _ in range(150):  # 3 s
        h.sim.step(0.02)
        speeds.append(math.hypot(*h.sim._vel[:2]))
    assert speeds[int(0.45 / 0.02) - 1] == 0.0
    assert speeds[int(1.6 / 0.02) - 1] == pytest.approx(1.9, abs=0.15)
    accel = [(b - a) / 0.02 for a, b in zip(speeds, speeds[1:])]
    jerk = [(b - a) / 0.02 for a, b in zip(accel, accel[1:])]
    assert max(accel) <= 2.5 + 1e-6 and max(abs(j) for j in jerk) <= 5.0 * 1.1


def test_prearm_and_position_checks_last_as_long_as_in_arducopter_sitl() -> None:
    """SITL from boot: the EKF origin (home, positions) at 20 s; every arming refused until ~23 s
    (Gyros inconsistent), then allowed in STABILIZE; GUIDED refused once armed, and arming in
    GUIDED refused with "Need Position Estimate", until the EKF uses GPS at ~41.5 s."""
    h = Harness()
    h.run(19.9)
    assert not h.sim.position_ok and not h.sim.home_set
    h.run(0.2)
    assert h.sim.position_ok and "EKF3 IMU0 origin set" in h.texts()
    assert h.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m2.MAV_RESULT_FAILED  # 20.1 s, STABILIZE
    assert h.texts()[-1] == "PreArm: Gyros inconsistent"
    h.run(3.0)
    assert h.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m2.MAV_RESULT_ACCEPTED  # 23.1 s, STABILIZE
    assert h.set_mode("GUIDED") == m2.MAV_RESULT_FAILED
    assert h.texts()[-1] == "Mode change to GUIDED failed: requires position"
    assert h.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 0) == m2.MAV_RESULT_ACCEPTED
    assert h.set_mode("GUIDED") == m2.MAV_RESULT_ACCEPTED  # any mode while disarmed
    h.run(10.0)
    assert h.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m2.MAV_RESULT_FAILED  # 33 s, GUIDED
    assert h.texts()[-1] == "Arm: Need Position Estimate"
    h.run(41.6 - h.sim.boot_s)
    assert "EKF3 IMU0 is using GPS" in h.texts()
    assert h.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m2.MAV_RESULT_ACCEPTED  # SITL: armed at 43 s


def test_the_battery_drains_as_sitls_default_battery() -> None:
    """SITL's 3300 mAh battery: 98 % after take-off, 86 % 50 s later; its 15 % reserve after about
    350 s armed."""
    h = guided_at_7m()
    start = h.sim.battery_pct
    h.run(50.0)
    assert start - h.sim.battery_pct == pytest.approx(12.0, abs=1.0)
    h.command(m2.MAV_CMD_REQUEST_MESSAGE, m2.MAVLINK_MSG_ID_BATTERY_STATUS)
    status = h.of("BATTERY_STATUS")[-1]
    assert status.current_consumed == round(h.sim.battery_used_mah) and status.current_battery == 2800
    while h.sim.battery_pct > 15.0:
        h.run(1.0)
    assert h.sim.boot_s == pytest.approx(350.0, rel=0.1)
