"""The checks before take-off that need more than the schema: here, the memory estimate of a
flight (a new run's or a continued one's) and the cap ``gp.max_memory_mb``."""

from __future__ import annotations

import pytest

from agent.compute.map_memory import map_limits
from agent.config import ConfigError, MissionConfig, parse_mission
from agent.mapping.memory import exact_refit_bytes
from agent.memory_estimate import CAP_HEADROOM, EarlierFlights, map_budget_bytes, memory_floor_bytes
from agent.preflight import flight_figures
from sim.world import World, build_world

MISSION = {
    "name": "preflight",
    "budget_s": 600.0,
    "field": {"synthetic": {"seed": 2, "size_m": [60.0, 60.0], "n_patches": 3}},
    "gp": {"grid_cells": 64},
}


def figures(mission: MissionConfig, world: World, earlier: EarlierFlights | None = None):
    shape, gsd = world.field.labels.shape, world.field.gsd_m
    return flight_figures(mission, world.area, shape, gsd, earlier=earlier or EarlierFlights())


def test_a_continued_flight_counts_the_observations_already_journaled() -> None:
    """The map a ``--continue`` loads holds the earlier flights' observations and this
    battery's come on top: the estimate of a flight after 1,000 observations (exact below
    ``sparse_above``) is larger than the first flight's, and past ``sparse_above`` it is the
    sparse map's, whatever the earlier flights held."""
    mission = parse_mission({**MISSION, "gp": {"grid_cells": 64, "sparse_above": 3000}})
    world = build_world(mission)
    first = figures(mission, world)
    later = figures(mission, world, EarlierFlights(observations=1000, frames=250, lengthscale=0.06))
    assert first.map_peak is not None and later.map_peak is not None
    assert later.map_peak.n == first.map_peak.n + 1000
    assert later.memory_bytes > first.memory_bytes
    many = figures(mission, world, EarlierFlights(observations=20_000, frames=5000, lengthscale=0.06))
    assert many.map_peak is not None and many.map_peak.phase == "sparse refit" and many.map_peak.inducing > 0


def test_a_cap_below_the_estimate_sets_the_maps_limits_and_keeps_to_it() -> None:
    mission = parse_mission(MISSION)
    world = build_world(mission)
    free = figures(mission, world)
    floor = memory_floor_bytes(mission, world.area, world.field.labels.shape, world.field.gsd_m)
    assert free.map_peak is not None and free.memory_bytes == floor + free.map_peak.bytes
    cap_mb = (floor + free.map_peak.bytes // 2) / 1e6
    capped_mission = parse_mission({**MISSION, "gp": {"grid_cells": 64, "max_memory_mb": cap_mb}})
    capped = figures(capped_mission, world)
    assert capped.memory_bytes <= cap_mb * 1e6 and capped.max_memory_bytes == int(cap_mb * 1e6)
    budget = map_budget_bytes(capped_mission, world.area, world.field.labels.shape, world.field.gsd_m)
    assert budget == int(int(cap_mb * 1e6) * (1 - CAP_HEADROOM)) - floor
    assert map_limits(budget, cells=world.area.grid.size, grid_bytes=4).max_exact_n < 1500


def test_a_cap_that_cannot_hold_the_map_even_sparse_is_refused() -> None:
    mission = parse_mission(MISSION)
    world = build_world(mission)
    floor = memory_floor_bytes(mission, world.area, world.field.labels.shape, world.field.gsd_m)
    cap_mb = (floor + exact_refit_bytes(20, world.area.grid.size, 4)) / 1e6
    tight = parse_mission({**MISSION, "gp": {"grid_cells": 64, "max_memory_mb": cap_mb}})
    with pytest.raises(ConfigError, match=r"gp\.max_memory_mb: .* MB cannot hold this mission.*coarsest lattice"):
        figures(tight, world)
