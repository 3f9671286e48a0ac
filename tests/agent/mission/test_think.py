"""The pure step compute: the hyperparameter fit the mission file asks for."""

from __future__ import annotations

import asyncio
from collections.abc import Callable

import numpy as np
import pytest

from agent.config import ConfigError, parse_mission
from agent.mapping.hyper import fit_map
from agent.mapping.nuts import fit_nuts, subsample_indices
from agent.mission.think import MapState, fit_hyperparameters, update
from sim.camera import SimulatedCamera
from sim.world import build_world

FIELD = {"synthetic": {"seed": 2, "size_m": [24.0, 24.0], "n_patches": 3, "patch_radius_m": 2.0}}
NUTS = {"num_warmup": 20, "num_samples": 15, "max_tree_depth": 4}


def _fixed_pose(x_m: float, y_m: float) -> Callable[[], tuple[float, float, float, float]]:
    return lambda: (x_m, y_m, 7.0, 0.0)


def state_with_frames(mission, n_frames: int) -> MapState:
    """A map state with ``n_frames`` frames of the simulated camera at random points of the field."""
    world = build_world(mission)
    state = MapState.initial(world.area, mission)
    rng = np.random.default_rng(0)
    for x, y in rng.uniform(4.0, 20.0, size=(n_frames, 2)):
        camera = SimulatedCamera(world.field, _fixed_pose(float(x), float(y)))
        frame = asyncio.run(camera.capture())
        state, _, _ = update(state, frame, cells_per_side=mission.cells_per_side)
    return state


def test_nuts_max_points_fits_an_even_subsample() -> None:
    mission = parse_mission(
        {"field": FIELD, "gp": {"grid_cells": 32, "hyper": {"method": "nuts", "nuts": {**NUTS, "max_points": 12}}}}
    )
    state = state_with_frames(mission, 30)
    hyper, warm = fit_hyperparameters(state, mission)
    idx = subsample_indices(state.gp.n, 12)
    alone = fit_nuts(
        np.asarray(state.gp.X_unit)[idx],
        np.asarray(state.gp.y)[idx],
        seed=mission.seed + state.frames,
        num_warmup=20,
        num_samples=15,
        max_tree_depth=4,
        warm_warmup=mission.gp.hyper.nuts.warm_warmup,
    )
    assert len(idx) == 12 and warm is not None
    assert hyper == alone.hyper  # the same chain on the same 12 points


def test_the_map_fit_sees_at_most_max_points_observations() -> None:
    mission = parse_mission({"field": FIELD, "gp": {"grid_cells": 32, "hyper": {"max_points": 40}}})
    state = state_with_frames(mission, 15)  # 60 samples, 2 x 2 a frame
    assert state.gp.n == 60
    hyper, _ = fit_hyperparameters(state, mission)
    idx = subsample_indices(60, 40)
    X, y, r = np.asarray(state.gp.X_unit), np.asarray(state.gp.y), np.asarray(state.gp.noise_scale)
    alone = fit_map(X[idx], y[idx], init=state.gp.hyper, max_iter=100, jitter=mission.gp.jitter, noise_scale=r[idx])
    every = fit_map(X, y, init=state.gp.hyper, max_iter=100, jitter=mission.gp.jitter, noise_scale=r)
    assert len(idx) == 40 and hyper == alone and hyper != every


def test_nuts_max_points_is_validated() -> None:
    with pytest.raises(ConfigError, match="gp.hyper.nuts.max_points"):
        parse_mission({"gp": {"hyper": {"nuts": {"max_points": 3}}}})
