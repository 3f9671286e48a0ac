"""The same mission flown in-process and over MAVLink (pymavlink and MAVSDK) against the MAVLink
simulator on loopback UDP at 20x, with a ground station watching; and the CLI's ``sim`` and
``run --connect`` together.

How "the same coverage" is judged: over MAVLink the mission clock is the vehicle's, so at 20x each
step's compute (~15 ms here, more on a loaded machine) and command latency cost ~0.3-0.8 vehicle
seconds of hover that the in-process clock never sees, and a 120 s mission takes 10-30 % fewer
frames. The comparison is therefore at equal frames: after the MAVLink run's last frame, its weed
and map coverage must match the in-process run's after the same number of frames within
TOLERANCE_PCT points. The loop plans from the waypoint it arrived at, so both runs fly the same
path (measured difference: 0.02 points) until the planner meets a near-tie (utilities within
~1e-3) that the telemetry's millimetre offsets break the other way; in the runs where that came
early the difference was up to 8 points.
"""

from __future__ import annotations

import asyncio
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import flights
import numpy as np
import pytest
import yaml
from mavlink_harness import SMALL, fly_in_memory, fly_over_mavlink, free_udp_port
from pymavlink import mavutil
from virtual_clock import run_virtual

from agent.autopilot.codec import mavlink2 as m2
from agent.cli import main
from agent.config import parse_mission
from agent.journal import read_log
from sim.world import build_world

# Over MAVLink a frame is taken where telemetry puts the vehicle on arrival (within the 5 cm
# arrival tolerance, varying run to run), in-process exactly at the waypoint. The maps differ by
# that much, and where two candidate paths are a near-tie the planner can take the other one:
# usually the coverage after as many frames is equal to 0.1 %, and after such a flip it has been
# up to 11 points apart.
TOLERANCE_PCT = 15.0
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def in_process():
    """The reference: the same mission on the in-process simulator (this also warms JAX up)."""
    return flights.fly(SMALL).result


def check_against_reference(flown, reference) -> None:
    """The same mission over MAVLink as in-process, the simulator flying the in-process vehicle's
    constant-speed legs (``scurve=False``): the maps and the frame count agree."""
    result, ref = flown.result, reference
    assert result.stop_reason in ("budget", "return reserve", "map complete")
    assert result.budget_used_s <= flown.mission.budget_s + 2.0
    n = min(len(result.steps), len(ref.steps))
    same_frames = ref.steps[n - 1]
    assert abs(result.steps[n - 1].weed_coverage_pct - same_frames.weed_coverage_pct) <= TOLERANCE_PCT
    assert abs(result.steps[n - 1].map_coverage_pct - same_frames.map_coverage_pct) <= TOLERANCE_PCT
    # The vehicle-clock cost of compute stays moderate: at least half the frames the in-process
    # run took in as much of its budget (the simulator's RTL reserve is its own, larger one).
    used_s = result.steps[-1].budget_used_s
    in_as_much = len([s for s in ref.steps if s.budget_used_s <= used_s])
    assert len(result.steps) >= 0.5 * in_as_much
    print(
        f"\nweed coverage over MAVLink {result.steps[-1].weed_coverage_pct:.1f} % after {len(result.steps)} frames; "
        f"in-process {same_frames.weed_coverage_pct:.1f} % after as many, {ref.steps[-1].weed_coverage_pct:.1f} % "
        f"after all its {len(ref.steps)}, {in_as_much} in {used_s:.0f} s"
    )
    # Every frame is in the journal; coverage only grows; the path stays in the field.
    per_frame = flown.mission.cells_per_side**2
    assert flown.observations == per_frame * flown.frames_captured == result.state.gp.n
    w = [s.weed_coverage_pct for s in result.steps]
    assert all(b >= a for a, b in zip(w, w[1:]))
    assert flown.world.area.contains(result.trajectory_m).all()
    # The geo chain, both ways: what the vehicle was told (its east/north of home, home = start)
    # is what the planner chose, and the frames were taken where the vehicle was.
    start = np.asarray(flown.world.area.start_m)
    planned = np.asarray([r["next_waypoint_m"] for r in flown.records if "next_waypoint_m" in r])
    flown_to = np.asarray([p[:2] for p in flown.server.sim.setpoints]) + start
    assert len(planned) == len(result.steps) - 1
    dist = np.hypot(*(flown_to[:, None, :] - planned[None, :, :]).transpose(2, 0, 1))
    assert dist.min(axis=1).max() < 0.02  # every target sent is a planned waypoint (to 2 cm)
    positions = np.asarray([[s.x_m, s.y_m] for s in result.steps[1:]])
    assert np.abs(positions - planned[: len(positions)]).max() < 0.06  # arrived within the tolerance
    x, y, z = flown.server.sim.vehicle.position_m
    assert not flown.server.sim.armed and z == 0.0 and math.hypot(x, y) < 0.1  # home, landed


def test_pymavlink_mission_in_memory_matches_in_process(in_process, tmp_path) -> None:
    check_against_reference(run_virtual(fly_in_memory(SMALL, tmp_path, scurve=False)), in_process)


