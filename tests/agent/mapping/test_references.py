"""The numpy fast paths of the paper's equations against their single jax references.

Each equation has one reference implementation in ``jax.numpy``:

- the Matérn 3/2 kernel (eq. 2): ``kernel.matern32``;
- the hyperparameter prior density (eqs. 4-6): ``priors.LogNormalPrior.log_pdf`` / ``priors.log_prior``;
- the log posterior (log marginal likelihood + log prior): ``hyper.masked_log_marginal_likelihood``,
  ``hyper.masked_log_posterior`` and ``hyper.log_density_log_params`` (with the Jacobian ``Σθ``).

The fast paths checked here: ``kernel.matern32_np``, ``objective.LogDensity`` (value, gradient,
Hessian, and its ``prior``) and ``gp.GPMap.log_marginal_likelihood``. Inputs are random, of
several sizes, with and without per-point noise scales; all jax evaluations pad to one size so
each jitted function compiles once or twice.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agent.mapping import kernel
from agent.mapping.gp import GPMap, Hyperparameters
from agent.mapping.hyper import log_density_log_params, masked_log_marginal_likelihood, padded_noise_scale
from agent.mapping.kernel import matern32, matern32_np, pad_points
from agent.mapping.objective import LogDensity
from agent.mapping.precision import float64
from agent.mapping.priors import PRIOR_MU, PRIOR_SIGMA, PRIORS, log_prior

JITTER = 1e-6
PAD = 32  # every data set below has at most this many points
SIZES = (1, 3, 11, 26)


def random_theta(rng: np.random.Generator) -> np.ndarray:
    """``θ = log(σf², ℓ, σn²)`` within two prior standard deviations of the prior medians."""
    return PRIOR_MU + PRIOR_SIGMA * rng.uniform(-2.0, 2.0, 3)


def random_data(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    x = rng.random((n, 2))
    if n > 3:
        x[1] = x[0] + 1e-4  # a near-duplicate location
    return x, rng.uniform(0.1, 2.0) * rng.standard_normal(n)


def assert_close_scaled(actual: np.ndarray, desired: np.ndarray, rel: float) -> None:
    """Entrywise within ``rel`` of the largest magnitude in ``desired`` (at least 1)."""
    scale = max(1.0, float(np.max(np.abs(desired))))
    np.testing.assert_allclose(actual, desired, rtol=rel, atol=rel * scale)


def test_matern32_np_matches_the_reference(monkeypatch: pytest.MonkeyPatch) -> None:
    """``kernel.matern32_np`` mirrors ``kernel.matern32``: random points and hyperparameters,
    several shapes (empty, one point, coincident points, several row blocks, an ``out`` buffer)."""
    rng = np.random.default_rng(20)
    monkeypatch.setattr(kernel, "_BLOCK_ELEMENTS", 256)  # many row blocks even on small inputs
    with float64():
        reference = jax.jit(matern32)  # of all the points (one compilation), then sliced
        for n, m in ((0, 4), (4, 0), (1, 1), (7, 9), (40, 33), (120, 5)):
            a_all, b_all = rng.random((120, 2)), rng.random((40, 2))
            b_all[0] = a_all[max(n - 1, 0)]  # r = 0
            a, b = a_all[:n], b_all[:m]
            sf2, ell = np.exp(random_theta(rng)[:2])
            ref = np.asarray(reference(a_all, b_all, sf2, ell))[:n, :m]
            assert ref.dtype == np.float64 and ref.shape == (n, m)
            np.testing.assert_allclose(matern32_np(a, b, sf2, ell), ref, rtol=1e-12, atol=0.0)
            out = np.full((n, m), np.nan)
            assert matern32_np(a, b, sf2, ell, out=out) is out
            np.testing.assert_allclose(out, ref, rtol=1e-12, atol=0.0)


@pytest.mark.parametrize("noisy", [False, True], ids=["unit-noise", "noise-scales"])
def test_log_density_matches_the_reference(noisy: bool) -> None:
    """``objective.LogDensity.evaluate`` mirrors ``hyper.log_density_log_params``: value, gradient
    and Hessian against jax autodiff of the reference, on random data of several sizes and random
    hyperparameters, with unit noise scales (the reference's default ``r_pad = 1``) or random
    per-point ones."""
    rng = np.random.default_rng(21 + noisy)
    with float64():
        value_and_grad = jax.jit(jax.value_and_grad(log_density_log_params))
        hessian = jax.jit(jax.hessian(log_density_log_params))
        for n in SIZES:
            x, y = random_data(rng, n)
            r = rng.uniform(1.0, 5.0, n) if noisy else None
            xp, yp, mask = pad_points(x, y, PAD)
            extra = (padded_noise_scale(r, n, PAD),) if noisy else ()
            density = LogDensity(x, y, jitter=JITTER, noise_scale=r)
            for _ in range(3):
                theta = random_theta(rng)
                t = jnp.asarray(theta)
                ref_value, ref_grad = value_and_grad(t, xp, yp, mask, JITTER, *extra)
                ref_hess = np.asarray(hessian(t, xp, yp, mask, JITTER, *extra))
                value, grad, hess = density.evaluate(theta, hessian=True)
                assert hess is not None
                assert value == pytest.approx(float(ref_value), rel=1e-12)
                assert_close_scaled(grad, np.asarray(ref_grad), 1e-10)
                assert_close_scaled(hess, ref_hess, 1e-10)
                v2, g2 = density.value_and_grad(theta)
                assert v2 == value
                np.testing.assert_array_equal(g2, grad)


def test_log_density_prior_matches_the_reference() -> None:
    """``objective.LogDensity.prior`` (and ``evaluate`` with no data) mirrors
    ``priors.log_prior(θ) + Σθ``: value, gradient and Hessian, on random ``θ`` also far outside
    the fits' box; ``priors.log_prior`` itself is the sum of ``LogNormalPrior.log_pdf``."""
    rng = np.random.default_rng(23)
    empty = LogDensity(np.zeros((0, 2)), np.zeros(0), jitter=JITTER)
    with float64():
        reference = jax.jit(lambda t: log_prior(t) + jnp.sum(t))
        ref_grad = jax.jit(jax.grad(lambda t: log_prior(t) + jnp.sum(t)))
        ref_hess = jax.jit(jax.hessian(lambda t: log_prior(t) + jnp.sum(t)))
        for scale in (0.5, 2.0, 15.0):
            for _ in range(4):
                theta = PRIOR_MU + scale * PRIOR_SIGMA * rng.standard_normal(3)
                t = jnp.asarray(theta)
                value, grad, hess = empty.prior(theta)
                assert value == pytest.approx(float(reference(t)), rel=1e-13, abs=1e-13)
                np.testing.assert_allclose(grad, np.asarray(ref_grad(t)), rtol=1e-12, atol=1e-12)
                np.testing.assert_allclose(hess, np.asarray(ref_hess(t)), rtol=1e-12, atol=1e-12)
                e_value, e_grad, e_hess = empty.evaluate(theta, hessian=True)
                assert (e_value, e_hess is not None) == (value, True)
                np.testing.assert_array_equal(e_grad, grad)
                v = np.exp(theta)
                by_prior = sum(float(p.log_pdf(jnp.asarray(vi))) for p, vi in zip(PRIORS, v))
                assert float(log_prior(t)) == pytest.approx(by_prior, rel=1e-14, abs=1e-14)
    median = Hyperparameters.prior_median()
    np.testing.assert_allclose(median.log_array(), [p.mu for p in PRIORS], rtol=0.0, atol=1e-15)


@pytest.mark.parametrize("noisy", [False, True], ids=["unit-noise", "noise-scales"])
def test_gp_log_marginal_likelihood_matches_the_reference(noisy: bool) -> None:
    """``gp.GPMap.log_marginal_likelihood`` (from the map's factor, built by incremental adds)
    mirrors ``hyper.masked_log_marginal_likelihood`` at the map's jitter, on random data of
    several sizes, with unit or random per-point noise scales."""
    rng = np.random.default_rng(24 + noisy)
    grid = rng.random((16, 2))
    with float64():
        lml = jax.jit(masked_log_marginal_likelihood)
        for n in SIZES:
            x, y = random_data(rng, n)
            r = rng.uniform(1.0, 5.0, n) if noisy else None
            theta = random_theta(rng)
            gp = GPMap.create(grid, Hyperparameters.from_log_array(theta))
            half = n // 2
            gp = gp.add(x[:half], y[:half], None if r is None else r[:half])
            gp = gp.add(x[half:], y[half:], None if r is None else r[half:])
            xp, yp, mask = pad_points(x, y, PAD)
            ref = lml(jnp.asarray(theta), xp, yp, mask, gp.jitter, padded_noise_scale(r, n, PAD))
            assert gp.log_marginal_likelihood == pytest.approx(float(ref), rel=1e-10)
