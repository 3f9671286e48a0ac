"""Numerical safety of the GP maps and fits: failed factors, duplicates, weed-free fields, N = 0/1.

Never a NaN in a map, never a crash: each case checks the maps, the fits and what the planner
reads (posterior covariance, its mutual information) for finiteness and against references.
"""

from __future__ import annotations

import numpy as np
import pytest

from agent.mapping.gp import GPMap, Hyperparameters
from agent.mapping.hyper import fit_map, fit_map_result
from agent.mapping.kernel import matern32_np
from agent.mapping.nuts import fit_nuts
from agent.mapping.priors import LOG_BOUNDS, in_bounds
from agent.mapping.scalable import make_gp
from agent.mapping.sparse import SparseGPMap, lattice_inducing

NUTS = dict(num_warmup=40, num_samples=60, warm_warmup=5, max_tree_depth=5)  # as test_nuts
LO, HI = np.array(LOG_BOUNDS).T


def grid_points(cells: int) -> np.ndarray:
    side = (np.arange(cells) + 0.5) / cells
    gx, gy = np.meshgrid(side, side)
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


GRID = grid_points(16)


def posterior_ref(x, y, q, h: Hyperparameters, jitter: float):
    k = matern32_np(x, x, h.signal_var, h.lengthscale) + (h.noise_var + jitter) * np.eye(len(x))
    kq = matern32_np(x, q, h.signal_var, h.lengthscale)
    return kq.T @ np.linalg.solve(k, y), h.signal_var - np.sum(kq * np.linalg.solve(k, kq), 0)


def mutual_information(cov: np.ndarray, noise_var: float) -> float:
    """The planner's ½ logdet(I + Σ/σn²) of a path's points."""
    sign, logdet = np.linalg.slogdet(np.eye(len(cov)) + cov / noise_var)
    assert sign > 0
    return 0.5 * logdet


def assert_finite_map(gp) -> None:
    assert np.all(np.isfinite(gp.grid_mean)) and np.all(np.isfinite(gp.grid_var))
    assert np.all(gp.grid_var >= 0.0)
    q = GRID[::37]
    mean, var = gp.predict(q)
    cov = gp.covariance(q)
    assert np.all(np.isfinite(mean)) and np.all(var >= 0) and np.all(np.isfinite(cov))
    np.testing.assert_array_equal(cov, cov.T)


# -- failed factors ---------------------------------------------------------------------------
def test_jitter_escalates_at_refit_and_in_the_scalable_map():
    rng = np.random.default_rng(0)
    x = np.repeat(rng.random((6, 2)), 3, axis=0)  # each location three times
    y = rng.random(18)
    tiny = Hyperparameters(1.0, 0.2, 1e-15)  # noise far below any positive pivot
    for dtype in (np.float64, np.float32):
        gp = make_gp(GRID, tiny, jitter=0.0, grid_dtype=dtype).add(x, y)
        assert gp.jitter > 0.0
        assert_finite_map(gp)
        refit = gp.refit(tiny)
        assert refit.jitter > 0.0 and refit.n == 18
        mean, var = posterior_ref(x, y, GRID, tiny, refit.jitter)
        np.testing.assert_allclose(refit.grid_mean, mean, atol=1e-4)
        np.testing.assert_allclose(refit.grid_var, np.clip(var, 0, None), atol=1e-4)


def test_sparse_inducing_factor_escalates():
    z = np.repeat(lattice_inducing(GRID, (16, 16), 0.1), 2, axis=0)  # duplicated inducing points
    huge = Hyperparameters(1.0, 50.0, 0.05)  # K(Z, Z) ≈ all ones: singular without jitter
    rng = np.random.default_rng(1)
    x, y = rng.random((30, 2)), rng.random(30)
    sp = SparseGPMap.create(GRID, huge, z).add(x[:10], y[:10]).add(x[10:], y[10:])
    assert_finite_map(sp)
    # with ℓ ≫ the field the posterior mean is close to the (shrunk) mean of the data
    assert abs(np.mean(sp.grid_mean) - np.mean(y) * 30 / (30 + 0.05)) < 0.05


# -- duplicates -------------------------------------------------------------------------------
@pytest.mark.parametrize("offset", [0.0, 1e-12, 1e-9])
def test_duplicate_and_near_duplicate_locations(offset):
    rng = np.random.default_rng(2)
    base = rng.random((10, 2))
    x = np.vstack([base, base + offset, base - offset])
    y = np.concatenate([rng.random(10), rng.random(10), rng.random(10)])
    low_noise = Hyperparameters.from_log_array(np.array([0.0, np.log(0.05), LO[2]]))  # σn² = e⁻⁶
    gp = GPMap.create(GRID, low_noise).add(x[:15], y[:15]).add(x[15:], y[15:])
    assert gp.jitter == 1e-6  # the noise floor of the box keeps K positive definite
    mean, var = posterior_ref(x, y, GRID, low_noise, 1e-6)
    np.testing.assert_allclose(gp.grid_mean, mean, atol=1e-8)
    np.testing.assert_allclose(gp.grid_var, np.clip(var, 0, None), atol=1e-8)
    h = fit_map(x, y)
    assert np.all(np.isfinite(h.log_array())) and in_bounds(h.log_array())
    assert_finite_map(gp.refit(h))


