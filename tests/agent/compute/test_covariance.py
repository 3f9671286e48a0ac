"""The planner's covariance of the exact map, kept from step to step."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from agent.camera.frame import Footprint
from agent.compute.covariance import PointCovariance
from agent.compute.map_state import MapState, fold_samples, update
from agent.config import MissionConfig, parse_mission
from agent.mapping.gp import Hyperparameters
from agent.mission.settings import compute_settings
from sim.camera import SimulatedCamera
from sim.world import build_world

FIELD = {"synthetic": {"seed": 2, "size_m": [24.0, 24.0], "n_patches": 3, "patch_radius_m": 2.0}}


def _fixed_pose(x_m: float, y_m: float) -> Callable[[], tuple[float, float, float, float]]:
    return lambda: (x_m, y_m, 7.0, 0.0)


def state_with_frames(mission: MissionConfig, n_frames: int) -> MapState:
    """A map state with ``n_frames`` frames of the simulated camera at random points of the field."""
    world = build_world(mission)
    state = MapState.initial(world.area, compute_settings(mission, world.area))
    rng = np.random.default_rng(0)
    for x, y in rng.uniform(4.0, 20.0, size=(n_frames, 2)):
        camera = SimulatedCamera(world.field, _fixed_pose(float(x), float(y)))
        frame = asyncio.run(camera.capture())
        state, _, _, _ = update(state, frame, cells_per_side=mission.cells_per_side)
    return state


def test_point_covariance_follows_the_map_step_by_step() -> None:
    """The planner's covariance, kept from step to step over changing points and growing data,
    equals the map's covariance solved afresh; it starts afresh after a refit."""
    mission = parse_mission({"field": FIELD, "gp": {"grid_cells": 32}})
    state = state_with_frames(mission, 8)
    rng = np.random.default_rng(4)
    pool = rng.uniform(0.0, 24.0, (30, 2))  # the candidates the planner's points come from
    cross = None
    for _ in range(12):
        points = pool[rng.choice(30, size=8, replace=False)]
        cov = PointCovariance(state.gp, state.unit, cross)
        got = cov(points)
        np.testing.assert_allclose(got, state.gp.covariance(state.unit.to_unit(points)), rtol=0, atol=1e-12)
        cross = cov.cross
        assert cross is not None and cross.n == state.gp.n
        assert cross.q_unit.shape[0] <= 30  # the points seen so far, each once
        xy = rng.uniform(4.0, 20.0, (1, 2))
        fp = Footprint(float(xy[0, 0]), float(xy[0, 1]), 4.0)
        state = fold_samples(state, fp, xy, rng.random(1))
    refitted = replace(state, gp=state.gp.refit(Hyperparameters(0.02, 0.1, 0.003)))
    cov = PointCovariance(refitted.gp, refitted.unit, cross)
    np.testing.assert_allclose(cov(pool[:5]), refitted.gp.covariance(refitted.unit.to_unit(pool[:5])), atol=1e-12)
    assert cov.cross is not None and cov.cross.q_unit.shape[0] == 5
