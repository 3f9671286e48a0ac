"""The paper's hyperparameter priors (its eqs. 4-6) and the box the fits search within.

Each prior is a LogNormal of the variable itself, in the GP's unit coordinates:

    σf² ~ LogNormal(0, 0.5),   ℓ ~ LogNormal(log 0.05, 0.2),   σn² ~ LogNormal(−3, 0.3)

so ``θ = (log σf², log ℓ, log σn²)`` has independent Normal(μ, σ) priors. Fits (MAP and NUTS)
stay within ±10 prior standard deviations of each prior median in log space (``LOG_BOUNDS``):
this excludes ~1e-23 of each prior's mass and keeps every evaluation finite. It also bounds
what degenerate data can do: observations that are all zero (a weed-free field) drive σf² and
σn² towards 0 without limit under the model; the box stops them at σf² ≥ e⁻⁵ ≈ 6.7e-3 and
σn² ≥ e⁻⁶ ≈ 2.5e-3, where the map and the planner's mutual information stay finite.

``LogNormalPrior.log_pdf`` and ``log_prior`` (``jax.numpy``) are the reference implementation of
the prior density; ``objective.LogDensity.prior`` is a numpy fast path of ``log_prior(θ) + Σθ``
with its closed-form gradient and Hessian, checked against it by
``tests/agent/mapping/test_references.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["LOG_2PI", "LOG_BOUNDS", "LogNormalPrior", "PRIORS", "PRIOR_MU", "PRIOR_SIGMA", "in_bounds", "log_prior"]

LOG_2PI = math.log(2.0 * math.pi)
_BOUND_SIGMAS = 10.0


@dataclass(frozen=True)
class LogNormalPrior:
    """``v ~ LogNormal(mu, sigma)``: ``log v ~ Normal(mu, sigma)``."""

    mu: float
    sigma: float

    def log_pdf(self, v: jax.Array | float) -> jax.Array:
        """Log density of the variable ``v > 0`` itself (includes the ``−log v`` term)."""
        log_v = jnp.log(v)
        return -log_v - math.log(self.sigma) - 0.5 * LOG_2PI - 0.5 * ((log_v - self.mu) / self.sigma) ** 2

    @property
    def median(self) -> float:
        return math.exp(self.mu)


SIGNAL_VAR_PRIOR = LogNormalPrior(0.0, 0.5)
LENGTHSCALE_PRIOR = LogNormalPrior(math.log(0.05), 0.2)
NOISE_VAR_PRIOR = LogNormalPrior(-3.0, 0.3)
PRIORS = (SIGNAL_VAR_PRIOR, LENGTHSCALE_PRIOR, NOISE_VAR_PRIOR)  # order of Hyperparameters.log_array
PRIOR_MU = np.array([p.mu for p in PRIORS])
PRIOR_SIGMA = np.array([p.sigma for p in PRIORS])
LOG_BOUNDS = tuple((p.mu - _BOUND_SIGMAS * p.sigma, p.mu + _BOUND_SIGMAS * p.sigma) for p in PRIORS)
_LO, _HI = np.array(LOG_BOUNDS).T


def log_prior(theta: jax.Array) -> jax.Array:
    """``Σ log p(v)`` of the variables ``v = exp(theta)`` (density of the variables, no Jacobian).

    ``theta (3,)`` is ``(log σf², log ℓ, log σn²)``, in ``PRIORS`` order.
    """
    v = jnp.exp(theta)
    return PRIORS[0].log_pdf(v[0]) + PRIORS[1].log_pdf(v[1]) + PRIORS[2].log_pdf(v[2])


def in_bounds(theta: np.ndarray) -> bool:
    """Whether ``θ (3,)`` lies inside ``LOG_BOUNDS`` (edges included)."""
    t = np.asarray(theta, dtype=np.float64)
    return bool(np.all(t >= _LO) and np.all(t <= _HI))
