"""Missions flown against the real ArduCopter SITL firmware (``../shared/sitl/arducopter``, or
``$ARDUPILOT_SITL``), as users fly it: both backends, over TCP to SERIAL0 and over UDP through
MAVProxy (``mavproxy.py`` from PyPI), at a speed-up of 5. One flight also has a pilot on SERIAL1
switching to LOITER for 15 s, and a 6 s (wall clock) cut of the agent's link. Skipped, with the reason, where
the binary (or MAVProxy, for its routes) is absent.

Every flight checks what the agent promises on a real autopilot: every frame is in the map and
the journal once, the vehicle lands and disarms, the ground speed in GUIDED never passes 2.2 m/s
(ArduCopter resets the speed to WPNAV_SPEED: the agent sets it again), the budget holds to
touchdown within 2 s (the return reserve is ArduCopter's own RTL, read from its parameters), and
every frame is taken at rest (below 0.3 m/s)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import pytest
import yaml
from flights import fly_async
from pymavlink import mavutil

from agent.app import build_flight
from agent.autopilot.base import Autopilot
from agent.autopilot.codec import mavlink2 as m2
from agent.autopilot.flavour import ARDUCOPTER
from agent.autopilot.mavlink import MavlinkAutopilot
from agent.autopilot.vehicle_link import VehicleLink
from agent.config import parse_mission
from agent.journal import Journal, read_journal
from agent.mission.driver import MissionResult
from agent.tasks import task_scope
from sim.sitl import Sitl, arducopter_sitl, mavproxy_binary, mavproxy_route, sitl_binary
from sim.world import build_world

SPEEDUP = 5
SETTLE_SPEEDUP = 20  # a boot to the pre-arm checks' pass: about 2 s of wall time instead of 5.6
LEG_S = 120.0  # the bound on a goto flown without the Commander
ROOT = Path(__file__).resolve().parents[2]

pytestmark = [
    pytest.mark.sitl,
    pytest.mark.skipif(not sitl_binary().is_file(), reason=f"no ArduCopter SITL binary at {sitl_binary()}"),
]
needs_mavproxy = pytest.mark.skipif(mavproxy_binary() is None, reason="no mavproxy.py on PATH (pip install MAVProxy)")


@pytest.fixture
def sitl(tmp_path: Path) -> Iterator[Sitl]:
    """ArduCopter SITL on a random instance, in a directory of its own, stopped at the end: booted
    at SETTLE_SPEEDUP until ready to arm (the agent's own wait for the GPS and the EKF is flown by
    ``test_mavsdk_over_tcp_started_1_s_into_the_boot``, on a vehicle booting)."""
    with arducopter_sitl(speedup=SPEEDUP, cwd=tmp_path / "sitl", settle_speedup=SETTLE_SPEEDUP) as running:
        yield running


@pytest.fixture
def booting_sitl(tmp_path: Path) -> Iterator[Sitl]:
    """ArduCopter SITL as ``sitl``, but booting at ``SPEEDUP`` from the start, as a vehicle powered
    on before the agent connects (ArduCopter waits for a client on SERIAL0 to boot: a probe)."""
    with arducopter_sitl(speedup=SPEEDUP, cwd=tmp_path / "sitl", boot=True) as running:
        yield running


class LinkCut:
    """A TCP relay between the agent and SITL that drops everything both ways while ``cut``."""

    def __init__(self, upstream_port: int) -> None:
        self.upstream_port = upstream_port
        self.cut = False
        self.dropped = 0
        self.port = 0

    @contextlib.asynccontextmanager
    async def serving(self) -> AsyncIterator[LinkCut]:
        server = await asyncio.start_server(self._client, "127.0.0.1", 0)
        self.port = server.sockets[0].getsockname()[1]
        try:
            async with server:
                yield self
        finally:
            server.close()

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        for _ in range(100):  # SITL opens its port a moment after it starts
            try:
                up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self.upstream_port)
                break
            except OSError:
                await asyncio.sleep(0.1)
        else:
            writer.close()
            return

        async def pump(src: asyncio.StreamReader, dst: asyncio.StreamWriter) -> None:
            while data := await src.read(4096):
                if self.cut:
                    self.dropped += len(data)
                    continue
                dst.write(data)
                await dst.drain()

        with contextlib.suppress(OSError, asyncio.CancelledError):
            async with asyncio.TaskGroup() as tg:
                tg.create_task(pump(reader, up_writer))
                tg.create_task(pump(up_reader, writer))
        writer.close()
        up_writer.close()


@dataclass
class Watched:
    """What the test saw while the agent flew."""

    guided_speeds: list[float] = field(default_factory=list)
    capture_speeds: list[float] = field(default_factory=list)
    statuses: list[str] = field(default_factory=list)
    sent_while_pilot: list[str] = field(default_factory=list)  # commands the agent sent while the pilot had it
    pilot_seconds: float = 0.0
    pilot_log: list[str] = field(default_factory=list)
    dropped_bytes: int = 0
    positions_m: list[tuple[float, float]] = field(default_factory=list)  # sampled at 20 Hz in GUIDED
    touchdown_s: float | None = None  # vehicle time: the return at rest at the ground (PX4)


def ground_speed(autopilot: Autopilot) -> float:
    assert isinstance(autopilot, VehicleLink)  # either backend: one telemetry model
    return autopilot.tm.ground_speed_m_s


def mission_data(connect: str, backend: str, tmp_path: Path, budget_s: float) -> dict[str, Any]:
    return {
        "name": "sitl",
        "seed": 3,
        "budget_s": budget_s,
        "field": {"synthetic": {"seed": 3, "size_m": [30.0, 30.0], "n_patches": 30, "patch_radius_m": 1.5}},
        "gp": {"grid_cells": 64},
        "autopilot": {"connect": connect, "backend": backend},
        "output_dir": str(tmp_path),
    }


class Steps:
    """The mission's steps as they come (``on_step``), and a wait for the n-th."""

    def __init__(self) -> None:
        self.steps: list[Any] = []
        self._waiters: list[tuple[int, asyncio.Event]] = []

    def __call__(self, step: Any) -> None:
        self.steps.append(step)
        for n, reached in self._waiters:
            if len(self.steps) >= n:
                reached.set()

    async def reached(self, n: int) -> None:
        if len(self.steps) >= n:
            return
        reached = asyncio.Event()
        self._waiters.append((n, reached))
        await reached.wait()


