"""Hyperparameter posterior and MAP fit against scipy references and data from a known GP."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from agent.mapping.gp import GPInputError, Hyperparameters
from agent.mapping.hyper import (
    LOG_BOUNDS,
    fit_map,
    fit_map_result,
    log_density_log_params,
    log_posterior,
    masked_log_marginal_likelihood,
)
from agent.mapping.kernel import matern32_np, pad_points
from agent.mapping.objective import LogDensity
from agent.mapping.precision import in_float64

JITTER = 1e-6


def log_posterior_ref(x, y, h: Hyperparameters) -> float:
    """scipy: multivariate normal likelihood plus the three LogNormal prior densities."""
    k = matern32_np(x, x, h.signal_var, h.lengthscale) + (h.noise_var + JITTER) * np.eye(len(x))
    lml = stats.multivariate_normal(mean=np.zeros(len(x)), cov=k).logpdf(y) if len(x) else 0.0
    priors = (
        stats.lognorm(s=0.5, scale=1.0).logpdf(h.signal_var)
        + stats.lognorm(s=0.2, scale=0.05).logpdf(h.lengthscale)
        + stats.lognorm(s=0.3, scale=np.exp(-3.0)).logpdf(h.noise_var)
    )
    return float(lml + priors)


def sample_gp(truth: Hyperparameters, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.random((n, 2))
    k = matern32_np(x, x, truth.signal_var, truth.lengthscale) + truth.noise_var * np.eye(n)
    return x, np.linalg.cholesky(k) @ rng.standard_normal(n)


@pytest.fixture(scope="module")
def small():
    rng = np.random.default_rng(11)
    x = rng.random((20, 2))
    x[3] = x[4]  # a duplicate location
    return x, np.cos(5 * x[:, 0]) + 0.1 * rng.standard_normal(20)


def test_log_posterior_matches_scipy(small):
    x, y = small
    for h in (Hyperparameters.prior_median(), Hyperparameters(0.4, 0.11, 0.02)):
        assert log_posterior(x, y, h) == pytest.approx(log_posterior_ref(x, y, h), rel=1e-10)
    h = Hyperparameters(0.7, 0.08, 0.03)
    assert log_posterior(x[:0], y[:0], h) == pytest.approx(log_posterior_ref(x[:0], y[:0], h))


@in_float64  # the direct jax calls
def test_padding_does_not_change_the_objective(small):
    x, y = small
    theta = jnp.asarray(np.log([0.6, 0.09, 0.04]))
    grad = jax.jit(jax.value_and_grad(log_density_log_params))
    lml_fn = jax.jit(masked_log_marginal_likelihood)
    values = []
    for size in (20, 24, 48):
        xp, yp, mask = pad_points(x, y, size)
        xp[20:] = 0.5  # padded locations, even duplicated ones, must not matter
        yp[20:] = 0.0
        lml = float(lml_fn(theta, xp, yp, mask, JITTER))
        values.append((lml, *map(np.asarray, grad(theta, xp, yp, mask, JITTER))))
    ref = log_posterior_ref(x, y, Hyperparameters.from_log_array(np.asarray(theta)))
    prior = log_posterior_ref(x[:0], y[:0], Hyperparameters.from_log_array(np.asarray(theta)))
    for lml, dens, g in values:
        assert lml == pytest.approx(ref - prior, rel=1e-11)
        assert dens == pytest.approx(ref + float(np.sum(theta)), rel=1e-11)
        np.testing.assert_allclose(g, values[0][2], rtol=1e-9)


@in_float64  # the direct jax calls
def test_numpy_objective_equals_jax_autodiff(small):
    """Value, gradient and Hessian of LogDensity against jax autodiff of the padded density."""
    x, y = small
    xp, yp, mask = pad_points(x, y, 32)
    density = LogDensity(x, y, jitter=JITTER)
    value_and_grad = jax.jit(jax.value_and_grad(log_density_log_params))  # one compile, not op by op
    hessian = jax.jit(jax.hessian(log_density_log_params))
    for theta in (np.log([0.6, 0.09, 0.04]), np.log([2.0, 0.03, 0.2]), np.log([0.05, 0.2, 0.005])):
        t = jnp.asarray(theta)
        value, grad = value_and_grad(t, xp, yp, mask, JITTER)
        hess = hessian(t, xp, yp, mask, JITTER)
        nvalue, ngrad, nhess = density.evaluate(theta, hessian=True)
        assert nvalue == pytest.approx(float(value), rel=1e-11)
        np.testing.assert_allclose(ngrad, np.asarray(grad), rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(nhess, np.asarray(hess), rtol=1e-7, atol=1e-8)
        np.testing.assert_array_equal(nhess, nhess.T)
        assert density.value_and_grad(theta)[0] == nvalue
    # three identical locations, no jitter and a vanishing noise variance: K is singular, and
    # the density reports -inf, not NaN
    dup = LogDensity(np.zeros((3, 2)), np.ones(3), jitter=0.0)
    value, grad, hess = dup.evaluate(np.array([0.0, np.log(0.05), -80.0]), hessian=True)
    assert value == -np.inf and np.all(grad == 0) and np.all(hess == 0)


@in_float64  # the direct jax calls
def test_per_observation_noise_matches_scipy_and_jax_autodiff(small):
    """With noise scales r (noise variance σn²·r_i), the closed-form density, gradient and
    Hessian match jax autodiff, and the value matches scipy with that diagonal."""
    x, y = small
    r = np.linspace(1.0, 9.0, len(y))
    xp, yp, mask = pad_points(x, y, 32)
    r_pad = np.ones(32)
    r_pad[: len(y)] = r
    density = LogDensity(x, y, jitter=JITTER, noise_scale=r)
    value_and_grad = jax.jit(jax.value_and_grad(log_density_log_params))
    hessian = jax.jit(jax.hessian(log_density_log_params))
    for theta in (np.log([0.6, 0.09, 0.04]), np.log([2.0, 0.03, 0.2])):
        t = jnp.asarray(theta)
        value, grad = value_and_grad(t, xp, yp, mask, JITTER, r_pad)
        hess = hessian(t, xp, yp, mask, JITTER, r_pad)
        nvalue, ngrad, nhess = density.evaluate(theta, hessian=True)
        assert nvalue == pytest.approx(float(value), rel=1e-11)
        np.testing.assert_allclose(ngrad, np.asarray(grad), rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(nhess, np.asarray(hess), rtol=1e-7, atol=1e-8)
        h = Hyperparameters.from_log_array(theta)
        k = matern32_np(x, x, h.signal_var, h.lengthscale) + np.diag(h.noise_var * r + JITTER)
        ref = stats.multivariate_normal(mean=np.zeros(len(x)), cov=k).logpdf(y)
        prior = log_posterior_ref(x[:0], y[:0], h)
        assert log_posterior(x, y, h, noise_scale=r) == pytest.approx(ref + prior, rel=1e-10)
    # noisier observations pull the fitted noise variance down: σn² is the scale of the quietest
    quiet = fit_map(x, y)
    assert fit_map(x, y, noise_scale=4.0 * np.ones(len(y))).noise_var < quiet.noise_var
    assert fit_map(x, y, noise_scale=r, backend="jax").noise_var == pytest.approx(
        fit_map(x, y, noise_scale=r).noise_var, rel=1e-3
    )


def test_no_data_gives_the_prior_median():
    h = fit_map(np.zeros((0, 2)), np.zeros(0), init=Hyperparameters(2.0, 0.2, 0.1))
    assert h == Hyperparameters.prior_median()
    # the prior median is the mode of the log-space prior the fit maximises
    _, grad = LogDensity(np.zeros((0, 2)), np.zeros(0), jitter=JITTER).value_and_grad(h.log_array())
    np.testing.assert_allclose(grad, 0.0, atol=1e-12)


def test_fit_map_recovers_known_hyperparameters():
    """Data from a Matérn 3/2 GP with known hyperparameters away from the prior median.

    Tolerances: lengthscale within 30 %, signal variance within 40 %, noise variance within a
    factor 2 (the prior, centred on e⁻³ ≈ 0.05, pulls it up at this N); and the fit must have
    moved the lengthscale from the prior median (0.05) towards the truth (0.08).
    """
    truth = Hyperparameters(signal_var=0.5, lengthscale=0.08, noise_var=0.02)
    x, y = sample_gp(truth, 300, seed=0)
    fit = fit_map_result(x, y, backend="jax")
    h = fit.hyper
    assert fit.converged and not fit.fell_back
    assert abs(h.lengthscale / truth.lengthscale - 1) < 0.3
    assert abs(np.log(h.lengthscale / truth.lengthscale)) < abs(np.log(0.05 / truth.lengthscale)) / 2
    assert abs(h.signal_var / truth.signal_var - 1) < 0.4
    assert 0.5 < h.noise_var / truth.noise_var < 2.0
    # the mode: better than the truth and the prior median under the objective it maximises
    assert log_posterior(x, y, h) + np.sum(h.log_array()) >= log_posterior(x, y, truth) + np.sum(truth.log_array())
    assert log_posterior(x, y, h) > log_posterior(x, y, Hyperparameters.prior_median())
    # the numpy backend (Newton, the default) finds the same optimum, with a Laplace covariance
    newton = fit_map_result(x, y)
    assert newton.converged and not newton.fell_back and newton.n_eval <= 12
    np.testing.assert_allclose(newton.hyper.log_array(), h.log_array(), atol=1e-4)
    assert newton.log_density >= fit.log_density - 1e-6
    _, grad = LogDensity(x, y, jitter=JITTER).value_and_grad(newton.hyper.log_array())
    np.testing.assert_allclose(grad, 0.0, atol=1e-3)
    assert newton.cov is not None and np.all(np.linalg.eigvalsh(newton.cov) > 0)
    # a warm start from the fit on 10 fewer points converges in a few evaluations
    prev = fit_map(x[:-10], y[:-10])
    warm = fit_map_result(x, y, init=prev)
    assert warm.converged and warm.n_eval <= 4
    np.testing.assert_allclose(warm.hyper.log_array(), newton.hyper.log_array(), atol=1e-4)


def test_degenerate_data_never_gives_nan(small):
    x, _ = small
    lo, hi = np.array(LOG_BOUNDS).T
    for y in (np.zeros(20), np.full(20, 0.3)):
        for backend in ("jax", "numpy"):
            h = fit_map(x, y, backend=backend)
            theta = h.log_array()
            assert np.all(np.isfinite(theta))
            assert np.all(theta >= lo - 1e-9) and np.all(theta <= hi + 1e-9)
    h_zero = fit_map(x, np.zeros(20))
    assert h_zero.signal_var < 1.0  # no signal: the variance shrinks below the prior median


def test_optimiser_failure_falls_back_to_init(small):
    x, _ = small
    init = Hyperparameters(0.9, 0.06, 0.04)
    huge = np.full(20, 1e160)  # finite, but yᵀK⁻¹y overflows: the objective is +inf everywhere
    fit = fit_map_result(x, huge, init=init, backend="numpy")
    assert fit.fell_back and fit.hyper == init
    with pytest.raises(GPInputError):
        fit_map(x, np.full(20, np.nan))
    with pytest.raises(ValueError, match="backend"):
        fit_map(x, huge, backend="torch")


def test_float32_hessian_product_at_large_n_leaves_the_estimate(monkeypatch) -> None:
    """From N = 256 on the Hessian's K⁻¹D product runs in float32: the Hessian moves by ~1e-6
    relative, the value and gradient not at all, and the MAP estimate stays put."""
    from agent.mapping import objective

    truth = Hyperparameters(signal_var=0.2, lengthscale=0.06, noise_var=0.02)
    x, y = sample_gp(truth, 300, seed=5)
    theta = np.log([0.25, 0.05, 0.03])
    f32 = LogDensity(x, y, jitter=JITTER).evaluate(theta, hessian=True)
    fit32 = fit_map_result(x, y)
    monkeypatch.setattr(objective, "_HESSIAN_F32_ABOVE", 10**9)
    f64 = LogDensity(x, y, jitter=JITTER).evaluate(theta, hessian=True)
    fit64 = fit_map_result(x, y)
    assert f32[0] == f64[0] and f32[2] is not None and f64[2] is not None
    np.testing.assert_array_equal(f32[1], f64[1])
    np.testing.assert_allclose(f32[2], f64[2], rtol=1e-5, atol=1e-6 * np.abs(f64[2]).max())
    assert not np.array_equal(f32[2], f64[2])  # the float32 product did run
    np.testing.assert_allclose(fit32.hyper.log_array(), fit64.hyper.log_array(), atol=1e-7)
