"""Missions flown against the MAVLink simulator, for the mission and failsafe tests, with a hook
to act on the simulator while the mission flies: in memory on a virtual clock
(``fly_in_memory`` under ``run_virtual``), or over real loopback UDP with the CLI's own
composition (``agent.app.build_flight`` of a mission that names the simulator's endpoint) and
the vehicle clock 20x the wall clock (``fly_over_mavlink``), for the socket layer and the MAVSDK
backend. Both fly through ``flights.fly_async``."""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flights import fly_async

from agent.app import Flight, build_flight
from agent.app.autopilot import mission_options, placement
from agent.autopilot.mavlink import MavlinkAutopilot, MavlinkOptions
from agent.camera.frame import Camera
from agent.config import MissionConfig, parse_mission
from agent.failsafe import MissionEvent
from agent.journal import Journal, read_log
from agent.metrics import StepMetrics
from agent.mission.driver import MissionResult
from sim.mavlink_vehicle import INSTANT_BOOT, MavlinkVehicleServer
from sim.world import TelemetryCamera, World, build_world

SPEEDUP = 20.0
# Short waits for a simulator that is ready at once; tight arrival so that frames are taken
# where the in-process vehicle would take them.
FAST = MavlinkOptions(
    arm_retry_s=0.1,
    connect_timeout_s=5.0,
    ready_timeout_s=10.0,
    flight_timeout_s=60.0,
    arrival_tolerance_m=0.05,
    alt_tolerance_m=0.001,
    telemetry_hz=20.0,
)
SMALL: dict[str, Any] = {
    "name": "mavlink",
    "seed": 3,
    "budget_s": 120.0,
    "field": {"synthetic": {"seed": 3, "size_m": [30.0, 30.0], "n_patches": 30, "patch_radius_m": 1.5}},
    "gp": {"grid_cells": 64},
}
SETPOINT = "SET_POSITION_TARGET_GLOBAL_INT"


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def setpoints(server: MavlinkVehicleServer) -> int:
    """Position targets the simulator has received (accepted or not)."""
    return sum(1 for t, _ in server.sim.commands_seen if t == SETPOINT)


@dataclass
class Flown:
    mission: MissionConfig
    world: World
    server: MavlinkVehicleServer
    flight: Flight
    result: MissionResult
    records: list[dict[str, Any]]
    statuses: list[str]
    events: list[MissionEvent] = field(default_factory=list)

    @property
    def observations(self) -> int:
        """Samples written to the journal."""
        return sum(len(r["observations"]["weed_fraction"]) for r in self.records if "observations" in r)

    @property
    def frames_captured(self) -> int:
        """Frames the flight's simulated camera (posed by the telemetry) returned."""
        camera = self.flight.camera
        assert isinstance(camera, TelemetryCamera), "flown with another camera"
        return camera.frames_captured

    def journal_events(self, kind: str) -> list[dict[str, Any]]:
        return [r for r in self.records if r["kind"] == "event" and r["event"] == kind]


Hook = Callable[[MavlinkVehicleServer, Flight, list[StepMetrics], list[MissionEvent]], Coroutine[Any, Any, None]]


async def fly_over_mavlink(
    data: dict[str, Any],
    tmp_path: Path,
    *,
    backend: str = "pymavlink",
    options: MavlinkOptions = FAST,
    during: Hook | None = None,
    setup: Callable[[MavlinkVehicleServer, Flight], None] | None = None,
    extra_listen: tuple[str, ...] = (),
    during_settle_s: float = 0.0,
    camera: Callable[[Flight], Camera] | None = None,
    **sim: Any,
) -> Flown:
    """Fly ``data`` (a mission mapping) over loopback UDP, the vehicle clock ``SPEEDUP`` times
    the wall clock; ``setup`` sees the simulator and the flight before the mission starts,
    ``during`` runs beside it and, once the mission has ended, is given ``during_settle_s`` to
    return by itself (a peer still taking in the last messages) before it is cancelled;
    ``camera`` (None: the flight's telemetry-posed simulated camera) builds the mission's camera."""
    port = free_udp_port()
    mission = parse_mission(
        {
            **data,
            "autopilot": {**data.get("autopilot", {}), "connect": f"udpin:127.0.0.1:{port}", "backend": backend},
            "output_dir": str(tmp_path),
        }
    )
    world = build_world(mission)
    statuses: list[str] = []
    async with MavlinkVehicleServer(
        [f"udpout:127.0.0.1:{port}", *extra_listen], speedup=SPEEDUP, **_sim_settings(mission, sim)
    ) as server:
        flight = build_flight(mission, world=world, options=options, on_status=statuses.append)
        return await _fly(flight, server, statuses, tmp_path, during, setup, during_settle_s, camera)