@pytest.mark.udp
def test_pymavlink_mission_matches_in_process_with_a_ground_station_watching(in_process, tmp_path) -> None:
    gcs_port = free_udp_port()
    heard: dict[str, list] = {"heartbeats": [], "positions": []}

    async def ground_station(server, flight, steps, events) -> None:
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{gcs_port}", source_system=255, source_component=190)

        def touched_down() -> bool:  # heard the vehicle fly, then at ground level once it disarmed
            alts = [p[3] for p in heard["positions"]]
            return bool(alts) and max(alts) > 0 and alts[-1] == 0 and not server.sim.armed

        try:
            while not touched_down():
                gcs.mav.heartbeat_send(m2.MAV_TYPE_GCS, m2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                while (msg := gcs.recv_match(blocking=False)) is not None:
                    if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 1:
                        heard["heartbeats"].append((server.sim.boot_s, int(msg.custom_mode), int(msg.base_mode)))
                    elif msg.get_type() == "GLOBAL_POSITION_INT":
                        heard["positions"].append((msg.time_boot_ms, msg.lat, msg.lon, msg.relative_alt))
                await asyncio.sleep(0.01)
        finally:
            gcs.close()

    flown = asyncio.run(
        fly_over_mavlink(
            SMALL,
            tmp_path,
            during=ground_station,
            extra_listen=(f"udpin:127.0.0.1:{gcs_port}",),
            during_settle_s=10.0,
            scurve=False,
        )
    )
    check_against_reference(flown, in_process)
    # The ground station saw the vehicle throughout: 1 Hz heartbeats of vehicle time, GUIDED (4)
    # and RTL (6), and its positions (stamped with the vehicle's clock) to touchdown.
    beats = heard["heartbeats"]
    flown_s = flown.result.budget_used_s
    assert len(beats) >= 0.8 * flown_s
    assert {4, 6} <= {mode for _, mode, _ in beats}
    boot_ms = np.asarray([p[0] for p in heard["positions"]])
    assert heard["positions"][-1][3] == 0 and len(boot_ms) > 2 * flown_s
    assert np.diff(boot_ms).max() < 2000, np.diff(boot_ms).max()  # never 2 vehicle seconds without a position


@pytest.mark.udp
def test_mavsdk_mission_matches_in_process(in_process, tmp_path) -> None:
    flown = asyncio.run(fly_over_mavlink(SMALL, tmp_path, backend="mavsdk", scurve=False))
    check_against_reference(flown, in_process)
    assert ("COMMAND_INT", m2.MAV_CMD_DO_REPOSITION) in flown.server.sim.commands_seen  # the backend's waypoints


@pytest.mark.udp
def test_cli_sim_and_run_connect(tmp_path, capsys) -> None:
    """``sim --field`` boots the vehicle at the start point of a field placed by origin and heading;
    ``run --connect`` flies that mission there, and lands where it took off."""
    from agent.geo import GeoFrame

    port = free_udp_port()
    origin = {"lat_deg": 47.3977, "lon_deg": 8.5456, "alt_m": 488.0}
    # 120 s: the return reserve is the simulator's RTL (climb to 15 m, loiter 5 s, land at 0.5 m/s).
    data = {**SMALL, "budget_s": 120.0, "autopilot": {"placement": "origin", "origin": origin, "heading_deg": 30.0}}
    mission = tmp_path / "mission.yaml"
    mission.write_text(yaml.safe_dump(data))
    start = build_world(parse_mission(data)).area.start_m
    home_lat, home_lon = GeoFrame(47.3977, 8.5456, 488.0, 30.0).field_to_wgs84(*start)
    sim = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "agent.cli",
            "sim",
            "--listen",
            f"udpout:127.0.0.1:{port}",
            "--speedup",
            "20",
            "--field",
            str(mission),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # Ctrl-C reaches it, even under `cmd &`
    )
    try:
        code = main(
            [
                "run",
                str(mission),
                "--connect",
                f"udpin:127.0.0.1:{port}",
                "--output-dir",
                str(tmp_path / "runs"),
                "--quiet",
            ]
        )
    finally:
        sim.send_signal(signal.SIGINT)
        out, err = sim.communicate(timeout=20)
    assert code == 0
    (run,) = (tmp_path / "runs").iterdir()
    records = read_log(run / "log.jsonl")
    resolved = yaml.safe_load((run / "mission.yaml").read_text())
    assert resolved["autopilot"]["connect"] == f"udpin:127.0.0.1:{port}"
    assert len(records) >= 10 and (run / "summary.json").is_file()
    steps = [r for r in records if r["kind"] == "step"]
    assert (steps[0]["x_m"], steps[0]["y_m"]) == pytest.approx(start, abs=0.05)  # took off at the start point
    xy = np.asarray([[r["x_m"], r["y_m"]] for r in steps])
    assert (xy >= -0.5).all() and (xy <= 30.5).all()  # flew over the field, in the field frame
    cli_err = capsys.readouterr().err
    assert "flying over MAVLink (pymavlink)" in cli_err and "landed and disarmed" in cli_err
    wire_lat, wire_lon = (
        round(float(home_lat) * 1e7) / 1e7,
        round(float(home_lon) * 1e7) / 1e7,
    )  # HOME_POSITION is in degE7
    assert f"home {wire_lat:.7f}, {wire_lon:.7f}" in cli_err  # the agent heard the home the simulator booted at
    assert sim.returncode == 0 and "simulator stopped" in err and "at x20" in err and "the start point of" in err, (
        out,
        err,
    )