async def pilot(sitl: Sitl, watched: Watched, autopilot: Autopilot, steps_before: int, steps: Steps) -> None:
    """A ground station on SERIAL1: once the agent has flown ``steps_before`` steps, LOITER for 15
    vehicle seconds with the sticks centred (RC override; SITL's throttle is low otherwise, and
    LOITER would land), then GUIDED again."""
    await steps.reached(steps_before)
    gcs = mavutil.mavlink_connection(f"tcp:127.0.0.1:{sitl.pilot_port}", source_system=255, source_component=190)
    try:
        loiter, guided = ARDUCOPTER.custom_mode("LOITER"), ARDUCOPTER.custom_mode("GUIDED")
        sticks = [1500, 1500, 1500, 1500] + [65535] * 4  # centred: LOITER holds position and altitude
        gcs.mav.rc_channels_override_send(1, 1, *sticks)
        gcs.mav.command_long_send(1, 1, m2.MAV_CMD_DO_SET_MODE, 0, 1, loiter, 0, 0, 0, 0, 0)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 15.0 / SPEEDUP:
            await asyncio.sleep(0.05)
            gcs.mav.rc_channels_override_send(1, 1, *sticks)
            while (msg := gcs.recv_match(blocking=False)) is not None:  # keep its buffer drained
                if msg.get_type() in ("COMMAND_ACK", "RC_CHANNELS"):
                    watched.pilot_log.append(f"{time.monotonic() - t0:.2f} {msg}")
        gcs.mav.command_long_send(1, 1, m2.MAV_CMD_DO_SET_MODE, 0, 1, guided, 0, 0, 0, 0, 0)
        for _ in range(20):
            gcs.mav.rc_channels_override_send(1, 1, *sticks)
            await asyncio.sleep(0.05)
            while (msg := gcs.recv_match(blocking=False)) is not None:
                if msg.get_type() in ("COMMAND_ACK", "HEARTBEAT"):
                    watched.pilot_log.append(f"{time.monotonic() - t0:.2f} {msg}")
        gcs.mav.rc_channels_override_send(1, 1, *([0] * 4 + [65535] * 4))  # the sticks let go
        watched.pilot_seconds = (time.monotonic() - t0) * SPEEDUP
    finally:
        gcs.close()