async def fly_in_memory(
    data: dict[str, Any],
    tmp_path: Path,
    *,
    options: MavlinkOptions = FAST,
    during: Hook | None = None,
    setup: Callable[[MavlinkVehicleServer, Flight], None] | None = None,
    **sim: Any,
) -> Flown:
    """``fly_over_mavlink`` with no sockets: the pymavlink backend and the simulator on one
    in-memory link, the vehicle clock the event loop's. Run it with ``run_virtual`` and the
    mission flies on a virtual clock: every wait and timeout is exact and costs no wall time."""
    section = {**data.get("autopilot", {}), "connect": "udpin:0.0.0.0:14550"}
    mission = parse_mission({**data, "autopilot": section, "output_dir": str(tmp_path)})
    world = build_world(mission)
    statuses: list[str] = []
    a = mission.autopilot
    server, link = MavlinkVehicleServer.in_memory(
        agent_system_id=a.system_id, agent_component_id=a.component_id, **_sim_settings(mission, sim)
    )
    opts = mission_options(mission, world.area, options)
    autopilot = MavlinkAutopilot(
        link=link, placement=placement(mission, world.area), options=opts, on_status=statuses.append
    )
    async with server:
        return await _fly(
            build_flight(mission, world=world, autopilot=autopilot), server, statuses, tmp_path, during, setup, 0.0
        )


def _sim_settings(mission: MissionConfig, sim: dict[str, Any]) -> dict[str, Any]:
    return {**INSTANT_BOOT, "rtl_alt_m": mission.vehicle.alt_m, **sim}


async def _fly(
    flight: Flight,
    server: MavlinkVehicleServer,
    statuses: list[str],
    tmp_path: Path,
    during: Hook | None,
    setup: Callable[[MavlinkVehicleServer, Flight], None] | None,
    during_settle_s: float,
    camera: Callable[[Flight], Camera] | None = None,
) -> Flown:
    steps: list[StepMetrics] = []
    events: list[MissionEvent] = []
    mission, world = flight.mission, flight.world
    assert world is not None
    if setup is not None:
        setup(server, flight)
    if camera is not None:
        flight.camera = camera(flight)
    journal = Journal.create(tmp_path, name=mission.name)
    mission_run = fly_async(flight, journal=journal, on_step=steps.append, on_event=events.append)
    try:
        try:
            async with asyncio.TaskGroup() as tg:
                flying = tg.create_task(mission_run)
                hook = tg.create_task(during(server, flight, steps, events)) if during is not None else None
                await asyncio.wait([flying])
                if hook is not None and not hook.done():
                    if during_settle_s > 0:
                        await asyncio.wait([hook], timeout=during_settle_s)
                    hook.cancel()
        except ExceptionGroup as group:  # the mission's own error (or an assertion made while flying), as raised
            if len(group.exceptions) == 1:
                raise group.exceptions[0] from None
            raise
        result = flying.result()
    finally:
        journal.close()
    records = read_log(journal.path / "log.jsonl")
    return Flown(mission, world, server, flight, result, records, statuses, events)


async def wait_until(condition: Callable[[], bool], *, timeout_s: float = 120.0) -> None:
    async with asyncio.timeout(timeout_s):
        while not condition():
            await asyncio.sleep(0.01)
