"""End-to-end missions on the built-in simulator (small field, short budget)."""

import flights
import numpy as np
import pytest

from agent.config import parse_mission
from agent.journal import SCHEMA_VERSION, read_journal

SMALL = {
    "name": "e2e",
    "seed": 3,
    "budget_s": 120.0,
    "field": {"synthetic": {"seed": 3, "size_m": [30.0, 30.0], "n_patches": 5, "patch_radius_m": 2.5}},
    "gp": {"grid_cells": 64},
}


def fly(data: dict, tmp_path=None):
    flown = flights.fly(data, journal_dir=tmp_path)
    return flown.mission, flown.world, flown.flight, flown.result, flown.journal


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory):
    return fly(SMALL, tmp_path_factory.mktemp("runs"))


def test_budget_is_respected(serial_run):
    mission, _, flight, result, _ = serial_run
    assert result.stop_reason in ("budget", "return reserve", "map complete")
    # Every step was taken inside the budget, and the flight home fits in it too (the last step's
    # compute is the only thing charged after the reserve check).
    assert all(s.budget_used_s <= mission.budget_s for s in result.steps)
    assert result.budget_used_s <= mission.budget_s + 2.0
    assert flight.vehicle.alt_m == 0.0
    assert np.allclose(result.trajectory_m[-1], result.trajectory_m[0])


def test_coverage_never_decreases_and_errors_fall(serial_run):
    _, _, _, result, _ = serial_run
    steps = result.steps
    assert len(steps) >= 10
    weed = [s.weed_coverage_pct for s in steps]
    cover = [s.map_coverage_pct for s in steps]
    assert all(b >= a for a, b in zip(weed, weed[1:]))
    assert all(b >= a for a, b in zip(cover, cover[1:]))
    assert cover[-1] > cover[0] and weed[-1] > 0
    assert steps[-1].rmse < steps[0].rmse
    assert steps[-1].mean_variance < steps[0].mean_variance


def test_trajectory_stays_inside_the_field(serial_run):
    _, world, _, result, _ = serial_run
    assert world.area.contains(result.trajectory_m).all()
    assert world.field.contains(result.trajectory_m).all()


def test_every_step_and_observation_is_journaled(serial_run):
    _, _, _, result, journal = serial_run
    contents = read_journal(journal.path)
    assert contents.header is not None and contents.header["schema"] == SCHEMA_VERSION
    assert [r["kind"] for r in contents.records[:2]] == ["header", "flight"] and not contents.torn
    records = contents.steps
    assert len(records) == len(result.steps) and all(r["flight"] == 1 for r in records)
    n_obs = sum(len(r["observations"]["weed_fraction"]) for r in records)
    assert n_obs == result.state.gp.n
    assert all("plan" in r for r in records)


def test_overlapped_accounting_charges_less_compute():
    _, _, _, serial, _ = fly(SMALL)
    _, _, _, overlapped, _ = fly({**SMALL, "accounting": "overlapped"})
    charged = lambda r: sum(s.charged_compute_s for s in r.steps)  # noqa: E731
    compute = lambda r: sum(s.gp_s + s.representation_s + s.planning_s for s in r.steps)  # noqa: E731
    assert charged(serial) == pytest.approx(compute(serial), rel=1e-9)
    assert charged(overlapped) < compute(overlapped)
    assert overlapped.steps[-1].map_coverage_pct > overlapped.steps[0].map_coverage_pct


def test_lawnmower_baseline_flies_lanes_inside_the_budget():
    mission, world, _, result, _ = fly({**SMALL, "planner": {"kind": "lawnmower"}})
    assert result.stop_reason in ("budget", "return reserve", "lawnmower complete")
    assert result.budget_used_s <= mission.budget_s + 2.0
    assert world.area.contains(result.trajectory_m).all()
    cover = [s.map_coverage_pct for s in result.steps]
    assert all(b >= a for a, b in zip(cover, cover[1:])) and cover[-1] > 10.0


def test_background_refits_are_adopted_and_charged_in_serial_accounting():
    data = {**SMALL, "gp": {**SMALL["gp"], "hyper": {"background": True}}}
    _, _, _, result, _ = fly(data)
    refits = [s for s in result.steps if s.gp_s > 0 and s.n_observations > 10]
    # A refit made off the loop was adopted: new hyperparameters, and the frame count it covered.
    assert result.state.gp.hyper != type(result.state.gp.hyper).prior_median()
    assert result.state.frames_at_refit >= 10
    # Every frame is in the map, refit or not.
    per_frame = parse_mission(data).cells_per_side ** 2  # 2 x 2 samples a frame with the weed objective
    assert per_frame == 4
    assert result.state.gp.n == result.steps[-1].n_observations == per_frame * len(result.steps)
    assert (
        refits
        and sum(s.charged_compute_s for s in result.steps)
        >= sum(s.gp_s + s.representation_s + s.planning_s for s in result.steps) * 0.99
    )


def test_nuts_refits_fly_a_mission():
    data = {
        **SMALL,
        "budget_s": 60.0,
        "gp": {**SMALL["gp"], "hyper": {"method": "nuts", "nuts": {"num_warmup": 30, "num_samples": 20}}},
    }
    _, _, _, result, _ = fly(data)
    h = result.state.gp.hyper
    assert result.state.frames_at_refit >= 10
    assert np.isfinite([h.signal_var, h.lengthscale, h.noise_var]).all()
    assert h != type(h).prior_median()


def test_a_mission_ends_once_the_map_is_certain_enough():
    from agent.stop_reason import StopReason

    data = {
        "budget_s": 600.0,
        "field": {"synthetic": {"seed": 2, "size_m": [30.0, 20.0], "n_patches": 3}},
        "gp": {"grid_cells": 32},
        "planner": {"objective": "paper"},
    }
    runs = {}
    for threshold in (None, 0.01):
        runs[threshold] = flights.fly({**data, "stop_when": {"mean_variance_below": threshold}}).result
    certain = runs[0.01]
    assert certain.stop_reason is StopReason.MAP_CERTAIN
    assert certain.steps[-1].mean_variance <= 0.01 < certain.steps[-2].mean_variance
    assert runs[None].stop_reason is not StopReason.MAP_CERTAIN and runs[None].steps[-1].mean_variance < 0.01
    assert certain.budget_used_s < runs[None].budget_used_s