# -- a weed-free field ------------------------------------------------------------------------
@pytest.mark.slow
def test_all_zero_observations_stay_finite_with_bounded_information():
    """200 zeros: the model's optimum is σf², σn² → 0; the box stops them at e⁻⁵ and e⁻⁶.

    MAP lands on that corner, NUTS samples the posterior pressed against it; the map is
    exactly zero with variance <= σf², and the planner's mutual information for a 4-point path
    is finite and below Σ ½ log(1 + σf²/σn²) (Hadamard), 4 × 0.65 nats at the corner, < 4 nats
    for the NUTS mean.
    """
    rng = np.random.default_rng(3)
    x, y = rng.random((200, 2)), np.zeros(200)
    corner = np.array([LO[0], LO[2]])
    fits = [fit_map_result(x, y, backend=b) for b in ("numpy", "jax")]
    for fit in fits:
        theta = fit.hyper.log_array()
        assert not fit.fell_back and in_bounds(theta)
        np.testing.assert_allclose(theta[[0, 2]], corner, atol=1e-6)
    nuts = fit_nuts(x, y, **{**NUTS, "num_warmup": 20, "num_samples": 30, "max_tree_depth": 4})
    samples = nuts.diagnostics.samples
    assert np.all(np.isfinite(samples)) and all(in_bounds(s) for s in samples)
    assert np.all(np.abs(np.log(nuts.hyper.log_array()[[0, 2]] / corner)) < 0.05)
    assert len(np.unique(samples[:, 1])) > 10  # the chain moves along the lengthscale
    for hyper in (fits[0].hyper, nuts.hyper):
        gp = make_gp(GRID, hyper).add(x[:100], y[:100]).refit(hyper).add(x[100:], y[100:])
        np.testing.assert_array_equal(gp.grid_mean, 0.0)
        assert_finite_map(gp)
        assert np.all(gp.grid_var <= hyper.signal_var * (1 + 1e-6))
        path = rng.random((4, 2))
        mi = mutual_information(gp.covariance(path), hyper.noise_var)
        bound = 4 * 0.5 * np.log1p(hyper.signal_var / hyper.noise_var)
        assert np.isfinite(mi) and 0.0 <= mi <= bound < 4.0


# -- no data, one point -----------------------------------------------------------------------
def test_zero_and_one_observation_everywhere():
    h = Hyperparameters.prior_median()
    x1, y1 = np.array([[0.3, 0.6]]), np.array([0.4])
    for gp in (
        make_gp(GRID, h),
        make_gp(GRID, h, sparse_above=0 + 1, grid_shape=(16, 16)),
        SparseGPMap.create(GRID, h, lattice_inducing(GRID, (16, 16), 0.05)),
    ):
        assert gp.n == 0
        np.testing.assert_array_equal(gp.grid_mean, 0.0)
        np.testing.assert_allclose(gp.grid_var, h.signal_var, rtol=1e-6)
        assert_finite_map(gp)
        one = gp.add(x1, y1)
        assert one.n == 1
        assert_finite_map(one)
        assert_finite_map(one.refit(h))
    exact = make_gp(GRID, h, grid_dtype=np.float64).add(x1, y1)
    mean, var = posterior_ref(x1, y1, GRID, h, 1e-6)
    np.testing.assert_allclose(exact.grid_mean, mean, atol=1e-12)
    np.testing.assert_allclose(exact.grid_var, var, atol=1e-12)
    for n in (0, 1):
        hm = fit_map(x1[:n], y1[:n])
        hn = fit_nuts(x1[:n], y1[:n], **NUTS).hyper
        for fit in (hm, hn):
            assert np.all(np.isfinite(fit.log_array())) and in_bounds(fit.log_array())


# -- adversarial data -------------------------------------------------------------------------
def test_never_nan_at_the_edges_of_the_box():
    rng = np.random.default_rng(4)
    cluster = 0.5 + 1e-4 * rng.standard_normal((40, 2))  # 40 points within 0.1 mm-ish
    x = np.vstack([cluster, rng.random((20, 2))])
    y = np.concatenate([rng.choice([0.0, 1.0], 40), rng.random(20)])  # contradicting values
    for theta in ([HI[0], LO[1], LO[2]], [HI[0], HI[1], LO[2]], [LO[0], HI[1], HI[2]]):
        h = Hyperparameters.from_log_array(np.array(theta))
        for dtype in (np.float64, np.float32):
            gp = make_gp(GRID, h, grid_dtype=dtype)
            for i in range(0, 60, 4):
                gp = gp.add(x[i : i + 4], y[i : i + 4])
            assert_finite_map(gp)
            assert_finite_map(gp.refit(h))
    h = fit_map(x, y)
    assert in_bounds(h.log_array())
    assert_finite_map(make_gp(GRID, h).add(x, y))


def test_float32_storage_matches_float64():
    rng = np.random.default_rng(5)
    x, y = rng.random((120, 2)), rng.random(120)
    h = Hyperparameters(0.3, 0.08, 0.02)
    f64 = GPMap.create(GRID, h, grid_dtype=np.float64)
    f32 = GPMap.create(GRID, h, grid_dtype=np.float32)
    for i in range(0, 120, 8):
        f64, f32 = f64.add(x[i : i + 8], y[i : i + 8]), f32.add(x[i : i + 8], y[i : i + 8])
    assert f32.grid_dtype is np.float32
    np.testing.assert_allclose(f32.grid_mean, f64.grid_mean, atol=1e-5)
    np.testing.assert_allclose(f32.grid_var, f64.grid_var, atol=1e-5)
    np.testing.assert_allclose(f32.covariance(x[:5]), f64.covariance(x[:5]), atol=1e-12)
