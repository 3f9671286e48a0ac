"""The refit's rebuild of the grid state in float32 against the float64 one.

A float32 grid state (``grid_dtype=np.float32``) is rebuilt with the triangular solve in float32
while ``L`` is well conditioned, and in float64 otherwise (``gp._SINGLE_SOLVE_COND``)."""

from __future__ import annotations

import numpy as np
import pytest

import agent.mapping.gp as gp_module
from agent.mapping.gp import GPMap, Hyperparameters

FITTED = Hyperparameters(signal_var=0.015, lengthscale=0.15, noise_var=0.0025)  # field 000's fit


def _grid(side: int) -> np.ndarray:
    c = (np.arange(side) + 0.5) / side
    gx, gy = np.meshgrid(c, c)
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


def _flown(n: int, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """A meandering path of samples a few cm apart in unit coordinates, crossing itself, with
    a smooth weed field plus noise: what a mission feeds the map."""
    rng = np.random.default_rng(seed)
    x = np.mod(np.abs(np.cumsum(rng.normal(0.0, 0.02, (n, 2)), axis=0)), 1.0)
    x[n // 2 : n // 2 + n // 10] = x[: n // 10] + rng.normal(0.0, 1e-3, (n // 10, 2))  # revisits
    y = 0.1 * np.sin(6 * x[:, 0]) * np.cos(4 * x[:, 1]) + 0.05 * rng.standard_normal(n)
    return x, y


@pytest.mark.parametrize("hyper", [FITTED, Hyperparameters.prior_median()])
def test_float32_rebuild_matches_float64(hyper: Hyperparameters, monkeypatch: pytest.MonkeyPatch) -> None:
    grid = _grid(48)
    x, y = _flown(600)
    start = Hyperparameters(0.02, 0.1, 0.003)
    f64 = GPMap.create(grid, start, grid_dtype=np.float64).add(x, y).refit(hyper)
    f32 = GPMap.create(grid, start, grid_dtype=np.float32).add(x, y).refit(hyper)
    scale = float(np.max(np.abs(f64.grid_mean)))
    np.testing.assert_allclose(f32.grid_mean, f64.grid_mean, rtol=0, atol=1e-4 * scale)
    np.testing.assert_allclose(f32.grid_var, f64.grid_var, rtol=1e-3, atol=1e-6 * hyper.signal_var)
    # ... and it was the float32 solve: a float64 solve into float32 storage is closer still
    monkeypatch.setattr(gp_module, "_SINGLE_SOLVE_COND", 0.0)
    stored = GPMap.create(grid, start, grid_dtype=np.float32).add(x, y).refit(hyper)
    assert np.max(np.abs(stored.grid_mean - f64.grid_mean)) < np.max(np.abs(f32.grid_mean - f64.grid_mean))
    # the state it leaves goes on updating as the float64 one does
    more_x, more_y = _flown(40, seed=9)
    a, b = f64.add(more_x, more_y), f32.add(more_x, more_y)
    np.testing.assert_allclose(b.grid_mean, a.grid_mean, rtol=0, atol=1e-4 * scale)
    np.testing.assert_allclose(b.grid_var, a.grid_var, rtol=1e-3, atol=1e-6 * hyper.signal_var)


def test_ill_conditioned_rebuild_stays_in_float64() -> None:
    """A noise variance 1e-7 of σf²: cond(L) is ~1e5, past what float32 can solve; the rebuild
    then solves in float64, and only the storage rounds."""
    grid = _grid(24)
    x, y = _flown(200)
    tiny = Hyperparameters(signal_var=1.0, lengthscale=0.1, noise_var=1e-7)
    f64 = GPMap.create(grid, FITTED, grid_dtype=np.float64).add(x, y).refit(tiny)
    f32 = GPMap.create(grid, FITTED, grid_dtype=np.float32).add(x, y).refit(tiny)
    assert f32.jitter == f64.jitter
    np.testing.assert_allclose(f32.grid_mean, f64.grid_mean, rtol=0, atol=1e-6)
    np.testing.assert_allclose(f32.grid_var, f64.grid_var, rtol=0, atol=1e-6)


def test_the_posterior_under_other_hyperparameters_without_the_grid() -> None:
    """``predict_refit`` is ``refit(hyper).predict`` at the points asked for, without the grid."""
    grid = _grid(24)
    x, y = _flown(300)
    gp = GPMap.create(grid, FITTED, grid_dtype=np.float64).add(x, y)
    other = Hyperparameters(0.02, 0.1, 0.003)
    q = grid[::7]
    got = gp.predict_refit(other, q)
    assert got is not None
    want = gp.refit(other).predict(q)
    np.testing.assert_allclose(got[0], want[0], atol=1e-10)
    np.testing.assert_allclose(got[1], want[1], atol=1e-10)
