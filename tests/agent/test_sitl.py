"""Missions flown against the real ArduCopter SITL firmware (``../shared/sitl/arducopter``, or
``$ARDUPILOT_SITL``), as users fly it: over TCP to SERIAL0, the pymavlink backend, at a speed-up
of 5. Skipped, with the reason, where the binary is absent."""

from __future__ import annotations

import asyncio
import json
import math
import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml
from pymavlink import mavutil

from agent.autopilot.mavlink import MavlinkAutopilot
from agent.cli import mission_autopilot
from agent.config import parse_mission
from agent.journal import Journal, read_journal
from agent.mission.driver import fly_mission
from agent.tasks import task_scope
from sim.world import autopilot_flight, build_world

ROOT = Path(__file__).resolve().parents[2]
SITL_DIR = ROOT.parent / "shared" / "sitl"
BINARY = Path(os.environ.get("ARDUPILOT_SITL", SITL_DIR / "arducopter"))
SPEEDUP = 5

pytestmark = [
    pytest.mark.sitl,
    pytest.mark.skipif(not BINARY.is_file(), reason=f"no ArduCopter SITL binary at {BINARY}"),
]


@dataclass
class Sitl:
    process: subprocess.Popen[bytes]
    port: int
    cwd: Path


@pytest.fixture
def sitl(tmp_path: Path) -> Iterator[Sitl]:
    """ArduCopter SITL on a random instance, in a directory of its own, stopped at the end."""
    instance = random.randrange(10, 60)
    defaults = ",".join(str(BINARY.parent / p) for p in ("copter.parm", "rtl7m.parm"))
    cwd = tmp_path / "sitl"
    cwd.mkdir()
    process = subprocess.Popen(
        [str(BINARY), "--model", "+", "--speedup", str(SPEEDUP), "--defaults", defaults, f"-I{instance}", "--wipe"],
        cwd=cwd,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        yield Sitl(process, 5760 + 10 * instance, cwd)
    finally:
        process.kill()
        process.wait()


def test_a_mission_against_arducopter_sitl_loses_nothing_and_lands(sitl: Sitl, tmp_path: Path) -> None:
    data = {
        "name": "sitl",
        "seed": 3,
        "budget_s": 90.0,
        "field": {"synthetic": {"seed": 3, "size_m": [30.0, 30.0], "n_patches": 30, "patch_radius_m": 1.5}},
        "gp": {"grid_cells": 64},
        "autopilot": {"connect": f"tcp:127.0.0.1:{sitl.port}"},
        "output_dir": str(tmp_path),
    }
    mission = parse_mission(data)
    world = build_world(mission)
    statuses: list[str] = []
    flight = autopilot_flight(mission, world, mission_autopilot(mission, world.area, on_status=statuses.append))
    journal = Journal.create(tmp_path, name="sitl")

    guided_speeds: list[float] = []
    capture_speeds: list[float] = []
    camera_capture = flight.camera.capture

    async def capture_at_rest():  # the ground speed the autopilot reports as each frame is taken
        autopilot = flight.autopilot
        assert isinstance(autopilot, MavlinkAutopilot)
        capture_speeds.append(autopilot.tm.ground_speed_m_s)
        return await camera_capture()

    flight.camera.capture = capture_at_rest  # type: ignore[method-assign]

    async def watch_speed() -> None:  # the ground speed the autopilot reports while the agent flies it
        autopilot = flight.autopilot
        assert isinstance(autopilot, MavlinkAutopilot)
        while True:
            await asyncio.sleep(0.05)
            if autopilot.link is not None and autopilot.mode == "GUIDED":
                guided_speeds.append(autopilot.tm.ground_speed_m_s)

    async def fly():
        async with asyncio.timeout(600), task_scope() as tg:
            watcher = tg.create_task(watch_speed())
            try:
                return await fly_mission(
                    mission,
                    autopilot=flight.autopilot,
                    camera=flight.camera,
                    area=world.area,
                    truth=world.truth,
                    journal=journal,
                )
            finally:
                watcher.cancel()

    try:
        result = asyncio.run(fly())
    finally:
        journal.close()
    assert result.stop_reason in ("budget", "return reserve", "map complete")
    contents = read_journal(journal.path)
    frames = [r for r in contents.steps if "observations" in r]
    samples = sum(len(r["observations"]["weed_fraction"]) for r in frames)
    assert len(frames) >= 10 and samples == result.state.gp.n == len(frames) * mission.cells_per_side**2
    assert "landed and disarmed" in statuses and any(s.startswith("found ArduPilot") for s in statuses)
    assert (result.steps[-1].weed_coverage_pct or 0.0) > 0.0
    # The reserve is ArduCopter's own RTL, read from its parameters: the budget holds to touchdown.
    assert result.budget_used_s <= mission.budget_s + 2.0, result.budget_used_s
    # ArduCopter resets the speed to WPNAV_SPEED (10 m/s) at the first target: it is set again.
    assert len(guided_speeds) > 100 and max(guided_speeds) <= 2.2, max(guided_speeds)
    # Each leg ends when the vehicle is there and has slowed below 0.3 m/s: frames at rest.
    assert len(capture_speeds) == len(frames) and max(capture_speeds) <= 0.3, max(capture_speeds)
    # The real autopilot's telemetry is believed as it comes: nothing dropped, no flap, and its
    # dead-agent failsafes are read and reported.
    t = result.telemetry
    assert t["implausible_dropped"] == 0 and t["mode_flaps_debounced"] == 0 and t["foreign_heartbeats"] == 0, t
    (report,) = [s for s in statuses if s.startswith("failsafes for a dead agent: GCS heartbeat loss")]
    print(f"\n{report}")
    assert "=?" not in report, report  # each parameter answered, under its 4.7 name or the older one


@pytest.mark.parametrize(
    ("sig", "params"),
    [(signal.SIGKILL, "FS_GCS_ENABLE 1\nMAV_GCS_SYSID 1\n"), (signal.SIGTERM, "")],
    ids=["kill-9-autopilot-failsafe", "sigterm-agent-return"],
)
def test_killed_or_terminated_mid_mission_the_vehicle_lands_at_home(
    tmp_path: Path, sig: signal.Signals, params: str
) -> None:
    """Against the real firmware, the agent in a subprocess: after ``kill -9`` nothing of the agent
    runs, and with the README's advice (FS_GCS_ENABLE 1, MAV_GCS_SYSID the agent's system id)
    ArduCopter notices the agent's heartbeat is gone and returns to launch by itself; after
    SIGTERM, with SITL's default parameters (those failsafes off), the agent itself returns,
    lands and writes its summary. A ground station on SERIAL1 (system 254, whose heartbeats the
    failsafe does not count) watches."""
    instance = random.randrange(10, 60)
    port = 5760 + 10 * instance
    cwd = tmp_path / "sitl"
    cwd.mkdir()
    dead_agent = tmp_path / "dead_agent.parm"
    dead_agent.write_text(params)
    defaults = ",".join([*(str(BINARY.parent / p) for p in ("copter.parm", "rtl7m.parm")), str(dead_agent)])
    sitl = subprocess.Popen(
        [str(BINARY), "--model", "+", "--speedup", str(SPEEDUP), "--defaults", defaults, f"-I{instance}", "--wipe"],
        cwd=cwd,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    mission = tmp_path / "mission.yaml"
    data = {
        "name": "sitl-kill",
        "seed": 3,
        "budget_s": 300.0,
        "field": {"synthetic": {"seed": 3, "size_m": [30.0, 30.0], "n_patches": 30, "patch_radius_m": 1.5}},
        "gp": {"grid_cells": 64},
        "autopilot": {"connect": f"tcp:127.0.0.1:{port}"},
        "failsafe": {"require_autopilot_failsafes": False},
    }
    mission.write_text(yaml.safe_dump(data))
    agent = None
    gcs = None
    try:
        time.sleep(1.0)  # SITL opens its ports
        agent = subprocess.Popen(
            [sys.executable, "-m", "agent.cli", "run", str(mission), "--output-dir", str(tmp_path / "runs"), "--quiet"],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            env={**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "300"},
        )
        deadline = time.monotonic() + 400.0
        while gcs is None:  # SERIAL1 opens once the agent has connected to SERIAL0
            try:
                gcs = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port + 2}", source_system=254, source_component=190)
            except ConnectionRefusedError:
                assert time.monotonic() < deadline and agent.poll() is None, "SITL's SERIAL1 never opened"
                time.sleep(1.0)
        home: tuple[float, float] | None = None
        last: tuple[float, float, float] | None = None
        asked = 0.0
        modes: list[int] = []
        killed = landed = False
        while time.monotonic() < deadline and not landed:
            if time.monotonic() - asked > 2.0:  # the stream, and our own heartbeat, on this port
                gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                interval = mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
                gcs.mav.command_long_send(1, 1, interval, 0, 33, 200_000, 0, 0, 0, 0, 0)  # GLOBAL_POSITION_INT, 5 Hz
                asked = time.monotonic()
            msg = gcs.recv_match(type=["HEARTBEAT", "GLOBAL_POSITION_INT"], blocking=True, timeout=1.0)
            if msg is None or msg.get_srcSystem() != 1 or msg.get_srcComponent() != 1:
                continue
            if msg.get_type() == "GLOBAL_POSITION_INT":
                if msg.lat != 0:
                    last = (msg.lat / 1e7, msg.lon / 1e7, msg.relative_alt / 1000.0)
                    home = home or last[:2]
                continue
            armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if killed:
                modes.append(int(msg.custom_mode))
                landed = not armed
            elif armed and last is not None and last[2] > 6.0 and not killed:
                logs = list((tmp_path / "runs").glob("*/log.jsonl"))
                steps = sum(1 for r in read_journal(logs[0]).records if r.get("kind") == "step") if logs else 0
                if steps >= 5:
                    agent.send_signal(sig)
                    killed = True
        _, err_bytes = agent.communicate(timeout=120.0)  # after SIGTERM: the summary and plots first
        rc, err = agent.returncode, err_bytes.decode()
    finally:
        if agent is not None and agent.poll() is None:
            agent.kill()
            agent.wait()
        if gcs is not None:
            gcs.close()
        sitl.kill()
        sitl.wait()
    assert killed and landed, (modes, err[-2000:])
    assert 6 in modes, modes  # COPTER_MODE_RTL, entered by the autopilot itself
    assert home is not None and last is not None
    north_m = (last[0] - home[0]) * 111_195.0
    east_m = (last[1] - home[1]) * 111_195.0 * math.cos(math.radians(home[0]))
    assert math.hypot(north_m, east_m) < 2.0 and last[2] < 0.5, (north_m, east_m, last)  # landed at home
    if sig == signal.SIGKILL:  # nothing of the agent ran: no summary, the autopilot's own RTL
        assert rc == -signal.SIGKILL and "GCS heartbeat loss: on (FS_GCS_ENABLE=1, MAV_GCS_SYSID=1" in err
        assert not list((tmp_path / "runs").glob("*/summary.json"))
    else:
        assert rc == 143 and "ended by SIGTERM" in err and "GCS heartbeat loss: OFF (FS_GCS_ENABLE=0" in err, err
        (summary,) = (tmp_path / "runs").glob("*/summary.json")
        assert json.loads(summary.read_text())["stop_reason"] == "interrupted"
