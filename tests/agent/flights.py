"""Missions flown for the tests through the composition root (``agent.app.build_flight``): the
one place a test flies a mission. ``fly`` builds (or takes) a flight and flies it to its end on
its own event loop; ``fly_async`` flies one inside a test's loop (beside a simulator, a hook)."""

from __future__ import annotations

import asyncio
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agent.app import Flight, build_flight
from agent.config import MissionConfig, parse_mission
from agent.journal import Journal
from agent.mission.driver import MissionResult
from sim.vehicle import KinematicVehicle
from sim.world import World


@dataclass
class Flown:
    """A flight, its result and its journal (None: flown without one; closed)."""

    flight: Flight
    result: MissionResult
    journal: Journal | None

    @property
    def mission(self) -> MissionConfig:
        return self.flight.mission

    @property
    def world(self) -> World:
        assert self.flight.world is not None, "flown over an area with no world"
        return self.flight.world

    @property
    def vehicle(self) -> KinematicVehicle:
        assert self.flight.vehicle is not None, "flown over MAVLink, not the in-process vehicle"
        return self.flight.vehicle


def flight(mission: MissionConfig | Mapping[str, Any], **build: Any) -> Flight:
    """``build_flight`` of ``mission`` (a mapping is parsed first), ``build`` its keywords."""
    m = mission if isinstance(mission, MissionConfig) else parse_mission(dict(mission))
    return build_flight(m, **build)


async def fly_async(flight: Flight, **fly: Any) -> MissionResult:
    """``flight`` flown on the running loop; ``fly`` are ``Flight.fly``'s keywords."""
    return await flight.fly(**fly)


def fly(mission: MissionConfig | Mapping[str, Any] | Flight, *, journal_dir: Path | None = None, **fly: Any) -> Flown:
    """``mission`` (or a flight built already) flown to its end on its own event loop, journaled
    in a new run directory under ``journal_dir`` (None: unjournaled, unless ``fly`` gives a
    ``journal``, which the caller closes)."""
    f = mission if isinstance(mission, Flight) else flight(mission)
    journal = Journal.create(journal_dir, name=f.mission.name) if journal_dir is not None else fly.pop("journal", None)
    try:
        result = asyncio.run(fly_async(f, journal=journal, **fly))
    finally:
        if journal is not None and journal_dir is not None:
            journal.close()
    return Flown(f, result, journal)
