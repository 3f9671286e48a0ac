"""The flight's settings, built once from the mission file: the machine's, the compute's and the
failsafe policy, with one refit schedule; the compute never reads the mission file."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from agent.compute.settings import ComputeSettings
from agent.config import ConfigError, parse_mission
from agent.mapping.representations.quadtree import QuadtreeSettings
from agent.mission.settings import FlightSettings, StepSettings
from sim.world import build_world

ROOT = Path(__file__).resolve().parents[3]
MISSION = {
    "seed": 3,
    "field": {"synthetic": {"seed": 1, "size_m": [30.0, 30.0], "n_patches": 5, "patch_radius_m": 2.0}},
    "gp": {"grid_cells": 32, "refit_every": 7, "refit_schedule": "adaptive", "refit_tol": 0.2},
}


def flight(**overrides) -> FlightSettings:
    mission = parse_mission({**MISSION, **overrides})
    return FlightSettings.from_mission(mission, build_world(mission).area)


def test_one_refit_schedule_for_the_machine_and_the_compute() -> None:
    f = flight()
    assert f.step.refit is f.compute.refit
    assert (f.compute.refit.every, f.compute.refit.adaptive, f.compute.refit.tol) == (7, True, 0.2)
    assert f.step.policy is f.policy
    paper = flight(gp={"grid_cells": 32, "refit_tol": 0.2})  # the tolerance only holds for the adaptive schedule
    assert paper.compute.refit.tol == 0.0 and not paper.compute.refit.adaptive


def test_the_compute_settings_carry_the_mission_numbers() -> None:
    f = flight(
        vehicle={"alt_m": 7.0, "altitudes_m": [7.0, 14.0], "speed_m_s": 3.0},
        planner={"horizon": 3, "weed": {"kappa": 0.4, "survey_weight": 2.0}},
        gp={"grid_cells": 32, "jitter": 1e-5, "hyper": {"method": "nuts", "nuts": {"num_warmup": 30}}},
    )
    c = f.compute
    assert isinstance(c, ComputeSettings) and c.seed == 3
    assert c.levels_m == (7.0, 14.0) and c.inspect_alt_m == 7.0 and c.speed_m_s == 3.0
    assert c.planner.horizon == 3 and c.planner.candidate_spacing_m == pytest.approx(c.footprint_m / 2)
    assert c.weed is not None and c.weed.gain.kappa == 0.4 and c.weed.survey_weight == 2.0
    assert c.gp.jitter == 1e-5 and c.hyper.method == "nuts" and c.hyper.nuts.num_warmup == 30
    assert isinstance(c.representation.settings, QuadtreeSettings)
    assert flight(planner={"objective": "paper"}).compute.weed is None


def test_step_settings_are_the_flight_settings_machine_part() -> None:
    mission = parse_mission(MISSION)
    area = build_world(mission).area
    assert StepSettings.from_config(mission, area) == FlightSettings.from_mission(mission, area).step


def test_a_bad_representation_section_is_a_config_error_when_the_settings_are_built() -> None:
    with pytest.raises(ConfigError, match="representation.voronoi"):
        flight(representation={"kind": "voronoi", "voronoi": {"no_such_setting": 1}})


def _imports(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
    return names


@pytest.mark.parametrize("path", sorted((ROOT / "agent" / "compute").glob("*.py")), ids=lambda p: p.name)
def test_the_compute_reads_no_mission_file_and_does_no_io(path: Path) -> None:
    """``agent.compute`` takes frozen settings and arrays: no ``agent.config``, no I/O module
    (the autopilot, the journal, the commander, the simulator)."""
    forbidden = ("agent.config", "agent.autopilot", "agent.journal", "agent.failsafe", "agent.mission", "sim")
    bad = {m for m in _imports(path) if any(m == f or m.startswith(f + ".") for f in forbidden)}
    assert not bad, f"{path.name} imports {sorted(bad)}"


def test_the_machine_settings_and_events_import_the_compute_not_the_io() -> None:
    for name in ("settings.py", "events.py", "step.py", "policy.py"):
        imports = _imports(ROOT / "agent" / "mission" / name)
        assert "agent.failsafe" not in imports and "agent.mission.think" not in imports, name
        assert not any(m.startswith("agent.mission.driver") for m in imports), name