async def cut_the_link(cut: LinkCut, watched: Watched, steps_before: int, steps: Steps) -> None:
    await steps.reached(steps_before)
    cut.cut = True
    await asyncio.sleep(6.0)  # wall seconds: twice the agent's 3 s heartbeat timeout
    cut.cut = False
    watched.dropped_bytes = cut.dropped


def fly(
    sitl: Sitl,
    tmp_path: Path,
    *,
    backend: str,
    route: str,
    start_after_s: float = 0.0,
    pilot_and_cut: bool = False,
    budget_s: float = 90.0,
    extra: dict[str, Any] | None = None,
) -> tuple[MissionResult, Watched, Any, Journal]:
    watched = Watched()

    async def run() -> tuple[MissionResult, Journal, Any]:
        await asyncio.sleep(start_after_s)
        async with contextlib.AsyncExitStack() as stack:
            if route == "tcp":
                connect = f"tcp:127.0.0.1:{sitl.port}"
                if pilot_and_cut:
                    cut = await stack.enter_async_context(LinkCut(sitl.port).serving())
                    connect = f"tcp:127.0.0.1:{cut.port}"
            else:
                port = random.randrange(20000, 30000)
                stack.enter_context(mavproxy_route(sitl.port, port, cwd=tmp_path / "mavproxy"))
                connect = f"udpin:127.0.0.1:{port}"
            data = mission_data(connect, backend, tmp_path, budget_s)
            if extra is not None:  # e.g. an area (and the world under it) instead of the field
                data = {k: v for k, v in data.items() if k not in extra.get("drop", ())}
                data.update({k: v for k, v in extra.items() if k != "drop"})
            mission = parse_mission(data)
            flight = build_flight(mission, on_status=watched.statuses.append)
            autopilot = flight.autopilot
            camera_capture = flight.camera.capture

            async def capture_at_rest():  # the ground speed the autopilot reports as each frame is taken
                watched.capture_speeds.append(ground_speed(autopilot))
                return await camera_capture()

            flight.camera.capture = capture_at_rest  # type: ignore[method-assign]
            journal = Journal.create(tmp_path, name="sitl")
            steps = Steps()

            async def watch() -> None:  # the ground speed while the agent flies the vehicle in GUIDED
                while True:
                    await asyncio.sleep(0.05)
                    if autopilot.mode == "GUIDED":  # type: ignore[attr-defined]
                        watched.guided_speeds.append(ground_speed(autopilot))
                        s = await autopilot.state()
                        if s.in_air:
                            watched.positions_m.append((s.x_m, s.y_m))

            async with asyncio.timeout(600), task_scope() as tg:
                helpers = [tg.create_task(watch())]
                if pilot_and_cut:
                    helpers.append(tg.create_task(pilot(sitl, watched, autopilot, 4, steps)))
                    helpers.append(tg.create_task(cut_the_link(cut, watched, 10, steps)))
                    _record_sends_while_the_pilot_has_it(autopilot, watched)
                try:
                    result = await fly_async(flight, journal=journal, on_step=steps)
                finally:
                    journal.close()
                    for h in helpers:
                        h.cancel()
            return result, journal, mission

    result, journal, mission = asyncio.run(run())
    return result, watched, mission, journal


