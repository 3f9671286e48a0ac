"""The baselines beside the lawnmower: the oracle (it knows the ground truth) and random waypoints."""

import itertools
from dataclasses import replace
from pathlib import Path

import flights
import numpy as np
import pytest
import yaml

from agent.app import build_flight
from agent.cli import main
from agent.config import ConfigError, parse_mission
from agent.report import time_to_reach


def field(seed: int) -> dict:
    return {
        "seed": seed,
        "budget_s": 240.0,
        "field": {"synthetic": {"seed": seed, "size_m": [40.0, 30.0], "n_patches": 4, "patch_radius_m": 2.5}},
        "gp": {"grid_cells": 32},
    }


def fly(data: dict):
    flown = flights.fly(data)
    return flown.mission, flown.world, flown.result


def t80(result) -> float | None:
    return time_to_reach(result.steps, "weed_coverage_pct", 80.0)


@pytest.fixture(scope="module", params=[1, 2, 3])
def runs(request):
    return {
        kind: fly({**field(request.param), "planner": {"kind": kind}}) for kind in ("lawnmower", "oracle", "random")
    }


def test_the_oracle_reaches_80_percent_of_the_weed_before_the_lawnmower(runs):
    lawn, oracle = runs["lawnmower"][2], runs["oracle"][2]
    assert t80(lawn) is not None and t80(oracle) is not None
    assert t80(oracle) < t80(lawn)


def test_random_waypoints_find_less_weed_than_the_lawnmower(runs):
    lawn, rand = runs["lawnmower"][2], runs["random"][2]
    assert t80(rand) is None or t80(rand) > t80(lawn)
    assert rand.steps[-1].weed_coverage_pct < lawn.steps[-1].weed_coverage_pct


def test_baselines_fly_inside_the_field_and_the_budget_with_every_frame_in_the_map(runs):
    for kind in ("oracle", "random"):
        mission, world, result = runs[kind]
        assert result.stop_reason in ("budget", "return reserve", "oracle complete"), kind
        assert result.budget_used_s <= mission.budget_s + 2.0
        assert world.area.contains(result.trajectory_m).all(), kind
        assert np.allclose(result.trajectory_m[-1], result.trajectory_m[0])
        assert result.state.gp.n == len(result.steps)  # the GP is updated at every frame
        assert result.steps[-1].rmse < result.steps[0].rmse
        weed = [s.weed_coverage_pct for s in result.steps]
        assert all(b >= a for a, b in itertools.pairwise(weed))
        # Serial accounting: the waypoint source's compute is charged like the other stages.
        charged = sum(s.charged_compute_s for s in result.steps)
        assert charged == pytest.approx(sum(s.gp_s + s.planning_s for s in result.steps), rel=1e-6)
        assert all(s.planning_s > 0 for s in result.steps), kind


def test_random_waypoints_follow_the_mission_seed():
    data = {**field(1), "budget_s": 60.0, "planner": {"kind": "random"}}
    a = fly(data)[2].trajectory_m
    b = fly(data)[2].trajectory_m
    c = fly({**data, "seed": 7})[2].trajectory_m
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)


def test_the_oracle_ends_when_nothing_is_left_unseen():
    data = {
        "budget_s": 300.0,
        "planner": {"kind": "oracle"},
        "gp": {"grid_cells": 32},
        "field": {"synthetic": {"seed": 1, "size_m": [12.0, 10.0], "n_patches": 2, "patch_radius_m": 2.0}},
    }
    _, _, result = fly(data)
    assert result.stop_reason == "oracle complete"
    assert result.steps[-1].weed_coverage_pct == 100.0 and result.steps[-1].map_coverage_pct == 100.0
    assert result.budget_used_s < 300.0


def test_the_oracle_needs_the_ground_truth():
    mission = parse_mission({**field(1), "planner": {"kind": "oracle"}})
    flight = flights.flight(mission)
    assert flight.waypoints is not None  # the world's truth gives the oracle its waypoints
    with pytest.raises(ConfigError, match="planner.kind.*ground truth"):  # the mission's area alone: no world
        build_flight(mission, area=flight.area, autopilot=flight.autopilot, camera=flight.camera)
    with pytest.raises(ConfigError, match="planner.kind.*ground truth"):  # a flight without the oracle's source
        flights.fly(replace(flight, waypoints=None, evaluator=None))


def write(tmp_path: Path, data: dict) -> Path:
    p = tmp_path / "mission.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_the_oracle_is_refused_over_mavlink_before_anything_connects(tmp_path, capsys):
    oracle = {**field(1), "planner": {"kind": "oracle"}}
    path = write(tmp_path, oracle)
    assert main(["validate", str(path)]) == 0
    assert "planner oracle" in capsys.readouterr().err
    runs = tmp_path / "runs"
    for argv in (
        ["validate", str(path), "--connect", "udpin:127.0.0.1:14550"],
        ["run", str(path), "--connect", "udpin:127.0.0.1:14550", "--output-dir", str(runs), "--quiet"],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert "planner.kind" in err and "oracle" in err and "MAVLink" in err and "Traceback" not in err, err
    in_file = write(tmp_path, {**oracle, "autopilot": {"connect": "udpin:127.0.0.1:14550"}})
    assert main(["validate", str(in_file)]) == 2
    assert "planner.kind" in capsys.readouterr().err
    assert not runs.exists()  # no run directory: it never got as far as flying
    # The other baselines may fly a MAVLink autopilot.
    assert (
        main(
            [
                "validate",
                str(write(tmp_path, {**oracle, "planner": {"kind": "random"}})),
                "--connect",
                "udpin:127.0.0.1:14550",
            ]
        )
        == 0
    )
