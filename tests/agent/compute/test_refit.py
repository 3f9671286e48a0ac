"""The refit: the hyperparameter fit the mission's settings ask for, the schedules, and the
factor kept or rebuilt."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest

from agent.compute.map_state import UPDATE_TIMES_KEPT, MapState, update
from agent.compute.refit import fit_hyperparameters, refit
from agent.compute.schedule import RefitSchedule
from agent.compute.settings import ComputeSettings
from agent.config import ConfigError, MissionConfig, parse_mission
from agent.mapping.gp import Hyperparameters
from agent.mapping.hyper import fit_map
from agent.mapping.nuts import fit_nuts, subsample_indices
from agent.mission.settings import compute_settings
from sim.camera import SimulatedCamera
from sim.world import build_world

FIELD = {"synthetic": {"seed": 2, "size_m": [24.0, 24.0], "n_patches": 3, "patch_radius_m": 2.0}}
NUTS = {"num_warmup": 20, "num_samples": 15, "max_tree_depth": 4}


def _fixed_pose(x_m: float, y_m: float) -> Callable[[], tuple[float, float, float, float]]:
    return lambda: (x_m, y_m, 7.0, 0.0)


def settings_of(mission: MissionConfig) -> ComputeSettings:
    return compute_settings(mission, build_world(mission).area)


def state_with_frames(mission: MissionConfig, n_frames: int, settings: ComputeSettings | None = None) -> MapState:
    """A map state with ``n_frames`` frames of the simulated camera at random points of the field
    (under ``settings``, default the mission's)."""
    world = build_world(mission)
    state = MapState.initial(world.area, settings if settings is not None else compute_settings(mission, world.area))
    rng = np.random.default_rng(0)
    for x, y in rng.uniform(4.0, 20.0, size=(n_frames, 2)):
        camera = SimulatedCamera(world.field, _fixed_pose(float(x), float(y)))
        frame = asyncio.run(camera.capture())
        state, _, _, _ = update(state, frame, cells_per_side=mission.cells_per_side)
    return state


def test_nuts_max_points_fits_an_even_subsample() -> None:
    mission = parse_mission(
        {"field": FIELD, "gp": {"grid_cells": 32, "hyper": {"method": "nuts", "nuts": {**NUTS, "max_points": 12}}}}
    )
    state = state_with_frames(mission, 30)
    hyper, warm = fit_hyperparameters(state, settings_of(mission))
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
    hyper, _ = fit_hyperparameters(state, settings_of(mission))
    idx = subsample_indices(60, 40)
    X, y, r = np.asarray(state.gp.X_unit), np.asarray(state.gp.y), np.asarray(state.gp.noise_scale)
    alone = fit_map(X[idx], y[idx], init=state.gp.hyper, max_iter=100, jitter=mission.gp.jitter, noise_scale=r[idx])
    every = fit_map(X, y, init=state.gp.hyper, max_iter=100, jitter=mission.gp.jitter, noise_scale=r)
    assert len(idx) == 40 and hyper == alone and hyper != every


def test_nuts_max_points_is_validated() -> None:
    with pytest.raises(ConfigError, match="gp.hyper.nuts.max_points"):
        parse_mission({"gp": {"hyper": {"nuts": {"max_points": 3}}}})


def test_the_refit_schedules() -> None:
    """``every``: every ``refit_every`` frames. ``adaptive``: at most that often, when the frames
    have grown ``refit_growth`` times or the new observations surprise the fit."""
    mission = parse_mission({"field": FIELD, "gp": {"grid_cells": 32}, "camera": {"cells_per_side": 1}})
    state = state_with_frames(mission, 40)
    every = RefitSchedule(every=10)
    adaptive = RefitSchedule(every=10, adaptive=True, growth=1.5, surprise=2.5, tol=0.05)
    at = lambda frames, refit, surprise=(0.0, 0), at_refit=(0.0, 0): replace(  # noqa: E731
        state, frames=frames, frames_at_refit=refit, surprise=surprise, surprise_at_refit=at_refit
    )
    cases = [  # (state, every due, adaptive due)
        (at(9, 0), False, False),
        (at(10, 0), True, True),  # the first refit
        (at(40, 30), True, False),  # 10 frames on, but 40 < 1.5 x 30 and nothing surprising
        (at(45, 30), True, True),  # grown 1.5 x
        (at(40, 30, (50.0, 40), (10.0, 20)), True, False),  # 20 samples at mean z2 2.0: not over 2.5
        (at(40, 30, (80.0, 40), (10.0, 20)), True, True),  # mean z2 3.5: the fit is surprised
        (at(40, 30, (12.0, 40), (10.0, 20)), True, False),  # mean z2 0.1: narrower than the fit: no hurry
        (at(40, 30, (80.0, 30), (10.0, 20)), True, False),  # too few samples to judge
        (at(35, 30, (80.0, 40), (10.0, 20)), False, False),  # never more often than refit_every
    ]
    for s, want_every, want_adaptive in cases:
        assert (every.due(s), adaptive.due(s)) == (want_every, want_adaptive), (s.frames, s.frames_at_refit)
    h = Hyperparameters(0.02, 0.1, 0.003)
    assert adaptive.keeps(h, Hyperparameters(0.0204, 0.098, 0.00303))  # each within 5 %
    assert not adaptive.keeps(h, Hyperparameters(0.0204, 0.09, 0.003))
    assert not every.keeps(h, h)  # the paper's schedule always refactors


def test_a_refit_within_tolerance_keeps_the_factor_and_records_the_refit() -> None:
    data = {"field": FIELD, "gp": {"grid_cells": 32, "refit_schedule": "adaptive", "refit_tol": 10.0}}
    mission = parse_mission({**data, "camera": {"cells_per_side": 1}})
    state = state_with_frames(mission, 12)
    assert state.surprise[1] == 12 and state.surprise[0] > 0
    kept = refit(state, settings_of(mission))
    assert kept.gp is state.gp and kept.frames_at_refit == 12 and kept.surprise_at_refit == state.surprise
    strict = mission.model_copy(update={"gp": mission.gp.model_copy(update={"refit_tol": 0.0})})
    rebuilt = refit(state, settings_of(strict))
    assert rebuilt.gp is not state.gp and rebuilt.gp.hyper != state.gp.hyper


def test_a_map_whose_exact_updates_run_over_budget_goes_sparse_and_keeps_its_rmse() -> None:
    """``gp.sparse_update_budget_s`` below any update's time: the map goes sparse once nine
    updates are measured (at the next refit, or at once past twice the budget); its map RMSE
    against the field's truth is within 10 % of the exact map's on the same frames."""
    exact_mission = parse_mission({"field": FIELD, "gp": {"grid_cells": 32}})
    sparse_mission = parse_mission({"field": FIELD, "gp": {"grid_cells": 32, "sparse_update_budget_s": 1e-9}})
    exact, sparse = state_with_frames(exact_mission, 40), state_with_frames(sparse_mission, 40)
    assert not exact.gp.is_sparse and sparse.gp.is_sparse
    assert len(sparse.update_s) == UPDATE_TIMES_KEPT and exact.gp.n == sparse.gp.n == 40 * 4  # 2 × 2 a frame
    hyper, _ = fit_hyperparameters(exact, settings_of(exact_mission))
    exact = replace(exact, gp=exact.gp.refit(hyper))
    sparse = refit(sparse, settings_of(sparse_mission))
    assert sparse.gp.is_sparse and sparse.gp.hyper == exact.gp.hyper  # the same fit on the same data
    world = build_world(exact_mission)
    iy, ix = world.area.grid.cell_of(world.truth.eval_points_m)

    def rmse(state: MapState) -> float:
        return float(np.sqrt(np.mean((state.mean_map(world.area)[iy, ix] - world.truth.eval_truth) ** 2)))

    assert rmse(sparse) == pytest.approx(rmse(exact), rel=0.10)


def test_a_refit_that_barely_moves_the_posterior_keeps_the_map() -> None:
    """The adaptive schedule measures a refit's change of the posterior on a subsample of cells
    before paying for the rebuild: hyperparameters 20 % off in noise alone, under dense data,
    move the posterior by far less than 5 % of the prior sd; a lengthscale halved does not."""
    from agent.mapping.gp import GPMap
    from agent.mapping.scalable import make_gp

    side = 24
    c = (np.arange(side) + 0.5) / side
    grid = np.stack([a.ravel() for a in np.meshgrid(c, c)], axis=1)
    rng = np.random.default_rng(1)
    x = rng.uniform(0.0, 1.0, (400, 2))
    y = 0.1 * np.sin(6 * x[:, 0]) + 0.01 * rng.standard_normal(400)
    h = Hyperparameters(0.02, 0.2, 1e-4)
    gp = make_gp(grid, h).add(x, y)
    assert isinstance(gp.impl, GPMap)
    adaptive = RefitSchedule(every=10, adaptive=True, tol=0.05)
    assert adaptive.keeps_posterior(gp, Hyperparameters(0.02, 0.2, 1.2e-4))
    assert not adaptive.keeps_posterior(gp, Hyperparameters(0.02, 0.1, 1e-4))
    assert not RefitSchedule(every=10).keeps_posterior(gp, h)  # the paper's schedule always refactors


def test_a_sparse_map_is_refitted_only_as_its_frames_grow() -> None:
    """``gp.sparse_refit_growth``: once the map is sparse, a refit is due when ``refit_every``
    frames have passed and the frames have grown by the factor since the last refit; the exact
    map keeps the plain schedule, and a growth of 1 is the plain schedule for the sparse map too."""
    base = {"field": FIELD, "camera": {"cells_per_side": 1}}
    mission = parse_mission({**base, "gp": {"grid_cells": 32, "sparse_above": 10}})
    assert mission.gp.sparse_refit_growth == 1.5
    sparse = state_with_frames(mission, 30)  # 30 samples, past twice sparse_above: sparse at once
    exact = state_with_frames(parse_mission({**base, "gp": {"grid_cells": 32}}), 30)
    assert sparse.gp.is_sparse and not exact.gp.is_sparse
    schedule = settings_of(mission).refit
    assert schedule.sparse_growth == 1.5
    at = lambda state, frames, refit: replace(state, frames=frames, frames_at_refit=refit)  # noqa: E731
    assert not schedule.due(at(sparse, 29, 20))  # 9 frames on: not yet, sparse or not
    assert not schedule.due(at(sparse, 40, 30)) and schedule.due(at(exact, 40, 30))
    assert schedule.due(at(sparse, 45, 30))  # grown 1.5 x
    assert RefitSchedule(every=10, sparse_growth=1.0).due(at(sparse, 40, 30))
    plain = parse_mission({**base, "gp": {"grid_cells": 32, "sparse_above": 10, "sparse_refit_growth": 1.0}})
    assert settings_of(plain).refit.due(at(sparse, 40, 30))
    with pytest.raises(ConfigError, match="sparse_refit_growth"):
        parse_mission({**base, "gp": {"sparse_refit_growth": 0.5}})


def test_the_cost_model_picks_the_sparse_map_once_the_exact_refits_cost_more() -> None:
    """``RefitSchedule.sparse_cheaper`` by its operation counts (per frame, in units of M):
    exact k·n + n²/every, sparse k·m + m²/max(every, (growth − 1)·frames)."""
    schedule = RefitSchedule(every=10, sparse_growth=1.5)
    # 4 a frame: 400 observations cost 1,600 + 16,000; 1,024 inducing points 4,096 + 1,024²/50
    assert not schedule.sparse_cheaper(400, 100, 1024)
    # 600 cost 2,400 + 36,000 against 4,096 + 1,024²/75 = 18,077
    assert schedule.sparse_cheaper(600, 150, 1024)
    # refitted every 10 frames alike, the sparse map is cheaper only past n = m
    plain = RefitSchedule(every=10, sparse_growth=1.0)
    assert not plain.sparse_cheaper(1000, 250, 1024) and plain.sparse_cheaper(1100, 275, 1024)
    assert not schedule.sparse_cheaper(0, 0, 1024) and not schedule.sparse_cheaper(600, 150, 0)


def test_a_refit_goes_sparse_by_cost_only_when_asked_and_stays_sparse() -> None:
    """``gp.sparse_by_cost``: far below ``sparse_above``, a refit whose sparse map is the cheaper
    one by the cost model builds it, and the next refit keeps it sparse; without the key the
    same refit stays exact."""
    data = {"field": FIELD, "camera": {"cells_per_side": 2}}
    by_cost = parse_mission({**data, "gp": {"grid_cells": 32, "sparse_by_cost": True}})
    state = state_with_frames(by_cost, 80)  # 320 samples
    settings = settings_of(by_cost)
    hyper, _ = fit_hyperparameters(state, settings)
    m = state.gp.inducing_count(hyper)
    assert by_cost.gp.sparse_above is not None and state.gp.n == 320 < by_cost.gp.sparse_above and 0 < m
    assert settings.refit.sparse_cheaper(state.gp.n, state.frames, m)
    sparse = refit(state, settings)
    assert sparse.gp.is_sparse and sparse.gp.hyper == hyper
    assert refit(replace(sparse, frames=200), settings).gp.is_sparse  # no way back to exact
    exact = refit(state, settings_of(parse_mission({**data, "gp": {"grid_cells": 32}})))
    assert not exact.gp.is_sparse and exact.gp.hyper == hyper


def test_the_sparse_lattice_spacing_is_a_mission_key() -> None:
    """``gp.sparse_spacing_per_lengthscale``: a denser lattice holds more inducing points."""
    counts = []
    for spacing in (0.5, 0.25):
        mission = parse_mission({"field": FIELD, "gp": {"grid_cells": 64, "sparse_spacing_per_lengthscale": spacing}})
        state = MapState.initial(build_world(mission).area, settings_of(mission))
        counts.append(state.gp.inducing_count(Hyperparameters(0.02, 0.2, 0.003)))
    assert 0 < counts[0] < counts[1]
    with pytest.raises(ConfigError, match="sparse_spacing_per_lengthscale"):
        parse_mission({"gp": {"sparse_spacing_per_lengthscale": 0.0}})


def test_a_memory_budget_sends_a_refit_sparse_and_keeps_it_there() -> None:
    """With ``gp.max_memory_mb`` (here the map's budget itself), a refit whose exact map's next
    refit would not fit goes sparse, far below ``sparse_above``, says why, and stays sparse; on
    a lattice no larger than the budget allows. Without a budget the same refit stays exact."""
    from agent.compute.map_memory import map_limits
    from agent.mapping.memory import exact_refit_bytes

    mission = parse_mission({"field": FIELD, "camera": {"cells_per_side": 2}, "gp": {"grid_cells": 32}})
    world = build_world(mission)
    cells = world.area.grid.size
    budget = exact_refit_bytes(130, cells, 4)  # 120 samples fit, their next refit's 160 do not
    settings = compute_settings(mission, world.area, map_budget_bytes=budget)
    capped = state_with_frames(mission, 30, settings)  # 120 samples
    assert not capped.gp.is_sparse  # they fit
    sparse = refit(capped, settings)
    note = sparse.gp.sparse_note
    assert sparse.gp.is_sparse and note is not None and note.reason == "memory" and note.n == 120
    limits = map_limits(budget, cells=cells, grid_bytes=4)
    assert sparse.gp.form()["inducing_points"] <= limits.max_inducing
    assert refit(replace(sparse, frames=200), settings).gp.sparse_note == note
    assert not refit(state_with_frames(mission, 30), settings_of(mission)).gp.is_sparse