def _record_sends_while_the_pilot_has_it(autopilot: Autopilot, watched: Watched) -> None:
    """Note every command the agent puts on the link while the vehicle is in LOITER."""
    assert isinstance(autopilot, MavlinkAutopilot)
    connect = autopilot.connect

    async def connect_and_watch() -> None:
        await connect()
        link = autopilot.link
        assert link is not None
        send = link.send

        def send_noting(msg: Any) -> None:
            if autopilot.mode == "LOITER" and msg.get_type() != "HEARTBEAT":
                watched.sent_while_pilot.append(msg.get_type())
            send(msg)

        link.send = send_noting  # type: ignore[method-assign]

    autopilot.connect = connect_and_watch  # type: ignore[method-assign]


def check_the_flight(result: MissionResult, watched: Watched, mission: Any, journal: Journal) -> None:
    events = [(round(e.time_s, 1), e.kind, e.message) for e in result.events]
    print("\n".join(map(str, events + [(s.step, s.time_s, s.budget_used_s, s.travel_s) for s in result.steps])))
    print("\n".join(watched.statuses))
    print("\n".join(watched.pilot_log))
    assert result.stop_reason in ("budget", "return reserve", "map complete"), (result.stop_reason, events)
    contents = read_journal(journal.path)
    frames = [r for r in contents.steps if "observations" in r]
    samples = sum(len(r["observations"]["weed_fraction"]) for r in frames)
    assert len(frames) >= 8, (result.stop_reason, result.budget_used_s, events, watched.statuses[-15:])
    assert samples == result.state.gp.n == len(frames) * mission.cells_per_side**2
    assert "landed and disarmed" in watched.statuses and any(s.startswith("found ArduPilot") for s in watched.statuses)
    assert (result.steps[-1].weed_coverage_pct or 0.0) > 0.0
    # The reserve is ArduCopter's own RTL, read from its parameters: the budget holds to touchdown.
    assert result.budget_used_s <= mission.budget_s + 2.0, result.budget_used_s
    # ArduCopter resets the speed to WPNAV_SPEED (10 m/s) at the first target: it is set again.
    assert len(watched.guided_speeds) > 100 and max(watched.guided_speeds) <= 2.2, max(watched.guided_speeds)
    # Each leg ends when the vehicle is there and has slowed below 0.3 m/s: frames at rest.
    assert len(watched.capture_speeds) == len(frames) and max(watched.capture_speeds) <= 0.3, max(
        watched.capture_speeds
    )
    # The real autopilot's telemetry is believed as it comes: no position or clock reading dropped,
    # no mode change taken for a flap.
    t = result.telemetry
    assert t["implausible_dropped"] == 0 and t.get("mode_flaps_debounced", 0) == 0, f"{t}"  # shown whole
    # Its dead-agent failsafes are read and reported: every parameter answered (4.7 names or older).
    (report,) = [s for s in watched.statuses if s.startswith("failsafes for a dead agent: GCS heartbeat loss")]
    assert "=?" not in report, report


def test_pymavlink_over_tcp_with_a_pilot_and_a_link_cut(sitl: Sitl, tmp_path: Path) -> None:
    result, watched, mission, journal = fly(
        sitl, tmp_path, backend="pymavlink", route="tcp", pilot_and_cut=True, budget_s=120.0
    )
    check_the_flight(result, watched, mission, journal)
    kinds = [e.kind for e in result.events]
    assert "pilot override" in kinds and "control back" in kinds, kinds
    assert watched.pilot_seconds >= 15.0 and watched.sent_while_pilot == []  # not one command while the pilot had it
    assert "link lost" in kinds and "link back" in kinds and watched.dropped_bytes > 0, kinds


@needs_mavproxy
def test_pymavlink_through_mavproxy_over_udp(sitl: Sitl, tmp_path: Path) -> None:
    result, watched, mission, journal = fly(sitl, tmp_path, backend="pymavlink", route="mavproxy", budget_s=90.0)
    check_the_flight(result, watched, mission, journal)


