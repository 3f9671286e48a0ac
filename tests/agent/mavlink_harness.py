"""Missions flown over real loopback UDP against the MAVLink simulator, for the mission and
failsafe tests: the CLI's own composition (``mission_autopilot`` + ``autopilot_flight``), the
vehicle clock 20x the wall clock, and a hook to act on the simulator while the mission flies."""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agent.autopilot.mavlink import MavlinkOptions
from agent.cli import mission_autopilot
from agent.config import MissionConfig, parse_mission
from agent.failsafe import MissionEvent
from agent.journal import Journal, read_log
from agent.metrics import StepMetrics
from agent.mission.driver import MissionResult, fly_mission
from sim.mavlink_vehicle import MavlinkVehicleServer
from sim.world import AutopilotFlight, World, autopilot_flight, build_world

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
    flight: AutopilotFlight
    result: MissionResult
    records: list[dict[str, Any]]
    statuses: list[str]
    events: list[MissionEvent] = field(default_factory=list)

    @property
    def observations(self) -> int:
        """Samples written to the journal."""
        return sum(len(r["observations"]["weed_fraction"]) for r in self.records if "observations" in r)

    def journal_events(self, kind: str) -> list[dict[str, Any]]:
        return [r for r in self.records if r["kind"] == "event" and r["event"] == kind]


Hook = Callable[
    [MavlinkVehicleServer, AutopilotFlight, list[StepMetrics], list[MissionEvent]], Coroutine[Any, Any, None]
]


async def fly_over_mavlink(
    data: dict[str, Any],
    tmp_path: Path,
    *,
    backend: str = "pymavlink",
    options: MavlinkOptions = FAST,
    during: Hook | None = None,
    setup: Callable[[MavlinkVehicleServer, AutopilotFlight], None] | None = None,
    extra_listen: tuple[str, ...] = (),
    during_settle_s: float = 0.0,
    **sim: Any,
) -> Flown:
    """Fly ``data`` (a mission mapping) over MAVLink; ``setup`` sees the simulator and the flight
    before the mission starts, ``during`` runs beside it and, once the mission has ended, is given
    ``during_settle_s`` to return by itself (a peer still taking in the last messages) before it
    is cancelled."""
    port = free_udp_port()
    mission = parse_mission(
        {**data, "autopilot": {"connect": f"udpin:127.0.0.1:{port}", "backend": backend}, "output_dir": str(tmp_path)}
    )
    world = build_world(mission)
    sim.setdefault("prearm_s", 0.0)
    sim.setdefault("gps_lock_s", 0.0)
    sim.setdefault("rtl_alt_m", mission.vehicle.alt_m)
    statuses: list[str] = []
    steps: list[StepMetrics] = []
    events: list[MissionEvent] = []
    async with MavlinkVehicleServer([f"udpout:127.0.0.1:{port}", *extra_listen], speedup=SPEEDUP, **sim) as server:
        autopilot = mission_autopilot(mission, world.area, options=options, on_status=statuses.append)
        flight = autopilot_flight(mission, world, autopilot)
        if setup is not None:
            setup(server, flight)
        journal = Journal.create(tmp_path, name=mission.name)
        try:
            flying = asyncio.create_task(
                fly_mission(
                    mission,
                    autopilot=flight.autopilot,
                    camera=flight.camera,
                    area=world.area,
                    truth=world.truth,
                    journal=journal,
                    on_step=steps.append,
                    on_event=events.append,
                )
            )
            hook = asyncio.create_task(during(server, flight, steps, events)) if during is not None else None
            try:
                result = await flying
                if hook is not None and during_settle_s > 0:
                    async with asyncio.timeout(during_settle_s):
                        await asyncio.wait([hook])
                if hook is not None and hook.done() and not hook.cancelled() and hook.exception() is not None:
                    raise hook.exception()  # type: ignore[misc]  # an assertion made while flying
            finally:
                if hook is not None:
                    hook.cancel()
                    await asyncio.gather(hook, return_exceptions=True)
        finally:
            journal.close()
        records = read_log(journal.path / "log.jsonl")
    return Flown(mission, world, server, flight, result, records, statuses, events)


async def wait_until(condition: Callable[[], bool], *, timeout_s: float = 30.0) -> None:
    async with asyncio.timeout(timeout_s):
        while not condition():
            await asyncio.sleep(0.01)
