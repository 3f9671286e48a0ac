"""Hyperparameters of the GP: the paper's priors, the log posterior, and its mode (MAP).

Priors (the paper's eqs. 4-6, ``priors.PRIORS``), each a LogNormal of the variable itself, in
unit coordinates:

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

The jax functions here (``masked_log_marginal_likelihood``, ``masked_log_posterior``,
``log_density_log_params``, with ``priors.log_prior`` and ``kernel.masked_gram``) are the
reference implementation of the log posterior. They are computed on data padded to a size
bucket (``kernel.bucket_size``) with masked points that leave them unchanged, and ``jax.jit``
compiles them once per bucket, in float64 (``precision.float64``: ``log_posterior`` and
``fit_map_result`` enter it). ``objective.LogDensity`` is a fast path of
``log_density_log_params`` in closed form with LAPACK (value, gradient and Hessian), checked
against it by ``tests/agent/mapping/test_references.py``.

``fit_map`` finds the mode within ``priors.LOG_BOUNDS`` (±10 prior standard deviations). The
default ``backend="numpy"`` runs Newton's method with the exact Hessian (box-projected, with a
backtracking line search), which from the previous refit's estimate converges in 2-4
evaluations; ``backend="jax"`` runs L-BFGS-B on jax gradients (kept as the reference).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import minimize

from agent.mapping.gp import DEFAULT_JITTER, GPInputError, Hyperparameters
from agent.mapping.kernel import bucket_size, masked_gram, pad_points
from agent.mapping.objective import LogDensity
from agent.mapping.precision import in_float64
from agent.mapping.priors import (  # noqa: F401  (re-exported)
    LENGTHSCALE_PRIOR,
    LOG_2PI,
    LOG_BOUNDS,
    NOISE_VAR_PRIOR,
    PRIORS,
    SIGNAL_VAR_PRIOR,
    LogNormalPrior,
    log_prior,
)

Backend = Literal["jax", "numpy"]
_REJECTED = 1e30  # objective value reported where the density is not finite


def masked_log_marginal_likelihood(
    theta: jax.Array,
    x_pad: jax.Array,
    y_pad: jax.Array,
    mask: jax.Array,
    jitter: jax.Array | float,
    r_pad: jax.Array | float = 1.0,
) -> jax.Array:
    """``log N(y | 0, K_M32 + σn² R + jitter I)`` over the points where ``mask`` is 1.

    ``theta`` is ``(log σf², log ℓ, log σn²)``; ``x_pad (P, 2)``, ``y_pad (P,)`` (zero on padding),
    ``mask (P,)`` of 0/1, ``r_pad`` the noise scales ``(P,)`` (or 1 for all). Padded points
    contribute exactly nothing. NaN if K is not PD.
    """
    sf2, ell, sn2 = jnp.exp(theta[0]), jnp.exp(theta[1]), jnp.exp(theta[2])
    k = masked_gram(x_pad, mask, sf2, ell, sn2 * r_pad + jitter)
    chol = jnp.linalg.cholesky(k)
    alpha = jax.scipy.linalg.solve_triangular(chol, y_pad * mask, lower=True)
    n = jnp.sum(mask)
    return -0.5 * alpha @ alpha - jnp.sum(jnp.log(jnp.diagonal(chol))) - 0.5 * n * LOG_2PI


def masked_log_posterior(
    theta: jax.Array,
    x_pad: jax.Array,
    y_pad: jax.Array,
    mask: jax.Array,
    jitter: jax.Array | float,
    r_pad: jax.Array | float = 1.0,
) -> jax.Array:
    """Unnormalised log posterior density of the variables ``v = exp(theta)``: likelihood + prior.

    Arguments as for ``masked_log_marginal_likelihood``; no Jacobian term.
    """
    return masked_log_marginal_likelihood(theta, x_pad, y_pad, mask, jitter, r_pad) + log_prior(theta)


def log_density_log_params(
    theta: jax.Array,
    x_pad: jax.Array,
    y_pad: jax.Array,
    mask: jax.Array,
    jitter: jax.Array | float,
    r_pad: jax.Array | float = 1.0,
) -> jax.Array:
    """Unnormalised log posterior density of ``theta = log v``: likelihood + prior + ``Σθ`` (Jacobian)."""
    return masked_log_posterior(theta, x_pad, y_pad, mask, jitter, r_pad) + jnp.sum(theta)


_log_posterior_vars = jax.jit(masked_log_posterior)


@jax.jit
def _neg_density_and_grad(theta, x_pad, y_pad, mask, jitter, r_pad):
    return jax.value_and_grad(lambda t: -log_density_log_params(t, x_pad, y_pad, mask, jitter, r_pad))(theta)


def padded_noise_scale(noise_scale: np.ndarray | None, n: int, size: int) -> np.ndarray:
    """``(size,)`` noise scales: ``noise_scale`` (ones if None) on the ``n`` points, 1 on padding."""
    r = np.ones(size)
    if noise_scale is not None:
        r[:n] = np.asarray(noise_scale, dtype=np.float64).reshape(-1)
    return r


def _validated(x_unit: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(x_unit, dtype=np.float64)
    yv = np.asarray(y, dtype=np.float64).reshape(-1)
    if x.ndim != 2 or x.shape[1] != 2 or yv.shape != (x.shape[0],):
        raise GPInputError(f"expected X_unit (n, 2) and y (n,), got {x.shape} and {np.shape(y)}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(yv))):
        raise GPInputError("expected finite X_unit and y, found non-finite values")
    return x, yv


def _padded(x_unit: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x, yv = _validated(x_unit, y)
    return pad_points(x, yv, bucket_size(x.shape[0]))


@in_float64
def log_posterior(
    X_unit: np.ndarray,
    y: np.ndarray,
    hyper: Hyperparameters,
    *,
    jitter: float = DEFAULT_JITTER,
    noise_scale: np.ndarray | None = None,
) -> float:
    """``log p(y | X, θ) + log p(σf²) + log p(ℓ) + log p(σn²)``: density of the variables.

    No Jacobian term (see ``log_density_log_params`` for the log-space density).

    ``X_unit (n, 2)`` in unit coordinates, ``y (n,)``. With ``n = 0`` it is the log prior.
    """
    x_pad, y_pad, mask = _padded(X_unit, y)
    r_pad = padded_noise_scale(noise_scale, np.shape(y)[0], mask.shape[0])
    return float(_log_posterior_vars(jnp.asarray(hyper.log_array()), x_pad, y_pad, mask, jitter, r_pad))


@dataclass(frozen=True)
class MapFit:
    """The result of ``fit_map_result``: the estimate and how the optimiser got there."""

    hyper: Hyperparameters
    log_density: float  # log_density_log_params at the estimate (log-space density, with Jacobian)
    n_iter: int
    n_eval: int
    converged: bool
    fell_back: bool  # True if the optimiser failed and the start point was returned
    # Laplace approximation: the inverse of −∇² log density at the estimate (3, 3) in log space,
    # or None where it is not positive definite (an estimate on the box edge, or jax backend).
    cov: np.ndarray | None = None


def _laplace_cov(hess: np.ndarray | None) -> np.ndarray | None:
    """``(−H)⁻¹`` if ``−H`` is symmetric positive definite, else None."""
    if hess is None or not np.all(np.isfinite(hess)):
        return None
    try:
        chol = np.linalg.cholesky(-0.5 * (hess + hess.T))
    except np.linalg.LinAlgError:
        return None
    inv = np.linalg.inv(chol)
    return inv.T @ inv


def newton_mode(
    density: LogDensity, theta0: np.ndarray, *, max_iter: int, tol: float = 1e-9
) -> tuple[np.ndarray, float, np.ndarray, int, bool]:
    """Maximise ``density`` inside ``LOG_BOUNDS`` by Newton's method with the exact Hessian.

    Each iteration takes the Newton step on the coordinates not held at a bound (the Hessian
    made negative definite by flipping/flooring its eigenvalues, the step capped at 2 in log
    space) with a backtracking line search, projecting onto the box. It stops when the Newton
    decrement ``½ gᵀ(−H)⁻¹g`` is below ``tol·max(1, |f|)``. Returns ``(θ, f, H, iterations,
    converged)`` at the best point evaluated; ``f = −inf`` if ``theta0`` itself is infeasible.
    """
    lo, hi = np.array(LOG_BOUNDS).T
    theta = np.clip(np.asarray(theta0, dtype=np.float64), lo, hi)
    f, g, h_or_none = density.evaluate(theta, hessian=True)
    assert h_or_none is not None  # asked for
    h = h_or_none
    if not math.isfinite(f):
        return theta, f, h, 0, False
    for it in range(1, int(max_iter) + 1):
        free = ~(((theta <= lo) & (g < 0)) | ((theta >= hi) & (g > 0)))
        step = np.zeros(3)
        if np.any(free):
            hf = -h[np.ix_(free, free)]  # curvature of −f on the free coordinates
            w, v = np.linalg.eigh(0.5 * (hf + hf.T))
            w = np.maximum(np.abs(w), 1e-8 * max(1.0, float(np.max(np.abs(w)))))
            step[free] = v @ ((v.T @ g[free]) / w)
        decrement = 0.5 * float(g @ step)
        if decrement <= tol * max(1.0, abs(f)):
            return theta, f, h, it - 1, True
        norm = float(np.max(np.abs(step)))
        if norm > 2.0:
            step *= 2.0 / norm
        t = 1.0
        for _ in range(30):
            trial = np.clip(theta + t * step, lo, hi)
            ft, gt, ht = density.evaluate(trial, hessian=True)
            if math.isfinite(ft) and ft >= f + 1e-4 * float(g @ (trial - theta)):
                break
            t *= 0.5
        else:
            return theta, f, h, it, False
        if np.array_equal(trial, theta):
            return theta, f, h, it, True
        assert ht is not None  # asked for
        theta, f, g, h = trial, ft, gt, ht
    return theta, f, h, int(max_iter), False


@in_float64
def fit_map_result(
    X_unit: np.ndarray,
    y: np.ndarray,
    *,
    init: Hyperparameters | None = None,
    max_iter: int = 100,
    jitter: float = DEFAULT_JITTER,
    backend: Backend = "numpy",
    noise_scale: np.ndarray | None = None,
) -> MapFit:
    """``fit_map`` with diagnostics and the Laplace covariance; see ``fit_map``."""
    if backend not in ("jax", "numpy"):
        raise ValueError(f"expected backend 'jax' or 'numpy', got {backend!r}")
    x, yv = _validated(X_unit, y)
    n = x.shape[0]
    median = Hyperparameters.prior_median()
    lo, hi = np.array(LOG_BOUNDS).T
    start = init or median
    theta0 = np.clip(start.log_array(), lo, hi)
    density = LogDensity(x, yv, jitter=jitter, noise_scale=noise_scale)
    if n == 0:
        theta = median.log_array()
        value, _, hess = density.evaluate(theta, hessian=True)
        return MapFit(median, value, 0, 1, True, False, _laplace_cov(hess))
    if backend == "numpy":
        theta, value, hess, n_iter, converged = newton_mode(density, theta0, max_iter=max_iter)
        if converged and math.isfinite(value):
            return MapFit(
                Hyperparameters.from_log_array(theta), value, n_iter, density.n_evals, True, False, _laplace_cov(hess)
            )
        # Newton failed (a flat or non-convex stretch): L-BFGS-B from the best point it reached
        if math.isfinite(value):
            theta0 = theta
    x_pad, y_pad, mask = pad_points(x, yv, bucket_size(n)) if backend == "jax" else (None,) * 3
    r_pad = padded_noise_scale(density.r, n, mask.shape[0]) if mask is not None else None
    evals = [0]

    def objective(theta: np.ndarray) -> tuple[float, np.ndarray]:
        evals[0] += 1
        if backend == "jax":
            value, grad = _neg_density_and_grad(jnp.asarray(theta), x_pad, y_pad, mask, float(jitter), r_pad)
            value, grad = float(value), np.asarray(grad, dtype=np.float64)
        else:
            value, grad = density.value_and_grad(theta)
            value, grad = -value, -grad
        if not (np.isfinite(value) and np.all(np.isfinite(grad))):
            return _REJECTED, np.zeros(3)  # the line search backs off from here
        return value, grad

    start_value, _ = objective(theta0)
    best, best_value, res = theta0, start_value, None
    try:
        res = minimize(
            objective, theta0, jac=True, method="L-BFGS-B", bounds=list(zip(lo, hi)), options={"maxiter": int(max_iter)}
        )
        if np.all(np.isfinite(res.x)) and res.fun < _REJECTED and res.fun <= start_value:
            best, best_value = np.asarray(res.x), float(res.fun)
    except (ValueError, FloatingPointError, np.linalg.LinAlgError):
        res = None
    fell_back = best is theta0 and best_value >= _REJECTED
    if fell_back:
        return MapFit(start, -math.inf, 0, evals[0] + density.n_evals, False, True, None)
    cov = None
    if backend == "numpy":
        cov = _laplace_cov(density.evaluate(best, hessian=True)[2])
    return MapFit(
        hyper=Hyperparameters.from_log_array(best),
        log_density=-best_value,
        n_iter=int(res.nit) if res is not None else 0,
        n_eval=evals[0] + density.n_evals,
        converged=bool(res is not None and res.success),
        fell_back=False,
        cov=cov,
    )


def fit_map(
    X_unit: np.ndarray,
    y: np.ndarray,
    *,
    init: Hyperparameters | None = None,
    max_iter: int = 100,
    jitter: float = DEFAULT_JITTER,
    backend: Backend = "numpy",
    noise_scale: np.ndarray | None = None,
) -> Hyperparameters:
    """Posterior mode of the hyperparameters in log space, inside ``LOG_BOUNDS``.

    ``X_unit (n, 2)`` in unit coordinates, ``y (n,)``, ``noise_scale (n,)`` each observation's
    noise variance relative to σn² (default 1). Starts at ``init`` (default: the prior
    median); ``n = 0`` gives the prior median. ``backend="numpy"`` (default): Newton's method on
    ``objective.LogDensity`` (closed-form gradient and Hessian with LAPACK, no compilation),
    falling back to L-BFGS-B if it does not converge; ``"jax"``: L-BFGS-B on
    ``jax.value_and_grad`` of ``log_density_log_params``, jitted per padded size bucket. Both
    find the same mode. Never NaN: if the density is not finite anywhere the optimiser looks,
    the start point is returned.
    """
    return fit_map_result(
        X_unit, y, init=init, max_iter=max_iter, jitter=jitter, backend=backend, noise_scale=noise_scale
    ).hyper
