"""The paper's hyperparameter refit: NumPyro's No-U-Turn Sampler on the GP's log posterior.

The model is exactly the paper's (``hyper``/``priors``): zero mean, Matérn 3/2, ``K = K_M32 +
σn² R + 1e-6 I``, LogNormal priors, unit coordinates. NUTS samples ``θ = (log σf², log ℓ,
log σn²)`` with the potential ``U(θ) = −log_density_log_params(θ)`` restricted to
``priors.LOG_BOUNDS`` (``+inf`` outside, which NUTS treats as a divergence and never accepts),
and the estimate is the posterior mean or median of the samples of (σf², ℓ, σn²).

What makes it cheap, each measured (``bench/gp.py``):

- **The potential in closed form with LAPACK** (``objective.LogDensity``, a fast path of the
  reference ``hyper.log_density_log_params``): 4-5x faster per gradient than jax autodiff
  through a Cholesky on 2 cores. NumPyro's jitted NUTS calls it through ``jax.pure_callback``
  (float64 values passed as their bits) with a ``custom_vjp``; the data live on the Python
  side behind an integer handle, so the sampler compiles **once per configuration** (warm-up
  and sample counts), not once per data size. ``potential="jax"`` uses
  ``log_density_log_params`` on data padded to size buckets instead (compiled per bucket).
- **A cold start at the Laplace approximation**: the MAP estimate (Newton, a few evaluations)
  as the initial point and the inverse Hessian there as the initial dense inverse mass matrix,
  then NumPyro's windowed adaptation of step size and mass matrix over ``num_warmup`` steps.
- **Warm starts**: a refit continues from the previous refit's last sample with its step size
  and mass matrix (``NutsWarmState``), and runs ``warm_warmup`` steps of burn-in without
  adaptation, then ``num_samples``. Between refits the step size is nudged towards the target
  acceptance rate and the mass matrix moves halfway to the covariance of the last samples, so
  each run is a fixed-kernel MCMC while the sampler keeps tracking a posterior that narrows as
  N grows.
- The chain runs in float64 (``precision.float64``, entered by ``fit_nuts``).
- One chain, dense mass matrix (three correlated parameters), ``max_tree_depth`` capped.
- **A bounded subset**: above ``max_points`` (150 by default) the fit sees that many
  observations, evenly spaced in the order they were taken (``subsample_indices``), each
  gradient costing O(N³). ``subset="spread"`` picks them by farthest-point sampling over the
  ground seen instead (``spread_indices``): on the paper's mission that reproduces the
  hyperparameters of MAP on all the observations (ℓ ≈ 0.17), while the flight's own order
  keeps pairs of nearby observations from the path's turns and revisits, settles on a shorter
  lengthscale (ℓ ≈ 0.07-0.09) and gives a map with about half the RMSE (bench/gp.py
  ``--nuts-loop``).
- **Short warm runs, pooled**: a warm refit draws ``num_samples`` (8) samples with no burn-in
  (the chain is already in the posterior of 10 fewer points), and its estimate summarises those
  and the samples of the recent warm runs that saw at least ``1 − pool_lag`` (80 %) of the
  observations seen now, the newest ``pool_max`` (200): one long chain tracking a posterior
  that narrows slowly, instead of a fresh 100 samples every refit.
- **The estimate held**: when the pooled summary is within ``hold_tol`` (5 %, each parameter)
  of the last refit's estimate, that estimate is returned unchanged, and ``GPMap.refit`` under
  its own hyperparameters keeps its factor: no O(N²·M) rebuild of the grid posterior for a
  move smaller than the sampler's own resolution. ``NutsDiagnostics.held`` says so.

With all of these, NUTS every 10 frames in the loop on the paper's mission charges less of the
budget than MAP refits do (docs/performance.md, "Whole missions with NUTS").
"""

from __future__ import annotations

import itertools
import math
import threading
import time
from dataclasses import dataclass, field
from functools import partial
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
from numpyro.diagnostics import effective_sample_size
from numpyro.infer.hmc import hmc

