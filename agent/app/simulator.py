"""The simulator's own commands, through the composition root: ``sim`` (the kinematic vehicle
behind a MAVLink endpoint, where the agent or a ground station connects) and the paper's
offline evaluation (``represent``, ``recommend``)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agent.config import load_mission
from agent.geo import GeoFrame
from sim.evaluation_cli import register as register_evaluation

if TYPE_CHECKING:
    from sim.mavlink_vehicle import serve

__all__ = ["SITL_HOME", "register", "serve", "simulator_home"]

SITL_HOME = (-35.363262, 149.165237, 584.0)  # ArduPilot SITL's CMAC


def simulator_home(
    home: tuple[float, float, float] | None, field: str | None
) -> tuple[tuple[float, float, float], str]:
    """Where the simulated vehicle boots, ``(lat_deg, lon_deg, alt_m)``, and why there: the
    take-off point of ``field``'s boundary or its start point on Earth (a mission placed by
    origin), else ``home``, else ArduPilot SITL's default home."""
    from sim.world import mission_ground

    lat, lon, alt = home if home else SITL_HOME
    where = "--home" if home else "ArduPilot SITL's default home"
    if field:
        mission = load_mission(Path(field))
        area, _ = mission_ground(mission)
        if area.geo is not None:  # boot at the take-off point of the mission's boundary
            lat, lon = (float(v) for v in area.geo.field_to_wgs84(*area.start_m))
            alt, where = area.geo.alt_m, f"the take-off point of {field}"
        elif mission.autopilot.placement == "origin":  # boot at the mission's start point on Earth
            o = mission.autopilot.origin
            assert o is not None
            geo = GeoFrame(o.lat_deg, o.lon_deg, o.alt_m, mission.autopilot.heading_deg)
            lat, lon = (float(v) for v in geo.field_to_wgs84(*area.start_m))
            alt, where = o.alt_m, f"the start point of {field}"
    return (lat, lon, alt), where


def __getattr__(name: str) -> Any:
    """``serve`` on first use: building the command line's parser imports no simulator."""
    if name == "serve":
        from sim.mavlink_vehicle import serve

        return serve
    raise AttributeError(f"module 'agent.app.simulator' has no attribute {name!r}")


def register(sub: argparse._SubParsersAction) -> None:
    """The offline evaluation's commands on the ``weedmap-agent`` parser."""
    register_evaluation(sub)
