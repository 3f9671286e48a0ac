"""NUTS refits: recovery of known hyperparameters, warm starts, the potential, compile-once."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agent.mapping.gp import Hyperparameters
from agent.mapping.hyper import fit_map_result, log_density_log_params
from agent.mapping.kernel import matern32_np, pad_points
from agent.mapping.nuts import (
    _REGISTRY,
    _numpy_chain,
    _potential,
    _register,
    fit_nuts,
    precompile_nuts,
    spread_indices,
    subsample_indices,
)
from agent.mapping.objective import LogDensity
from agent.mapping.precision import in_float64
from agent.mapping.priors import LOG_BOUNDS, PRIOR_MU

pytestmark = pytest.mark.slow  # each jax compile of the sampler takes seconds

# one set of chain settings for the whole module, so it compiles once for cold and once for warm;
# the chain's own mechanics are tested on all the points, each run's samples alone, no hold
CHAIN = dict(num_warmup=40, num_samples=60, warm_warmup=5, max_tree_depth=5)
SETTINGS = dict(**CHAIN, max_points=None, pool_lag=0.0, hold_tol=0.0)
TRUTH = Hyperparameters(signal_var=0.5, lengthscale=0.08, noise_var=0.02)
JITTER = 1e-6


def sample_gp(truth: Hyperparameters, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.random((n, 2))
    k = matern32_np(x, x, truth.signal_var, truth.lengthscale) + truth.noise_var * np.eye(n)
    return x, np.linalg.cholesky(k) @ rng.standard_normal(n)


@pytest.fixture(scope="module")
def data():
    return sample_gp(TRUTH, 210, seed=0)


@pytest.fixture(scope="module")
def cold(data):
    x, y = data
    return fit_nuts(x[:200], y[:200], seed=3, **SETTINGS)


@in_float64  # the direct jax calls
def test_potential_is_the_log_density_with_its_gradient(data):
    x, y = data
    x, y = x[:40], y[:40]
    handle = _register(LogDensity(x, y, jitter=JITTER))
    try:
        xp, yp, mask = pad_points(x, y, 48)
        h = jnp.asarray(handle, dtype=jnp.int32)
        potential = jax.jit(jax.value_and_grad(_potential))
        reference = jax.jit(jax.value_and_grad(log_density_log_params))
        for theta in (np.log([0.6, 0.09, 0.04]), np.log([2.0, 0.03, 0.2])):
            t = jnp.asarray(theta)
            value, grad = potential(t, h)
            ref_value, ref_grad = reference(t, xp, yp, mask, JITTER)
            assert float(value) == pytest.approx(-float(ref_value), rel=1e-11)
            np.testing.assert_allclose(np.asarray(grad), -np.asarray(ref_grad), rtol=1e-8)
        outside = np.array(LOG_BOUNDS)[:, 0] - 0.1  # below every bound
        assert float(_potential(jnp.asarray(outside), h)) == np.inf
    finally:
        _REGISTRY.pop(handle)


def test_cold_fit_recovers_known_hyperparameters(data, cold):
    """N = 200 from a known Matérn 3/2 GP (the MAP test's truth), 40 warm-up + 60 samples.

    Lengthscale within 30 %, signal variance within 40 %, noise variance within a factor 2 (the
    prior, centred on e⁻³ ≈ 0.05, pulls it up at this N: measured 1.46-2.1x over four seeds,
    1.55x for this one); the posterior mean within 3 Laplace standard deviations of the MAP
    estimate (in log space), and the spread of the samples within 2x of the Laplace one.
    """
    x, y = data
    h, d = cold.hyper, cold.diagnostics
    assert abs(h.lengthscale / TRUTH.lengthscale - 1) < 0.3
    assert abs(h.signal_var / TRUTH.signal_var - 1) < 0.4
    assert 0.5 < h.noise_var / TRUTH.noise_var < 2.0
    mode = fit_map_result(x[:200], y[:200])
    sd = np.sqrt(np.diag(mode.cov))
    log_mean = np.log(np.exp(d.samples).mean(axis=0))
    assert np.all(np.abs(log_mean - mode.hyper.log_array()) < 3 * sd)
    # the samples' spread matches the Laplace approximation within a factor 2
    ratio = d.samples.std(axis=0) / sd
    assert np.all((ratio > 0.5) & (ratio < 2.0))
    assert not d.warm and d.num_warmup == 40 and d.samples.shape == (60, 3)
    assert d.num_divergent <= 2 and 0.6 < d.mean_accept_prob <= 1.0
    assert np.all(d.ess > 15)
    assert d.n_points == 200 and d.num_gradient_evals >= 140


def test_warm_refit_continues_the_chain(data, cold):
    x, y = data
    short = {**SETTINGS, "num_samples": 20}  # a warm run's mechanics: 20 samples tell them
    warm = fit_nuts(x, y, warm=cold.warm_state, **short)
    compiled = _numpy_chain._cache_size()
    d = warm.diagnostics
    assert d.warm and d.num_warmup == 5 and d.n_points == 210
    assert warm.warm_state.refits == 2
    # no adaptation inside a warm run; between runs the step size moves towards the target
    # acceptance (0.8) by at most a factor 1.5
    ratio = warm.warm_state.step_size / cold.warm_state.step_size
    assert 0.5 <= ratio <= 1.5 and (ratio > 1) == (d.mean_accept_prob > 0.8)
    assert np.all(np.linalg.eigvalsh(warm.warm_state.inverse_mass_matrix) > 0)
    assert not np.array_equal(warm.warm_state.key_data, cold.warm_state.key_data)
    np.testing.assert_allclose(warm.hyper.log_array(), cold.hyper.log_array(), atol=0.25)
    # a second warm run at another N reuses the compiled chain: no compilation per data size
    again = fit_nuts(x[:205], y[:205], warm=warm.warm_state, summary="median", **short)
    assert _numpy_chain._cache_size() == compiled
    median = np.median(np.exp(again.diagnostics.samples), axis=0)
    np.testing.assert_allclose(np.exp(again.hyper.log_array()), median, rtol=1e-12)


def test_no_data_samples_the_prior():
    fit = fit_nuts(np.zeros((0, 2)), np.zeros(0), seed=1, **SETTINGS)
    samples = fit.diagnostics.samples
    assert samples.shape == (60, 3) and np.all(np.isfinite(samples))
    # prior: θ ~ Normal(μ, σ) with σ = (0.5, 0.2, 0.3); 60 correlated samples, 4-sigma band
    ess = np.maximum(fit.diagnostics.ess, 10.0)
    se = np.array([0.5, 0.2, 0.3]) / np.sqrt(ess)
    assert np.all(np.abs(samples.mean(axis=0) - PRIOR_MU) < 4 * se)


def test_precompile_leaves_nothing_to_compile(data):
    x, y = data
    precompile_nuts(**CHAIN)
    compiled = _numpy_chain._cache_size()
    cold = fit_nuts(x[:30], y[:30], **SETTINGS)
    fit_nuts(x[:40], y[:40], warm=cold.warm_state, **SETTINGS)
    assert _numpy_chain._cache_size() == compiled


def test_subsampling_and_argument_checks(data):
    np.testing.assert_array_equal(subsample_indices(5, None), np.arange(5))
    np.testing.assert_array_equal(subsample_indices(5, 10), np.arange(5))
    idx = subsample_indices(1000, 100)
    assert len(idx) == 100 and idx[0] == 0 and idx[-1] == 999 and np.all(np.diff(idx) > 0)
    x, y = data
    with pytest.raises(ValueError, match="summary"):
        fit_nuts(x[:5], y[:5], summary="mode")
    with pytest.raises(ValueError, match="num_samples"):
        fit_nuts(x[:5], y[:5], num_samples=0)
    with pytest.raises(ValueError, match="potential"):
        fit_nuts(x[:5], y[:5], potential="torch")
    with pytest.raises(ValueError, match="subset"):
        fit_nuts(x[:5], y[:5], subset="random")
    with pytest.raises(ValueError, match="pool_lag"):
        fit_nuts(x[:5], y[:5], pool_lag=1.0)


def test_spread_subset_covers_the_ground_an_even_subsample_misses():
    """900 observations crowded on one strip and 100 over the rest: 60 farthest points reach
    every observation closer than 60 evenly spaced in time do, and keep the first one."""
    rng = np.random.default_rng(2)
    crowded = np.column_stack([rng.uniform(0.0, 1.0, 900), rng.uniform(0.0, 0.05, 900)])
    x = np.vstack([crowded, rng.random((100, 2))])
    spread, even = spread_indices(x, 60), subsample_indices(len(x), 60)
    assert len(spread) == 60 and spread[0] == 0 and np.all(np.diff(spread) > 0)

    def reach(idx: np.ndarray) -> float:  # the farthest any observation is from the subset
        return float(np.max(np.min(np.linalg.norm(x[:, None] - x[idx][None], axis=2), axis=1)))

    assert reach(spread) < 0.5 * reach(even)
    np.testing.assert_array_equal(spread_indices(x[:50], 60), np.arange(50))
    np.testing.assert_array_equal(spread_indices(x, None), np.arange(len(x)))


def test_warm_runs_pool_recent_samples_and_hold_a_close_estimate(data, cold):
    """A warm run's estimate summarises its samples and those of the runs that saw at least
    (1 − pool_lag) of its observations; within hold_tol of the last estimate, it is returned."""
    x, y = data
    chain = dict(**{**CHAIN, "num_samples": 20}, max_points=None)  # short warm runs: the pooling's arithmetic
    warm = fit_nuts(x[:205], y[:205], warm=cold.warm_state, pool_lag=0.2, hold_tol=0.0, **chain)
    d = warm.diagnostics
    assert d.pooled == 80 and not d.held  # 60 of the cold run's at N = 200 >= 0.8 x 205, 20 own
    pool = np.concatenate([cold.diagnostics.samples, d.samples])
    np.testing.assert_allclose(warm.hyper.log_array(), np.log(np.exp(pool).mean(axis=0)), rtol=1e-12)
    np.testing.assert_array_equal(warm.warm_state.pool_n, [200] * 60 + [205] * 20)
    capped = fit_nuts(x[:205], y[:205], warm=cold.warm_state, pool_lag=0.2, pool_max=50, **chain)
    assert capped.diagnostics.pooled == 50
    # the cold run's samples are too old for a run on 210 points with pool_lag 0.02
    fresh = fit_nuts(x, y, warm=cold.warm_state, pool_lag=0.02, hold_tol=0.0, **chain)
    assert fresh.diagnostics.pooled == 20
    held = fit_nuts(x, y, warm=warm.warm_state, pool_lag=0.2, hold_tol=10.0, **chain)
    assert held.diagnostics.held and held.hyper == warm.hyper
    assert held.warm_state.hyper == warm.hyper and held.warm_state.refits == 3
    moved = fit_nuts(x, y, warm=warm.warm_state, pool_lag=0.2, hold_tol=1e-9, **chain)
    assert not moved.diagnostics.held and moved.hyper != warm.hyper


def test_the_defaults_fit_a_bounded_subset_with_short_pooled_warm_runs(data):
    """What ``gp.hyper.method: nuts`` flies: 150 points even in time, 8 samples a warm run and no
    burn-in, the estimate over the samples of the runs that saw at least 80 % of the points."""
    x, y = data
    first = fit_nuts(x[:200], y[:200], seed=1, num_warmup=CHAIN["num_warmup"])  # a shorter cold adaptation
    assert first.diagnostics.n_points == 150 and first.diagnostics.num_samples == 8
    second = fit_nuts(x, y, warm=first.warm_state)
    d = second.diagnostics
    assert d.warm and d.num_warmup == 0 and d.n_points == 150 and d.pooled == 16
    assert np.all(np.isfinite(second.hyper.log_array()))
    pool = np.concatenate([first.diagnostics.samples, d.samples])
    pooled = np.log(np.exp(pool).mean(axis=0))
    if d.held:  # the pooled mean within 5 % of the first estimate in each parameter
        assert second.hyper == first.hyper
        assert np.all(np.abs(pooled - first.hyper.log_array()) <= np.log1p(0.05))
    else:
        np.testing.assert_allclose(second.hyper.log_array(), pooled, rtol=1e-12)