from agent.mapping.gp import DEFAULT_JITTER, Hyperparameters, noise_scales
from agent.mapping.hyper import _validated, fit_map_result, log_density_log_params, padded_noise_scale
from agent.mapping.kernel import bucket_size, pad_points
from agent.mapping.objective import LogDensity
from agent.mapping.precision import in_float64
from agent.mapping.priors import LOG_BOUNDS, PRIOR_SIGMA, in_bounds

__all__ = [
    "NutsDiagnostics",
    "NutsFit",
    "NutsWarmState",
    "fit_nuts",
    "precompile_nuts",
    "spread_indices",
    "subsample_indices",
]

Summary = Literal["mean", "median"]
Potential = Literal["numpy", "jax"]
Subset = Literal["time", "spread"]
_LO, _HI = np.array(LOG_BOUNDS).T  # float64 numpy arrays, traced as constants
_TARGET_ACCEPT = 0.8
_START_INSET = 0.1  # prior standard deviations between a cold start and the box's walls


@dataclass(frozen=True)
class NutsWarmState:
    """What a refit hands the next one: the chain's last state and the sampler's tuning.

    ``z (3,)`` the last sample of ``θ``; ``inverse_mass_matrix (3, 3)``; ``key_data`` the chain's
    PRNG key (``jax.random.key_data``) so successive refits continue one random stream.
    """

    z: np.ndarray
    step_size: float
    inverse_mass_matrix: np.ndarray
    key_data: np.ndarray
    refits: int  # how many runs this chain has done
    # the samples the estimate pools (this run's and recent runs'), with the observations each
    # run saw, and the estimate that run returned (held while the pool's summary stays close)
    pool: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    pool_n: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.intp))
    hyper: Hyperparameters | None = None


@dataclass(frozen=True)
class NutsDiagnostics:
    """How a run went. ``samples`` are ``θ = log(σf², ℓ, σn²)``, shape ``(num_samples, 3)``."""

    warm: bool
    n_points: int  # observations the fit used (fewer than given if max_points subsampled)
    num_warmup: int
    num_samples: int
    step_size: float
    mean_accept_prob: float
    num_divergent: int
    mean_tree_steps: float  # leapfrog steps per sample, sampling phase
    num_gradient_evals: int  # potential evaluations, all phases (numpy potential; else leapfrogs)
    ess: np.ndarray  # (3,) effective sample size of each log-parameter
    wall_s: float
    samples: np.ndarray
    pooled: int = 0  # samples the estimate summarised (this run's and recent warm runs')
    held: bool = False  # the previous estimate returned: the pooled summary moved less than hold_tol


@dataclass(frozen=True)
class NutsFit:
    """The estimate, the state for the next warm start, and the run's diagnostics."""

    hyper: Hyperparameters
    warm_state: NutsWarmState
    diagnostics: NutsDiagnostics


# -- the potential ----------------------------------------------------------------------------
_REGISTRY: dict[int, LogDensity] = {}
_REGISTRY_LOCK = threading.Lock()
_HANDLES = itertools.count(1)


def _register(density: LogDensity) -> int:
    with _REGISTRY_LOCK:
        handle = next(_HANDLES) % (2**31 - 1)
        _REGISTRY[handle] = density
    return handle


