"""Hyperparameters of the GP: the paper's priors, the log posterior, and its mode (MAP) by L-BFGS.

Priors (the paper's eqs. 4-6), each a LogNormal of the variable itself, in unit coordinates:

    σf² ~ LogNormal(0, 0.5),   ℓ ~ LogNormal(log 0.05, 0.2),   σn² ~ LogNormal(−3, 0.3)

Two densities are used, and kept apart by name:

- ``log_posterior(X, y, hyper)`` is
  ``log p(y | X, σf², ℓ, σn²) + log p(σf²) + log p(ℓ) + log p(σn²)``: the (unnormalised)
  posterior density *of the variables*, with no Jacobian.
- ``log_density_log_params(θ, ...)`` is the density of ``θ = (log σf², log ℓ, log σn²)``: the same
  plus the log-Jacobian ``Σθ``. This is what NUTS samples (it works in log space) and what
  ``fit_map`` maximises, so the MAP estimate is the posterior mode in log-parameter space. With
  no data it is exactly the prior median (1, 0.05, e⁻³), the same point ``Hyperparameters.
  prior_median`` and an empty map use. (Without the Jacobian the no-data mode would be
  ``exp(μ − σ²)``: σf² = 0.78, ℓ = 0.048, σn² = 0.046.)

The likelihood is computed on data padded to a size bucket (``kernel.bucket_size``) with masked
points that leave it unchanged, and ``jax.jit`` compiles it once per bucket. L-BFGS-B searches
within ±10 prior standard deviations of each prior median (in log space), which keeps every
evaluation finite and excludes only ~1e-23 of each prior's mass.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from scipy.linalg import lapack
from scipy.optimize import minimize
from scipy.spatial.distance import cdist

from agent.mapping.gp import DEFAULT_JITTER, GPInputError, Hyperparameters
from agent.mapping.kernel import SQRT3, bucket_size, masked_gram, pad_points

_LOG_2PI = math.log(2.0 * math.pi)
_BOUND_SIGMAS = 10.0
Backend = Literal["jax", "numpy"]
_REJECTED = 1e30  # objective value reported where the density is not finite


@dataclass(frozen=True)
class LogNormalPrior:
    """``v ~ LogNormal(mu, sigma)``: ``log v ~ Normal(mu, sigma)``."""

    mu: float
    sigma: float

    def log_pdf(self, v: jax.Array | float) -> jax.Array:
        """Log density of the variable ``v > 0`` itself (includes the ``−log v`` term)."""
        log_v = jnp.log(v)
        return (-log_v - math.log(self.sigma) - 0.5 * _LOG_2PI
                - 0.5 * ((log_v - self.mu) / self.sigma) ** 2)

    @property
    def median(self) -> float:
        return math.exp(self.mu)


SIGNAL_VAR_PRIOR = LogNormalPrior(0.0, 0.5)
LENGTHSCALE_PRIOR = LogNormalPrior(math.log(0.05), 0.2)
NOISE_VAR_PRIOR = LogNormalPrior(-3.0, 0.3)
PRIORS = (SIGNAL_VAR_PRIOR, LENGTHSCALE_PRIOR, NOISE_VAR_PRIOR)  # order of Hyperparameters.log_array
LOG_BOUNDS = tuple((p.mu - _BOUND_SIGMAS * p.sigma, p.mu + _BOUND_SIGMAS * p.sigma) for p in PRIORS)


def masked_log_marginal_likelihood(
    theta: jax.Array, x_pad: jax.Array, y_pad: jax.Array, mask: jax.Array, jitter: float
) -> jax.Array:
    """``log N(y | 0, K_M32 + (σn² + jitter) I)`` over the points where ``mask`` is 1.

    ``theta`` is ``(log σf², log ℓ, log σn²)``; ``x_pad (P, 2)``, ``y_pad (P,)`` (zero on padding),
    ``mask (P,)`` of 0/1. Padded points contribute exactly nothing. NaN if K is not PD.
    """
    sf2, ell, sn2 = jnp.exp(theta[0]), jnp.exp(theta[1]), jnp.exp(theta[2])
    k = masked_gram(x_pad, mask, sf2, ell, sn2 + jitter)
    chol = jnp.linalg.cholesky(k)
    alpha = jax.scipy.linalg.solve_triangular(chol, y_pad * mask, lower=True)
    n = jnp.sum(mask)
    return -0.5 * alpha @ alpha - jnp.sum(jnp.log(jnp.diagonal(chol))) - 0.5 * n * _LOG_2PI


def log_prior(theta: jax.Array) -> jax.Array:
    """``Σ log p(v)`` of the variables ``v = exp(theta)`` (density of the variables, no Jacobian)."""
    v = jnp.exp(theta)
    return PRIORS[0].log_pdf(v[0]) + PRIORS[1].log_pdf(v[1]) + PRIORS[2].log_pdf(v[2])


def log_density_log_params(
    theta: jax.Array, x_pad: jax.Array, y_pad: jax.Array, mask: jax.Array, jitter: float
) -> jax.Array:
    """Unnormalised log posterior density of ``theta = log v``: likelihood + prior + ``Σθ`` (Jacobian)."""
    return (masked_log_marginal_likelihood(theta, x_pad, y_pad, mask, jitter)
            + log_prior(theta) + jnp.sum(theta))


@jax.jit
def _log_posterior_vars(theta, x_pad, y_pad, mask, jitter):
    return masked_log_marginal_likelihood(theta, x_pad, y_pad, mask, jitter) + log_prior(theta)


@jax.jit
def _neg_density_and_grad(theta, x_pad, y_pad, mask, jitter):
    return jax.value_and_grad(lambda t: -log_density_log_params(t, x_pad, y_pad, mask, jitter))(theta)


_PRIOR_MU = np.array([p.mu for p in PRIORS])
_PRIOR_SIGMA = np.array([p.sigma for p in PRIORS])


def neg_density_and_grad_numpy(
    theta: np.ndarray, x: np.ndarray, y: np.ndarray, jitter: float
) -> tuple[float, np.ndarray]:
    """``−log_density_log_params`` and its gradient ``(3,)`` on unpadded data, with LAPACK.

    The same function as the jax one, in closed form: with ``W = α α^T − K⁻¹`` (``α = K⁻¹ y``),
    ``∂ log p(y)/∂θ_j = ½ Σ W ⊙ ∂K/∂θ_j``, where ``∂K/∂log σf² = K_M32``,
    ``∂K/∂log ℓ = σf² s² e^{−s}`` (``s = √3 r/ℓ``) and ``∂K/∂log σn² = σn² I``; the prior and
    the Jacobian add ``−(θ − μ)/σ²``. Returns ``(inf, 0)`` if K is not positive definite.
    """
    z = (theta - _PRIOR_MU) / _PRIOR_SIGMA
    log_prior_theta = float(np.sum(-np.log(_PRIOR_SIGMA) - 0.5 * _LOG_2PI - 0.5 * z * z))
    grad_prior = -z / _PRIOR_SIGMA
    if len(y) == 0:
        return -log_prior_theta, -grad_prior
    with np.errstate(over="ignore", invalid="ignore"):
        lml, grad_lml = _lml_and_grad_numpy(theta, x, y, jitter)
    if not (np.isfinite(lml) and np.all(np.isfinite(grad_lml))):
        return np.inf, np.zeros(3)
    return -(lml + log_prior_theta), -(grad_lml + grad_prior)


def _lml_and_grad_numpy(
    theta: np.ndarray, x: np.ndarray, y: np.ndarray, jitter: float
) -> tuple[float, np.ndarray]:
    sf2, ell, sn2 = np.exp(theta)
    s = cdist(x, x)
    s *= SQRT3 / ell
    e = np.exp(-s)
    k_f = sf2 * (1.0 + s) * e
    k = k_f.copy()
    k[np.diag_indices_from(k)] += sn2 + jitter
    chol, info = lapack.dpotrf(k, lower=1, clean=1)
    if info != 0:
        return -np.inf, np.zeros(3)
    alpha, _ = lapack.dpotrs(chol, y, lower=1)
    k_inv, info = lapack.dpotri(chol, lower=1)
    if info != 0:
        return -np.inf, np.zeros(3)
    k_inv = np.tril(k_inv) + np.tril(k_inv, -1).T
    w = np.outer(alpha, alpha)
    w -= k_inv
    lml = -0.5 * y @ alpha - np.sum(np.log(np.diagonal(chol))) - 0.5 * len(y) * _LOG_2PI
    e *= s
    e *= s
    grad_lml = 0.5 * np.array([np.vdot(w, k_f), sf2 * np.vdot(w, e), sn2 * np.trace(w)])
    return float(lml), grad_lml


def _padded(x_unit: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x = np.asarray(x_unit, dtype=np.float64)
    yv = np.asarray(y, dtype=np.float64).reshape(-1)
    if x.ndim != 2 or x.shape[1] != 2 or yv.shape != (x.shape[0],):
        raise GPInputError(f"expected X_unit (n, 2) and y (n,), got {x.shape} and {np.shape(y)}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(yv))):
        raise GPInputError("expected finite X_unit and y, found non-finite values")
    return pad_points(x, yv, bucket_size(x.shape[0]))


def log_posterior(
    X_unit: np.ndarray, y: np.ndarray, hyper: Hyperparameters, *, jitter: float = DEFAULT_JITTER
) -> float:
    """``log p(y | X, θ) + log p(σf²) + log p(ℓ) + log p(σn²)``: density of the variables.

    No Jacobian term (see ``log_density_log_params`` for the log-space density).

    ``X_unit (n, 2)`` in unit coordinates, ``y (n,)``. With ``n = 0`` it is the log prior.
    """
    x_pad, y_pad, mask = _padded(X_unit, y)
    return float(_log_posterior_vars(jnp.asarray(hyper.log_array()), x_pad, y_pad, mask, jitter))


@dataclass(frozen=True)
class MapFit:
    """The result of ``fit_map_result``: the estimate and how the optimiser got there."""

    hyper: Hyperparameters
    log_density: float  # log_density_log_params at the estimate (log-space density, with Jacobian)
    n_iter: int
    n_eval: int
    converged: bool
    fell_back: bool  # True if the optimiser failed and the start point was returned


def fit_map_result(
    X_unit: np.ndarray,
    y: np.ndarray,
    *,
    init: Hyperparameters | None = None,
    max_iter: int = 100,
    jitter: float = DEFAULT_JITTER,
    backend: Backend = "jax",
) -> MapFit:
    """``fit_map`` with diagnostics; see ``fit_map``."""
    if backend not in ("jax", "numpy"):
        raise ValueError(f"expected backend 'jax' or 'numpy', got {backend!r}")
    x_pad, y_pad, mask = _padded(X_unit, y)
    n = int(mask.sum())
    median = Hyperparameters.prior_median()
    if n == 0:
        theta = median.log_array()
        value = float(log_prior(jnp.asarray(theta)) + theta.sum())
        return MapFit(median, value, 0, 0, True, False)
    lo, hi = np.array(LOG_BOUNDS).T
    start = init or median
    theta0 = np.clip(start.log_array(), lo, hi)
    evals = [0]

    def objective(theta: np.ndarray) -> tuple[float, np.ndarray]:
        evals[0] += 1
        if backend == "jax":
            value, grad = _neg_density_and_grad(jnp.asarray(theta), x_pad, y_pad, mask, float(jitter))
        else:
            value, grad = neg_density_and_grad_numpy(theta, x_pad[:n], y_pad[:n], float(jitter))
        value, grad = float(value), np.asarray(grad, dtype=np.float64)
        if not (np.isfinite(value) and np.all(np.isfinite(grad))):
            return _REJECTED, np.zeros(3)  # the line search backs off from here
        return value, grad

    start_value, _ = objective(theta0)
    best, best_value, res = theta0, start_value, None
    try:
        res = minimize(objective, theta0, jac=True, method="L-BFGS-B",
                       bounds=list(zip(lo, hi)), options={"maxiter": int(max_iter)})
        if np.all(np.isfinite(res.x)) and res.fun < _REJECTED and res.fun <= start_value:
            best, best_value = np.asarray(res.x), float(res.fun)
    except (ValueError, FloatingPointError, np.linalg.LinAlgError):
        res = None
    fell_back = best is theta0
    return MapFit(
        hyper=start if fell_back else Hyperparameters.from_log_array(best),
        log_density=-best_value,
        n_iter=int(res.nit) if res is not None else 0,
        n_eval=evals[0],
        converged=bool(res is not None and res.success),
        fell_back=fell_back,
    )


def fit_map(
    X_unit: np.ndarray,
    y: np.ndarray,
    *,
    init: Hyperparameters | None = None,
    max_iter: int = 100,
    jitter: float = DEFAULT_JITTER,
    backend: Backend = "jax",
) -> Hyperparameters:
    """Posterior mode of the hyperparameters in log space, by L-BFGS-B.

    ``X_unit (n, 2)`` in unit coordinates, ``y (n,)``. Starts at ``init`` (default: the prior
    median); ``n = 0`` gives the prior median. ``backend="jax"`` evaluates the objective with
    ``jax.value_and_grad`` of ``log_density_log_params``, jitted per padded size bucket;
    ``"numpy"`` uses the closed-form gradient with LAPACK (same function, 3-5x faster on a
    2-core CPU at N = 500-1000, no compilation). Never NaN: if the optimiser fails or ends worse
    than where it started, the start point is returned.
    """
    return fit_map_result(X_unit, y, init=init, max_iter=max_iter, jitter=jitter,
                          backend=backend).hyper