def test_mavsdk_over_tcp_started_1_s_into_the_boot(booting_sitl: Sitl, tmp_path: Path) -> None:
    """1 s into the boot (5 s of vehicle time at x5; the pre-arm checks pass at about 22 s) MAVSDK
    connects; the agent sets GUIDED, is refused arming while the EKF has no position, arms when
    ArduCopter allows it, and flies."""
    result, watched, mission, journal = fly(
        booting_sitl, tmp_path, backend="mavsdk", route="tcp", start_after_s=1.0, budget_s=90.0
    )
    check_the_flight(result, watched, mission, journal)
    assert any(s.startswith("arming refused") for s in watched.statuses), watched.statuses


@needs_mavproxy
def test_mavsdk_through_mavproxy_over_udp(sitl: Sitl, tmp_path: Path) -> None:
    result, watched, mission, journal = fly(sitl, tmp_path, backend="mavsdk", route="mavproxy", budget_s=90.0)
    check_the_flight(result, watched, mission, journal)


@pytest.mark.parametrize(
    ("sig", "params"),
    # FS_GCS_TIMEOUT in vehicle seconds: the agent's 1 Hz (wall clock) heartbeat is 5 s apart at x5
    [(signal.SIGKILL, "FS_GCS_ENABLE 1\nMAV_GCS_SYSID 1\nFS_GCS_TIMEOUT 15\n"), (signal.SIGTERM, "")],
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
    mission = tmp_path / "mission.yaml"
    data = {
        "name": "sitl-kill",
        "seed": 3,
        "budget_s": 300.0,
        "field": {"synthetic": {"seed": 3, "size_m": [30.0, 30.0], "n_patches": 30, "patch_radius_m": 1.5}},
        "gp": {"grid_cells": 64},
    }
    mission.write_text(yaml.safe_dump(data))
    home: tuple[float, float] | None = None
    last: tuple[float, float, float] | None = None
    modes: list[int] = []
    killed = landed = False
    with arducopter_sitl(
        speedup=SPEEDUP, cwd=tmp_path / "sitl", parameters=params, settle_speedup=SETTLE_SPEEDUP
    ) as sitl:
        agent = subprocess.Popen(  # its TCP link retries until SITL's SERIAL0 is open
            [sys.executable, "-m", "agent.cli", "run", str(mission), "--connect", f"tcp:127.0.0.1:{sitl.port}",
             "--output-dir", str(tmp_path / "runs"), "--quiet"],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            env={**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "300"},
        )  # fmt: skip
        gcs = None
        try:
            deadline = time.monotonic() + 400.0
            while gcs is None:  # SERIAL1 opens once the agent has connected to SERIAL0
                try:
                    gcs = mavutil.mavlink_connection(
                        f"tcp:127.0.0.1:{sitl.pilot_port}", source_system=254, source_component=190
                    )
                except ConnectionRefusedError:
                    assert time.monotonic() < deadline and agent.poll() is None, "SITL's SERIAL1 never opened"
                    time.sleep(1.0)
            asked = 0.0
            while time.monotonic() < deadline and not landed:
                if time.monotonic() - asked > 2.0:  # the stream, and our own heartbeat, on this port
                    gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                    interval = mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
                    gcs.mav.command_long_send(1, 1, interval, 0, 33, 200_000, 0, 0, 0, 0, 0)  # GLOBAL_POSITION_INT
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
                elif armed and last is not None and last[2] > 6.0:
                    logs = list((tmp_path / "runs").glob("*/log.jsonl"))
                    steps = sum(1 for r in read_journal(logs[0]).records if r.get("kind") == "step") if logs else 0
                    if steps >= 5:
                        agent.send_signal(sig)
                        killed = True
            _, err_bytes = agent.communicate(timeout=120.0)  # after SIGTERM: the summary and plots first
            rc, err = agent.returncode, err_bytes.decode()
        finally:
            if agent.poll() is None:
                agent.kill()
                agent.wait()
            if gcs is not None:
                gcs.close()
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


@pytest.mark.parametrize("backend", ["pymavlink", "mavsdk"])
def test_a_40_m_leg_is_flown_at_2_m_s(sitl: Sitl, backend: Literal["pymavlink", "mavsdk"]) -> None:
    """The leg where ArduCopter's reset to WPNAV_SPEED shows most (7.7 m/s without the agent
    setting the speed again): the peak ground speed in GUIDED stays at or below 2.2 m/s."""
    from agent.autopilot.connect_string import open_autopilot
    from agent.autopilot.mavlink import MavlinkOptions
    from agent.geo import AtHome

    async def run() -> tuple[list[float], float]:
        autopilot = open_autopilot(
            f"tcp:127.0.0.1:{sitl.port}", placement=AtHome((0.0, 0.0)), backend=backend, options=MavlinkOptions()
        )
        speeds: list[float] = []

        async def watch() -> None:
            while True:
                await asyncio.sleep(0.05)
                if autopilot.mode == "GUIDED":  # type: ignore[attr-defined]
                    speeds.append(ground_speed(autopilot))

        try:
            async with asyncio.timeout(300), task_scope() as tg:
                await autopilot.connect()
                await autopilot.takeoff(7.0)
                watcher = tg.create_task(watch())
                t0 = await autopilot.time_s()
                await autopilot.goto(40.0, 0.0, 7.0, limit_s=LEG_S)
                leg_s = await autopilot.time_s() - t0
                watcher.cancel()
                # left in the air: the fixture stops SITL (every mission flight lands its vehicle)
        finally:
            await autopilot.close()
        return speeds, leg_s

    speeds, leg_s = asyncio.run(run())
    assert len(speeds) > 50 and max(speeds) <= 2.2, max(speeds)
    assert leg_s == pytest.approx(21.5, abs=1.5)  # 40 m at 2 m/s and the S-curve's ramps


@pytest.mark.parametrize("backend", ["pymavlink", "mavsdk"])
def test_the_field_fence_is_uploaded_read_back_equal_and_enabled(
    tmp_path: Path, backend: Literal["pymavlink", "mavsdk"]
) -> None:
    """The agent's fence (the field grown by its margin, one no-fly zone) as ArduCopter's own: no
    flight, just connect, upload, read back, and the fence parameters. SITL's defaults leave
    FENCE_ENABLE 0 (FENCE_TYPE 7, FENCE_ACTION 1): it is set at boot, as an operator would."""
    from agent.autopilot.connect_string import open_autopilot
    from agent.autopilot.fence_mission import download_fence, fence_items, keep_out_m
    from agent.autopilot.mavlink import MavlinkOptions
    from agent.geo import AtHome, Geofence

    fence = Geofence.rectangle(30.0, 30.0, margin_m=5.0, exclusions_xy_m=(((20.0, 20.0), (26.0, 20.0), (23.0, 26.0)),))
    statuses: list[str] = []

    async def run(port: int) -> tuple[Any, list[Any], list[Any]]:
        autopilot = open_autopilot(
            f"tcp:127.0.0.1:{port}",
            placement=AtHome((5.0, 5.0)),
            backend=backend,
            options=MavlinkOptions(),
            on_status=statuses.append,
        )
        try:
            async with asyncio.timeout(120):
                await autopilot.connect()
                finding = await autopilot.upload_fence(fence)
                # SITL's FENCE_MARGIN (2 m): its fence lies that far (and a little) beyond the agent's
                assert autopilot.geo is not None  # resolved at connect
                sent = fence_items(fence, autopilot.geo, keep_out_m=keep_out_m(2.0))
                read: list[Any] = []
                if isinstance(autopilot, MavlinkAutopilot):  # once more, apart from the finding
                    assert autopilot.link is not None and autopilot.target is not None
                    read = await download_fence(autopilot.link, autopilot.target)
        finally:
            await autopilot.close()
        return finding, sent, read

    params = "FENCE_ENABLE 1\nFENCE_TYPE 7\nFENCE_ACTION 1\n"
    with arducopter_sitl(speedup=SPEEDUP, cwd=tmp_path / "sitl", parameters=params) as running:
        finding, sent, read = asyncio.run(run(running.port))
    print("\n".join(statuses))
    assert len(sent) == 4 + 3
    assert finding.ok, finding
    assert finding.detail == (
        "uploaded 7 items: inclusion of 4 vertices, 1 exclusion, read back equal; "
        "enabled: FENCE_ENABLE=1, FENCE_TYPE=7, FENCE_ACTION=1"
    ), finding
    if backend == "pymavlink":
        assert read == sent


def test_an_area_with_a_no_fly_zone_is_flown_around_it_with_the_fence_on_the_autopilot(tmp_path: Path) -> None:
    """The field and its pond as WGS84 vertices beside SITL's home, the world under it, the
    lawnmower flying it: the fence uploaded to ArduCopter and read back equal, FENCE_ENABLE
    reported, every frame and leg (its corners journaled) out of the pond, and so is every
    position ArduCopter reported."""
    import shapely
    from area_fields import latlon_area

    extra = {
        "drop": ("field",),
        # a long pond across the field near the take-off: the lawnmower's cells either side of it are joined around it
        # a margin beyond ArduCopter's FENCE_MARGIN (2 m): its fence's avoidance never stops the
        # vehicle short of the agent's corners around the pond
        "area": latlon_area(pond_m=[[10.0, 4.5], [45.0, 4.5], [45.0, 5.5], [10.0, 5.5]], pond_margin_m=3.0),
        "world": {"synthetic": {"seed": 3, "n_patches": 20, "patch_radius_m": 1.5}},
        "failsafe": {"upload_fence": True, "require_autopilot_failsafes": False},
        "planner": {"kind": "lawnmower"},
    }
    params = "FENCE_ENABLE 1\nFENCE_TYPE 7\nFENCE_ACTION 1\n"
    with arducopter_sitl(
        speedup=SPEEDUP, cwd=tmp_path / "sitl", parameters=params, settle_speedup=SETTLE_SPEEDUP
    ) as running:
        result, watched, mission, journal = fly(
            running, tmp_path, backend="pymavlink", route="tcp", budget_s=120.0, extra=extra
        )
    check_the_flight(result, watched, mission, journal)
    contents = read_journal(journal.path)
    (fence,) = [e for e in contents.records if e.get("kind") == "event" and e.get("event") == "autopilot fence"]
    assert fence["fence_ok"] is True and "read back equal" in fence["message"] and "FENCE_ENABLE=1" in fence["message"]
    area = build_world(mission).area
    assert area.geometry is not None
    pond = area.geometry.exclusions_m[0]
    frames = [(r["x_m"], r["y_m"]) for r in contents.steps if "observations" in r]
    assert not any(pond.covers(shapely.Point(p)) for p in frames)
    path = [tuple(p) for r in contents.steps for p in [*r.get("via_m", []), [r["x_m"], r["y_m"]]]]
    for a, b in zip(path, path[1:]):
        if a != b:  # arrival within the autopilot's tolerance: 10 cm inside the pond's margin is still out of it
            assert not shapely.LineString([a, b]).intersects(pond.buffer(-0.1)), f"{a} -> {b} crosses the pond"
    # where ArduCopter actually flew, its telemetry sampled at 20 Hz: out of the pond's margin (to the
    # leg's arrival tolerance) and inside the fence
    fence = area.geometry.outline_m.buffer(mission.failsafe.geofence_margin_m)
    assert len(watched.positions_m) > 200
    inside = [p for p in watched.positions_m if pond.buffer(-0.3).covers(shapely.Point(p))]
    assert not inside, inside[:5]
    assert all(fence.covers(shapely.Point(p)) for p in watched.positions_m)
    around = sum(1 for r in contents.steps if r.get("via_m"))
    print(f"{len(frames)} frames, {around} legs around the pond, {len(watched.positions_m)} positions sampled")
    assert around >= 1
