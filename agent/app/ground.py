"""What a mission flies over: its area, and in simulation the world under it with its truth.

The simulator's world (``sim.world``) reaches the rest of ``agent`` only through here: the
``run`` and ``validate`` commands' checks before take-off, and the lab's field pictures and
start points.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from agent.area import MissionArea
from agent.config import MissionConfig
from agent.memory_estimate import EarlierFlights
from agent.preflight import (
    FlightFigures,
    check_image_field,
    check_output_dir,
    check_representations,
    check_signing_key,
    flight_figures,
)
from sim.world import World, build_world, field_preview, load_field, mission_ground

__all__ = [
    "Ground",
    "World",
    "build_world",
    "field_preview",
    "load_field",
    "mission_ground",
    "preflight",
]


@dataclass(frozen=True)
class Ground:
    """The mission's ``area``, the ``world`` under it (None: a real flight's area, no truth) and
    the ``figures`` the checks before take-off found."""

    area: MissionArea
    world: World | None
    figures: FlightFigures


def preflight(
    mission: MissionConfig,
    *,
    output_dir: Path,
    create: bool,
    warn: Callable[[str], None] = lambda _: None,
    earlier: EarlierFlights | None = None,
) -> Ground:
    """Every check ``run`` makes before take-off (``agent.preflight``): the area and the world
    under it (none for a real flight over an ``area:``), the signing key, every representation
    block, the fence, the memory (with the map of the ``earlier`` flights a ``--continue``
    loads) and the output directory (``create``: made and written to, else only looked at).
    ``ConfigError`` names what is wrong; ``warn`` hears what is only said."""
    check_signing_key(mission)
    check_representations(mission)
    check_image_field(mission)
    if mission.area is None:
        field = load_field(mission)
        for warning in field.warnings:  # before the checks that a wrong mask can fail
            warn(f"field: {warning}")
        area, world = mission_ground(mission, field)
    else:
        area, world = mission_ground(mission)
        geometry = area.geometry
        for warning in (geometry.warnings if geometry is not None else ()) + (
            world.field.warnings if world is not None else ()
        ):
            warn(warning)
    earlier = earlier if earlier is not None else EarlierFlights()
    if world is None:
        figures = flight_figures(mission, area, None, None, earlier=earlier)
    else:
        figures = flight_figures(mission, area, world.field.labels.shape, world.field.gsd_m, earlier=earlier)
    for warning in figures.warnings:
        warn(f"failsafe: {warning}")
    check_output_dir(output_dir, figures.run_dir_bytes, create=create)
    return Ground(area, world, figures)