def _potential_host(theta: np.ndarray, handle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``U(θ)`` and ``∇U`` on the host for the data behind ``handle``; ``+inf`` outside the box."""
    density = _REGISTRY[int(handle)]
    t = np.asarray(theta, dtype=np.float64)
    if not in_bounds(t):
        return np.array(np.inf), np.zeros(3)
    value, grad = density.value_and_grad(t)
    if not math.isfinite(value):
        return np.array(np.inf), np.zeros(3)
    return np.array(-value), -np.asarray(grad, dtype=np.float64)


# The callback crosses as the float64s' bits in uint32 pairs: XLA may run it on a worker thread
# where float64 is not enabled, and jax would otherwise round its arguments and results to float32.
_BITS_SHAPES = (jax.ShapeDtypeStruct((2,), jnp.uint32), jax.ShapeDtypeStruct((3, 2), jnp.uint32))


def _potential_host_bits(theta_bits: np.ndarray, handle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``_potential_host`` on and to the bits of float64 values (uint32 pairs, as ``jax.lax.
    bitcast_convert_type`` lays them out)."""
    theta = np.ascontiguousarray(theta_bits, dtype=np.uint32).view(np.float64).reshape(3)
    value, grad = _potential_host(theta, handle)
    value_bits = np.ascontiguousarray(value, dtype=np.float64).reshape(1).view(np.uint32)
    grad_bits = np.ascontiguousarray(grad, dtype=np.float64).view(np.uint32).reshape(3, 2)
    return value_bits, grad_bits


def _potential_and_grad(theta: jax.Array, handle: jax.Array) -> tuple[jax.Array, jax.Array]:
    theta_bits = jax.lax.bitcast_convert_type(jnp.asarray(theta, dtype=jnp.float64), jnp.uint32)
    value_bits, grad_bits = jax.pure_callback(_potential_host_bits, _BITS_SHAPES, theta_bits, handle)
    return (
        jax.lax.bitcast_convert_type(value_bits, jnp.float64),
        jax.lax.bitcast_convert_type(grad_bits, jnp.float64),
    )


@jax.custom_vjp
def _potential(theta: jax.Array, handle: jax.Array) -> jax.Array:
    return _potential_and_grad(theta, handle)[0]


def _potential_fwd(theta, handle):
    value, grad = _potential_and_grad(theta, handle)
    return value, grad


def _potential_bwd(grad, cotangent):
    return cotangent * grad, None


_potential.defvjp(_potential_fwd, _potential_bwd)


def _numpy_potential_gen(handle: jax.Array):
    return lambda theta: _potential(theta, handle)


def _jax_potential_gen(x_pad: jax.Array, y_pad: jax.Array, mask: jax.Array, jitter: jax.Array, r_pad: jax.Array):
    def potential(theta: jax.Array) -> jax.Array:
        inside = jnp.all((theta >= _LO) & (theta <= _HI))
        safe = jnp.where(inside, theta, jnp.clip(theta, _LO, _HI))
        value = -log_density_log_params(safe, x_pad, y_pad, mask, jitter, r_pad)
        return jnp.where(inside & jnp.isfinite(value), value, jnp.inf)

    return potential


# -- the chain --------------------------------------------------------------------------------
def _chain(
    potential_fn_gen,
    model_args,
    key,
    z0,
    step_size,
    inverse_mass_matrix,
    *,
    num_warmup: int,
    num_samples: int,
    adapt: bool,
    max_tree_depth: int,
):
    init_kernel, sample_kernel = hmc(potential_fn_gen=potential_fn_gen, algo="NUTS")
    state = init_kernel(
        z0,
        num_warmup,
        step_size=step_size,
        inverse_mass_matrix=inverse_mass_matrix,
        adapt_step_size=adapt,
        adapt_mass_matrix=adapt,
        dense_mass=True,
        target_accept_prob=_TARGET_ACCEPT,
        max_tree_depth=max_tree_depth,
        model_args=model_args,
        rng_key=key,
    )

    def step(s, _):
        s = sample_kernel(s, model_args=model_args)
        return s, (s.z, s.num_steps, s.accept_prob, s.diverging)

    state, trace = jax.lax.scan(step, state, None, length=num_warmup + num_samples)
    return (state.z, state.adapt_state.step_size, state.adapt_state.inverse_mass_matrix, state.rng_key, trace)


_STATIC = ("num_warmup", "num_samples", "adapt", "max_tree_depth")


@partial(jax.jit, static_argnames=_STATIC)
def _numpy_chain(handle, key, z0, step_size, inverse_mass_matrix, **static):
    return _chain(_numpy_potential_gen, (handle,), key, z0, step_size, inverse_mass_matrix, **static)


@partial(jax.jit, static_argnames=_STATIC)
def _jax_chain(x_pad, y_pad, mask, jitter, r_pad, key, z0, step_size, inverse_mass_matrix, **static):
    return _chain(
        _jax_potential_gen, (x_pad, y_pad, mask, jitter, r_pad), key, z0, step_size, inverse_mass_matrix, **static
    )


def subsample_indices(n: int, max_points: int | None) -> np.ndarray:
    """Indices of at most ``max_points`` of ``n`` observations, evenly spaced in their order."""
    if max_points is None or n <= max_points:
        return np.arange(n)
    if max_points < 1:
        raise ValueError(f"expected max_points >= 1 or None, got {max_points}")
    return np.unique(np.round(np.linspace(0, n - 1, max_points)).astype(int))


def spread_indices(X_unit: np.ndarray, max_points: int | None) -> np.ndarray:
    """Indices of at most ``max_points`` observations spread over the ground they cover:
    farthest-point sampling from the first, sorted (O(n · max_points))."""
    x = np.asarray(X_unit, dtype=np.float64).reshape(-1, 2)
    n = x.shape[0]
    if max_points is None or n <= max_points:
        return np.arange(n)
    if max_points < 1:
        raise ValueError(f"expected max_points >= 1 or None, got {max_points}")
    chosen = np.empty(max_points, dtype=np.intp)
    chosen[0] = 0
    d2 = np.sum((x - x[0]) ** 2, axis=1)
    for k in range(1, max_points):
        i = int(np.argmax(d2))
        chosen[k] = i
        np.minimum(d2, np.sum((x - x[i]) ** 2, axis=1), out=d2)
    return np.sort(chosen)


def _default_inverse_mass(n: int) -> np.ndarray:
    """Prior covariance shrunk like a posterior of ``n`` points: a start for the mass matrix."""
    return np.diag(PRIOR_SIGMA**2 / max(1.0, math.sqrt(n)))


def _next_inverse_mass(previous: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """Halfway from ``previous`` to the (Stan-regularised) covariance of ``samples``."""
    s = samples.shape[0]
    if s < 10:
        return previous
    cov = np.cov(samples, rowvar=False)
    cov = (s / (s + 5.0)) * cov + 1e-3 * (5.0 / (s + 5.0)) * np.eye(3)
    out = 0.5 * (previous + cov)
    try:
        np.linalg.cholesky(out)
    except np.linalg.LinAlgError:
        return previous
    return out


@in_float64
def fit_nuts(
    X_unit: np.ndarray,
    y: np.ndarray,
    *,
    num_warmup: int = 200,
    num_samples: int = 8,
    warm_warmup: int = 0,
    summary: Summary = "mean",
    warm: NutsWarmState | None = None,
    seed: int = 0,
    jitter: float = DEFAULT_JITTER,
    max_tree_depth: int = 8,
    max_points: int | None = 150,
    potential: Potential = "numpy",
    noise_scale: np.ndarray | None = None,
    subset: Subset = "time",
    pool_lag: float = 0.2,
    pool_max: int = 200,
    hold_tol: float = 0.05,
) -> NutsFit:
    """Sample the hyperparameter posterior with NUTS and summarise it.

    ``X_unit (n, 2)`` in unit coordinates, ``y (n,)``, ``noise_scale (n,)`` each observation's
    noise variance relative to σn² (default 1); ``n = 0`` samples the prior. Cold
    (``warm=None``): starts at the MAP estimate with its Laplace covariance as the initial
    inverse mass matrix and adapts step size and mass matrix over ``num_warmup`` steps (PRNG
    from ``seed``). Warm: continues ``warm`` (its last sample, tuning and PRNG stream) with
    ``warm_warmup`` burn-in steps and no adaptation. Then ``num_samples`` samples; ``summary``
    picks their mean or median (warm: over the pooled samples, ``pool_lag``/``pool_max``; the
    last estimate is returned where the new one is within ``hold_tol`` of it in each
    parameter). ``max_points`` caps the observations the sampler sees: ``subset="spread"``
    farthest points, ``"time"`` evenly spaced in their order. Compiles once per (warm-up,
    samples, adapt, depth) combination (a few seconds); later calls with the same settings
    reuse it. Never NaN: if the chain fails
    the estimate falls back to the MAP estimate.
    """
    if summary not in ("mean", "median"):
        raise ValueError(f"expected summary 'mean' or 'median', got {summary!r}")
    if potential not in ("numpy", "jax"):
        raise ValueError(f"expected potential 'numpy' or 'jax', got {potential!r}")
    for name, value, least in (
        ("num_warmup", num_warmup, 0),
        ("num_samples", num_samples, 1),
        ("warm_warmup", warm_warmup, 0),
        ("max_tree_depth", max_tree_depth, 1),
    ):
        if int(value) != value or value < least:
            raise ValueError(f"expected {name} an integer >= {least}, got {value!r}")
    t_start = time.perf_counter()
    x, yv = _validated(X_unit, y)
    r = noise_scales(noise_scale, x.shape[0])
    if subset not in ("time", "spread"):
        raise ValueError(f"expected subset 'time' or 'spread', got {subset!r}")
    if not (0.0 <= pool_lag < 1.0) or not (0.0 <= hold_tol) or int(pool_max) != pool_max or pool_max < 1:
        raise ValueError(
            f"expected 0 <= pool_lag < 1, hold_tol >= 0 and pool_max an integer >= 1, got "
            f"{pool_lag!r}, {hold_tol!r}, {pool_max!r}"
        )
    n_seen = x.shape[0]
    idx = subsample_indices(n_seen, max_points) if subset == "time" else spread_indices(x, max_points)
    x, yv, r = x[idx], yv[idx], r[idx]
    n = x.shape[0]

    map_fit = None
    if warm is None:
        map_fit = fit_map_result(x, yv, jitter=jitter, noise_scale=r)
        # start a little inside the box: a mode on its edge (all-zero data) would pin the chain
        lo, hi = np.array(LOG_BOUNDS).T
        z0 = np.clip(map_fit.hyper.log_array(), lo + _START_INSET * PRIOR_SIGMA, hi - _START_INSET * PRIOR_SIGMA)
        inv_mass = map_fit.cov if map_fit.cov is not None else _default_inverse_mass(n)
        step0, key = 1.0, jax.random.key(seed)
        warmup, adapt = int(num_warmup), True
    else:
        z0 = np.clip(np.asarray(warm.z, dtype=np.float64), *np.array(LOG_BOUNDS).T)
        inv_mass, step0 = np.asarray(warm.inverse_mass_matrix, dtype=np.float64), warm.step_size
        key = jax.random.wrap_key_data(jnp.asarray(warm.key_data))
        warmup, adapt = int(warm_warmup), False
    static = dict(num_warmup=warmup, num_samples=int(num_samples), adapt=adapt, max_tree_depth=int(max_tree_depth))
    density = LogDensity(x, yv, jitter=jitter, noise_scale=r)
    args = (key, jnp.asarray(z0), jnp.asarray(step0, dtype=jnp.float64), jnp.asarray(inv_mass))
    if potential == "numpy":
        handle = _register(density)
        try:
            out = _numpy_chain(jnp.asarray(handle, dtype=jnp.int32), *args, **static)
            out = jax.block_until_ready(out)
        finally:
            with _REGISTRY_LOCK:
                _REGISTRY.pop(handle, None)
    else:
        x_pad, y_pad, mask = pad_points(x, yv, bucket_size(n))
        r_pad = padded_noise_scale(r, n, mask.shape[0])
        out = jax.block_until_ready(
            _jax_chain(x_pad, y_pad, mask, jnp.asarray(jitter), jnp.asarray(r_pad), *args, **static)
        )
    z_last, step_size, inv_mass_new, key_out, (zs, steps, accept, diverging) = out
    zs, steps = np.asarray(zs), np.asarray(steps)
    accept, diverging = np.asarray(accept), np.asarray(diverging)
    samples = zs[warmup:]
    accept_mean = float(np.mean(accept[warmup:]))
    step_size = float(step_size)
    inv_mass_new = np.asarray(inv_mass_new)

    finite = bool(np.all(np.isfinite(samples)) and math.isfinite(step_size) and step_size > 0)
    pool, pool_n, held = samples, np.full(samples.shape[0], n_seen, dtype=np.intp), False
    if finite:
        if warm is not None and pool_lag > 0.0:
            # recent warm runs' samples join this run's: those of runs that saw at least
            # (1 − pool_lag) of the observations seen now, the newest pool_max in all
            recent = warm.pool_n >= (1.0 - pool_lag) * n_seen
            pool = np.concatenate([warm.pool[recent], samples])[-int(pool_max) :]
            pool_n = np.concatenate([warm.pool_n[recent], pool_n])[-int(pool_max) :]
        values = np.exp(pool)
        est = values.mean(axis=0) if summary == "mean" else np.median(values, axis=0)
        hyper = Hyperparameters(*map(float, est))
        if warm is not None and warm.hyper is not None and hold_tol > 0.0:
            step = np.abs(hyper.log_array() - warm.hyper.log_array())
            if bool(np.all(step <= math.log1p(hold_tol))):
                hyper, held = warm.hyper, True
    else:
        map_fit = map_fit or fit_map_result(x, yv, jitter=jitter, noise_scale=r)
        hyper, step_size = map_fit.hyper, 0.5 * step0
        samples, z_last, inv_mass_new = np.zeros((0, 3)), map_fit.hyper.log_array(), inv_mass
        pool, pool_n = np.zeros((0, 3)), np.zeros(0, dtype=np.intp)
    if not adapt and finite:
        # between runs: nudge the step size towards the target acceptance, and move the mass
        # matrix halfway to the covariance of the pooled samples
        step_size *= float(np.clip(math.exp(accept_mean - _TARGET_ACCEPT), 0.5, 1.5))
        inv_mass_new = _next_inverse_mass(inv_mass, pool)
    ess = np.asarray(effective_sample_size(samples[None])) if samples.shape[0] >= 4 else np.zeros(3)
    diagnostics = NutsDiagnostics(
        warm=warm is not None,
        n_points=n,
        num_warmup=warmup,
        num_samples=int(num_samples),
        step_size=step_size,
        mean_accept_prob=accept_mean,
        num_divergent=int(np.sum(diverging)),
        mean_tree_steps=float(np.mean(steps[warmup:])),
        num_gradient_evals=density.n_evals if potential == "numpy" else int(np.sum(steps)),
        ess=ess,
        wall_s=time.perf_counter() - t_start,
        samples=samples,
        pooled=int(pool.shape[0]),
        held=held,
    )
    state = NutsWarmState(
        z=np.asarray(z_last, dtype=np.float64),
        step_size=step_size,
        inverse_mass_matrix=inv_mass_new,
        key_data=np.asarray(jax.random.key_data(key_out)),
        refits=(warm.refits + 1) if warm is not None else 1,
        pool=pool,
        pool_n=pool_n,
        hyper=hyper,
    )
    return NutsFit(hyper=hyper, warm_state=state, diagnostics=diagnostics)


def precompile_nuts(
    *,
    num_warmup: int = 200,
    num_samples: int = 8,
    warm_warmup: int = 0,
    max_tree_depth: int = 8,
) -> float:
    """Compile the cold and warm chains of these settings now (e.g. before take-off).

    Runs ``fit_nuts`` on three dummy points, cold then warm; later refits with the same settings
    and the numpy potential (any data size) start without compiling. Returns the seconds spent.
    """
    t0 = time.perf_counter()
    settings: dict[str, Any] = dict(
        num_warmup=num_warmup, num_samples=num_samples, warm_warmup=warm_warmup, max_tree_depth=max_tree_depth
    )
    x = np.array([[0.2, 0.2], [0.5, 0.6], [0.8, 0.3]])
    first = fit_nuts(x, np.zeros(3), **settings)
    fit_nuts(x, np.zeros(3), warm=first.warm_state, **settings)
    return time.perf_counter() - t0