def test_sim_refuses_a_bad_endpoint_or_home(capsys) -> None:
    assert main(["sim", "--listen", "udp-ish:nowhere"]) == 2
    assert "--listen" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(["sim", "--home", "47.4,8.5"])
    assert info.value.code == 2 and "expected LAT,LON,ALT" in capsys.readouterr().err


def test_waypoint_altitudes_are_sent_and_fenced_over_mavlink(tmp_path) -> None:
    """With altitudes to choose from, the planner's altitude goes out with each position target
    (the simulator flies there, the camera's frames are taken from there); an altitude above the
    geofence's ceiling is refused by the mission file, before anything flies. Here the vehicle
    takes off to 14 m and, with survey frames worth nothing, the planner sends it down to 7 m."""
    data = {
        **SMALL,
        "budget_s": 70.0,
        "vehicle": {"alt_m": 14.0, "altitudes_m": [7.0, 14.0]},
        "planner": {"weed": {"survey_weight": 0.0}},
    }
    flown = run_virtual(fly_in_memory(data, tmp_path))
    assert {round(p[2], 3) for p in flown.server.sim.setpoints} == {7.0}
    frame_alts = [round(s.alt_m, 1) for s in flown.result.steps if s.alt_m is not None]
    assert frame_alts[0] == 14.0 and set(frame_alts[1:]) == {7.0}  # telemetry put the camera there
    weed = [s.weed_coverage_pct for s in flown.result.steps]
    assert weed[0] == 0.0 < (weed[-1] or 0.0)  # the 14 m frame found no weed, the 7 m frames did
    assert flown.result.stop_reason in ("budget", "return reserve", "map complete")
    with pytest.raises(Exception, match=r"vehicle.altitudes_m: 14.0 m is outside failsafe altitude limits"):
        parse_mission({**data, "failsafe": {"max_alt_m": 10.0}})


def test_the_return_reserve_is_the_autopilots_own_rtl(tmp_path) -> None:
    """The reserve is ArduCopter's RTL as its parameters say (climb to RTL_ALT, WPNAV_SPEED
    home, RTL_LOIT_TIME, LAND_SPEED down, touchdown): the budget holds to touchdown."""
    flown = run_virtual(fly_in_memory({**SMALL, "budget_s": 150.0}, tmp_path, rtl_alt_m=15.0))
    assert any(s.startswith("RTL: at 15 m, 10 m/s, loiter 5 s, land 0.5 m/s") for s in flown.statuses)
    assert flown.result.stop_reason == "return reserve"
    assert 140.0 < flown.result.budget_used_s <= 150.0 + 2.0  # at touchdown, disarmed


def test_the_return_profile_times_arducopters_rtl() -> None:
    from agent.autopilot.base import ReturnProfile, travel_time_s

    straight = ReturnProfile()  # the built-in vehicle: home at the mission's speed, down at the climb rate
    assert straight.time_s(20.0, 7.0, speed_m_s=2.0, climb_m_s=1.0) == pytest.approx(10.0 + 7.0)
    # S-curves: 16 m with a 2.5 m/s² and 1 m/s³ limit never reaches 2.5 m/s² (v = a²/j = 6.25 m/s):
    # peak 4 m/s, 4 s up and 4 s down (SITL's 16 m return took about 8 s).
    assert travel_time_s(16.0, 10.0, 2.5, 1.0) == pytest.approx(8.0)
    assert travel_time_s(16.0, 10.0, 2.5) == pytest.approx(2 * (16.0 / 2.5) ** 0.5)  # no jerk limit
    assert travel_time_s(100.0, 2.0) == pytest.approx(50.0)
    # 200 m: cruise at 10 m/s, each ramp 10/2.5 + 2.5/1 = 6.5 s over 32.5 m.
    assert travel_time_s(200.0, 10.0, 2.5, 1.0) == pytest.approx(2 * 6.5 + (200.0 - 65.0) / 10.0)
    rtl = ReturnProfile(rtl_alt_m=15.0, speed_m_s=10.0, accel_m_s2=2.5, jerk_m_s3=1.0, loiter_s=5.0,
                        land_speed_m_s=0.5, settle_s=3.0)  # fmt: skip
    # 8 m up, 16 m home, 5 s, 15 m down at 0.5 m/s, 3 s.
    assert rtl.time_s(16.0, 7.0, speed_m_s=2.0, climb_m_s=1.0) == pytest.approx(8.0 + 8.0 + 5.0 + 30.0 + 3.0)
