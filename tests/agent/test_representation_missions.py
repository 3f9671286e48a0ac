"""A short mission with each representation, end to end on the built-in simulator."""

import flights
import pytest

from agent.config import ConfigError, parse_mission
from agent.mapping.representations.registry import NAMES

SHORT = {
    "seed": 5,
    "budget_s": 60.0,
    "field": {"synthetic": {"seed": 5, "size_m": [24.0, 24.0], "n_patches": 4, "patch_radius_m": 2.0}},
    "gp": {"grid_cells": 32},
    "representation": {"fallback_samples": 3},
}


@pytest.mark.parametrize("kind", NAMES)
def test_mission_with_each_representation(kind):
    mission = parse_mission({**SHORT, "representation": {**SHORT["representation"], "kind": kind}})
    flown = flights.fly(mission)
    world, result = flown.world, flown.result
    steps = result.steps
    assert len(steps) > SHORT["representation"]["fallback_samples"] + 2
    assert result.budget_used_s <= mission.budget_s + 2.0
    assert world.area.contains(result.trajectory_m).all()
    assert steps[-1].map_coverage_pct > steps[0].map_coverage_pct
    assert steps[-1].mean_variance < steps[0].mean_variance
    # The representation itself (not the fallback grid) was built and timed.
    assert result.partition is not None and sum(s.representation_s for s in steps) > 0


def test_bad_representation_settings_are_a_config_error():
    mission = parse_mission({**SHORT, "representation": {"kind": "voronoi", "voronoi": {"n_cels": 10}}})
    with pytest.raises(ConfigError, match="n_cels"):  # the flight's settings, frozen once as it is built
        flights.flight(mission)
