"""GP benchmark: hyperparameter refits (NUTS, MAP), one incremental update, the grid posterior.

    python bench/gp.py [--quick | --full] [--sizes 100 500 1000 2000] [--cells 128]
    python bench/gp.py --nuts-loop [--full]

At each N (observations drawn from the paper's GP model with known hyperparameters, at random
points of the unit square) it prints the median wall time of:

- NUTS refit, cold (Laplace start + ``num_warmup`` adaptation + samples) and warm (continuing
  the chain of the refit at N − 10), with ``fit_nuts``'s defaults (the in-loop settings: at
  most 150 observations, 8 samples a warm run, pooled and held); the compile time of each
  configuration is printed once, separately;
- MAP refit, cold (from the prior median) and warm (from the estimate at N − 10), Newton;
- one incremental update (``add`` of one point, grid mean and variance included) on a
  ``cells²``-point grid: exact float64, exact float32, sparse float32 (inducing spacing ½ℓ);
- the grid posterior from scratch (a refit's factorisation + mean and variance on the grid);
- NUTS warm with ``potential="jax"`` (the jitted log density on padded data) at N <= 500;
- the naive baseline: a textbook NumPyro model (``MultivariateNormal(0, K)`` likelihood), 200
  warm-up + 200 samples, cold, compile included (N <= 500; ``--quick`` skips N = 500).

Repeats: 25 for an update, 3 for MAP (1 cold at N = 2000), 2 for NUTS at N <= 500 and for the
grid posterior, 1 for NUTS at N >= 1000 and for the naive baseline. Exact NUTS runs at
N = 2000 only with ``--full`` (minutes) and at N >= 1000 not with ``--quick``; NUTS with
``max_points=500`` subsampling is shown beside it at N >= 1000. The timings run under
``compute_threads``, as a mission's do.

Then (unless ``--no-mission``) it flies the full 2400 s weedmap000 mission with MAP refits, fits
the hyperparameters on all its observations with MAP and with NUTS (all points, and 500), and
prints the final map RMSE under each. No assertions: figures only.

``--nuts-loop`` flies the paper's mission (MAP refits) and replays NUTS refits every 10 of its
observations (the paper's schedule, one sample a frame), warm from the last, with the in-loop
defaults and their ablations (``LOOP_CONFIGS``; ``--full`` adds the former settings, minutes):
the sampler's seconds, evaluations a refit, refits whose estimate was held, the last estimate
and the map RMSE under it against MAP's on all the observations.
"""

from __future__ import annotations

import argparse
import asyncio
import functools
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

T = TypeVar("T")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agent.app import build_flight  # noqa: E402
from agent.config import load_mission  # noqa: E402
from agent.mapping.gp import GPMap, Hyperparameters  # noqa: E402
from agent.mapping.hyper import fit_map_result, log_density_log_params  # noqa: E402
from agent.mapping.kernel import bucket_size, matern32, matern32_np, pad_points  # noqa: E402
from agent.mapping.nuts import fit_nuts, precompile_nuts  # noqa: E402
from agent.mapping.objective import LogDensity  # noqa: E402
from agent.mapping.precision import float64  # noqa: E402
from agent.mapping.sparse import SparseGPMap, lattice_inducing  # noqa: E402
from agent.mapping.threads import compute_threads  # noqa: E402
from sim.truth import rmse, sample_grid  # noqa: E402

TRUTH = Hyperparameters(signal_var=0.1, lengthscale=0.05, noise_var=0.01)


def timed(fn: Callable[[], T], repeats: int) -> tuple[float, T]:
    """Median wall time [s] of ``repeats`` (≥ 1) calls, and the last result."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def naive_nuts(x: np.ndarray, y: np.ndarray, seed: int = 0) -> np.ndarray:
    """The textbook NumPyro model of the paper's GP, 200 + 200 NUTS, cold; posterior means."""
    import jax
    import jax.numpy as jnp
    import numpyro
    import numpyro.distributions as dist
    from numpyro.infer import MCMC, NUTS

    def model(x, y):
        sf2 = numpyro.sample("sf2", dist.LogNormal(0.0, 0.5))
        ell = numpyro.sample("ell", dist.LogNormal(jnp.log(0.05), 0.2))
        sn2 = numpyro.sample("sn2", dist.LogNormal(-3.0, 0.3))
        k = matern32(x, x, sf2, ell) + (sn2 + 1e-6) * jnp.eye(x.shape[0])
        numpyro.sample("obs", dist.MultivariateNormal(jnp.zeros(x.shape[0]), covariance_matrix=k), obs=y)

    mcmc = MCMC(NUTS(model), num_warmup=200, num_samples=200, progress_bar=False)
    with float64():
        mcmc.run(jax.random.key(seed), jnp.asarray(x), jnp.asarray(y))
        s = mcmc.get_samples()
    return np.array([float(s[k].mean()) for k in ("sf2", "ell", "sn2")])


def potential_costs(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """One value-and-gradient of the log density [ms]: closed form (numpy) vs jax autodiff."""
    import jax
    import jax.numpy as jnp

    theta = TRUTH.log_array()
    density = LogDensity(x, y, jitter=1e-6)
    t_np, _ = timed(lambda: density.value_and_grad(theta), 5)
    with float64():
        xp, yp, mask = pad_points(x, y, bucket_size(len(y)))
        fn = jax.jit(jax.value_and_grad(log_density_log_params))
        jax.block_until_ready(fn(jnp.asarray(theta), xp, yp, mask, 1e-6))
        t_jax, _ = timed(lambda: jax.block_until_ready(fn(jnp.asarray(theta), xp, yp, mask, 1e-6)), 5)
    return 1e3 * t_np, 1e3 * t_jax


def add_cost(gp, x: np.ndarray, y: np.ndarray, repeats: int) -> float:
    """Median time [ms] of adding one point at a time along a chain (the loop's pattern)."""
    chain = [gp]
    it = iter(range(len(y)))

    def one():
        i = next(it)
        chain.append(chain[-1].add(x[i : i + 1], y[i : i + 1]))

    one()  # the first add after a refit claims the buffers
    t, _ = timed(one, repeats)
    return 1e3 * t


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[100, 500, 1000, 2000])
    parser.add_argument("--cells", type=int, default=128, help="grid cells per side (M = cells²)")
    parser.add_argument(
        "--quick", action="store_true", help="skip the naive baseline at N = 500 and exact NUTS at N >= 1000"
    )
    parser.add_argument("--full", action="store_true", help="run exact NUTS at N = 2000 too")
    parser.add_argument(
        "--no-mission", action="store_true", help="skip the full weedmap000 mission and its NUTS-vs-MAP map RMSE"
    )
    parser.add_argument(
        "--nuts-loop",
        action="store_true",
        help="only replay NUTS refits every 10 observations along the paper mission (--full: the former settings too)",
    )
    args = parser.parse_args()
    if args.nuts_loop:
        nuts_loop(args.full)
        return

    n_max = max(args.sizes) + 40
    rng = np.random.default_rng(0)
    x = rng.random((n_max, 2))
    k = matern32_np(x, x, TRUTH.signal_var, TRUTH.lengthscale) + TRUTH.noise_var * np.eye(n_max)
    y = np.linalg.cholesky(k) @ rng.standard_normal(n_max)
    side = (np.arange(args.cells) + 0.5) / args.cells
    gx, gy = np.meshgrid(side, side)
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)
    print(
        f"# GP benchmark: M = {grid.shape[0]} grid cells, truth {TRUTH}, {os.cpu_count()} CPUs visible, "
        f"run as a mission runs (compute_threads: BLAS in one thread, grid passes over the cores)"
    )
    with compute_threads():
        table(args, x, y, grid)
    if not args.no_mission:
        mission_rmse()


def table(args, x: np.ndarray, y: np.ndarray, grid: np.ndarray) -> None:

    t0 = time.perf_counter()
    warm_up = fit_nuts(x[:3], y[:3])
    t_cold_compile = time.perf_counter() - t0
    t0 = time.perf_counter()
    fit_nuts(x[:3], y[:3], warm=warm_up.warm_state)
    t_warm_compile = time.perf_counter() - t0
    print(
        f"NUTS compile (+ a 3-point run): cold configuration {t_cold_compile:.1f} s, "
        f"warm {t_warm_compile:.1f} s (once per process and configuration)\n"
    )

    header = (
        "| N | NUTS cold [s] | NUTS warm [s] (leapfrogs) | MAP cold [s] | MAP warm [s] | "
        "add f64 [ms] | add f32 [ms] | add sparse [ms] (m) | grid post. exact [ms] | "
        "grid post. sparse [ms] | naive NUTS [s] |"
    )
    rows, notes = [], []
    for n in args.sizes:
        xs, ys = x[:n], y[:n]
        # NUTS
        slow = n >= 1000
        if (n >= 2000 and not args.full) or (n >= 1000 and args.quick):
            cold_txt = warm_txt = "skipped"
        else:
            t_cold, cold = timed(lambda: fit_nuts(xs, ys, seed=1), 1 if slow else 2)
            prev = fit_nuts(x[: n - 10], y[: n - 10], seed=2) if not slow else cold
            t_warm, warm = timed(lambda: fit_nuts(xs, ys, warm=prev.warm_state), 1 if slow else 2)
            cold_txt = f"{t_cold:.2f}"
            warm_txt = f"{t_warm:.2f} ({warm.diagnostics.num_gradient_evals})"
        if n >= 1000:
            t_sub, sub = timed(lambda: fit_nuts(xs, ys, seed=1, max_points=500), 1)
            t_subw, _ = timed(lambda: fit_nuts(xs, ys, warm=sub.warm_state, max_points=500), 1)
            notes.append(f"N = {n}: NUTS with max_points=500: cold {t_sub:.2f} s, warm {t_subw:.2f} s")
        # MAP
        t_mcold, mcold = timed(lambda: fit_map_result(xs, ys), 3 if n <= 1000 else 1)
        prev_map = fit_map_result(x[: n - 10], y[: n - 10]).hyper
        t_mwarm, mwarm = timed(lambda: fit_map_result(xs, ys, init=prev_map), 3)
        # updates and grid posterior
        hyper = mwarm.hyper
        extra_x, extra_y = x[n : n + 30], y[n : n + 30]
        first64 = GPMap.create(grid, hyper).add(xs, ys)
        t_ex, exact64 = timed(functools.partial(first64.refit, hyper), 2)
        del first64
        add64 = add_cost(exact64, extra_x, extra_y, 25)
        del exact64
        exact32 = GPMap.create(grid, hyper, grid_dtype=np.float32).add(xs, ys).refit(hyper)
        add32 = add_cost(exact32, extra_x, extra_y, 25)
        del exact32
        z = lattice_inducing(grid, (args.cells, args.cells), hyper.lengthscale)
        t_sp, sparse = timed(lambda: SparseGPMap.fit(grid, hyper, z, xs, ys), 2)
        add_sp = add_cost(sparse, extra_x, extra_y, 25)
        del sparse
        naive_txt = "-"
        if n <= 500 and not (args.quick and n >= 500):
            t_naive, _ = timed(lambda: naive_nuts(xs, ys), 1)
            naive_txt = f"{t_naive:.1f}"
        if n <= 500 and not (args.quick and n > 100):
            jax_warm: dict[str, Any] = dict(warm=prev.warm_state, potential="jax")
            t_first, _ = timed(lambda: fit_nuts(xs, ys, **jax_warm), 1)
            t_jaxpot, jfit = timed(lambda: fit_nuts(xs, ys, **jax_warm), 1)
            notes.append(
                f"N = {n}: NUTS warm with the jax potential (padded, compiled per "
                f"bucket): {t_jaxpot:.2f} s ({jfit.diagnostics.num_gradient_evals} "
                f"leapfrogs), first call incl. compile {t_first:.2f} s"
            )
        p_np, p_jax = potential_costs(xs, ys)
        notes.append(
            f"N = {n}: one log-density value+gradient: numpy/LAPACK {p_np:.1f} ms, "
            f"jax autodiff (padded to {bucket_size(n)}) {p_jax:.1f} ms; "
            f"MAP {mcold.n_eval} / {mwarm.n_eval} evaluations cold / warm"
        )
        rows.append(
            f"| {n} | {cold_txt} | {warm_txt} | {t_mcold:.3f} | {t_mwarm:.3f} | "
            f"{add64:.2f} | {add32:.2f} | {add_sp:.2f} ({len(z)}) | {1e3 * t_ex:.0f} | "
            f"{1e3 * t_sp:.0f} | {naive_txt} |"
        )
        print(rows[-1], flush=True)
    print()
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    for r in rows:
        print(r)
    print()
    for note in notes:
        print(note)


LOOP_CONFIGS: dict[str, dict[str, Any]] = {  # name: fit_nuts settings; the defaults are the in-loop ones
    "the defaults: 150 even in time, 8 samples, pooled, held": {},
    "no hold (hold_tol 0)": dict(hold_tol=0.0),
    "no pool, no hold": dict(pool_lag=0.0, hold_tol=0.0),
    "150 spread (farthest points)": dict(subset="spread"),
    "250 spread, 10 samples": dict(subset="spread", max_points=250, num_samples=10),
}
LOOP_FULL = {
    "before: 500 even in time, 10 + 100 warm, no pool/hold": dict(
        subset="time", max_points=500, num_samples=100, warm_warmup=10, pool_lag=0.0, hold_tol=0.0
    )
}


def nuts_loop(full: bool) -> None:
    """Fly the paper's mission (MAP refits), then replay NUTS refits every 10 of its observations
    (every 10 frames: one sample a frame) with each of ``LOOP_CONFIGS``, warm from the last, and
    print the sampler's seconds, the refits whose estimate was held, and the map under the last
    estimate against MAP's on all the observations."""
    mission = load_mission(ROOT / "examples" / "missions" / "paper.yaml")
    flight = build_flight(mission)
    world = flight.world
    assert world is not None
    with compute_threads():
        result = asyncio.run(flight.fly())
        state, area, truth = result.state, world.area, world.truth
        x, y, r = (np.asarray(a) for a in (state.gp.X_unit, state.gp.y, state.gp.noise_scale))

        def map_rmse(hyper: Hyperparameters) -> float:
            mean_map = np.asarray(state.gp.refit(hyper).grid_mean).reshape(area.grid.shape)
            return rmse(sample_grid(area.grid, mean_map, truth.eval_points_m), truth.eval_truth)

        best = fit_map_result(x, y, noise_scale=r).hyper
        print(
            f"\n# NUTS refits every 10 of the paper mission's {len(y)} observations, warm from the last; "
            f"MAP on all of them: σf² {best.signal_var:.4f}, ℓ {best.lengthscale:.4f}, "
            f"σn² {best.noise_var:.5f}, map RMSE {map_rmse(best):.5f}"
        )
        print(
            "| settings | refits | sampler total [s] | median a refit [ms] | potential evals a refit | held "
            "| σf² | ℓ | σn² | map RMSE |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|")
        for name, cfg in {**LOOP_CONFIGS, **(LOOP_FULL if full else {})}.items():
            chain = {k: cfg[k] for k in ("num_samples", "warm_warmup") if k in cfg}
            precompile_nuts(**chain)
            warm, times, evals, held = None, [], [], 0
            for n in range(10, len(y) + 1, 10):
                t0 = time.perf_counter()
                fit = fit_nuts(x[:n], y[:n], noise_scale=r[:n], warm=warm, seed=n, **cfg)
                times.append(time.perf_counter() - t0)
                warm, held = fit.warm_state, held + fit.diagnostics.held
                evals.append(fit.diagnostics.num_gradient_evals)
            h = fit.hyper
            print(
                f"| {name} | {len(times)} | {sum(times):.1f} | {1e3 * statistics.median(times):.0f} | "
                f"{statistics.median(evals):.0f} | {held} | {h.signal_var:.4f} | {h.lengthscale:.4f} | "
                f"{h.noise_var:.5f} | {map_rmse(h):.5f} |",
                flush=True,
            )


def mission_rmse() -> None:
    """Fly the full weedmap000 mission (MAP refits, the default), then fit the hyperparameters
    on all its observations with MAP and with NUTS, and print the map RMSE under each."""
    mission = load_mission(ROOT / "examples" / "missions" / "paper.yaml")
    flight = build_flight(mission)
    world = flight.world
    assert world is not None
    t0 = time.perf_counter()
    with compute_threads():
        result = asyncio.run(flight.fly())
        wall = time.perf_counter() - t0
        state, area, truth = result.state, world.area, world.truth
        x, y = np.asarray(state.gp.X_unit), np.asarray(state.gp.y)
        nuts = mission.gp.hyper.nuts
        settings: dict[str, Any] = dict(
            num_warmup=nuts.num_warmup, num_samples=100, summary=nuts.summary, max_tree_depth=nuts.max_tree_depth
        )
        fits = {
            "MAP (Newton, cold)": lambda: fit_map_result(x, y).hyper,
            f"NUTS {nuts.num_warmup}+100, all {len(y)} points": lambda: (
                fit_nuts(x, y, max_points=None, seed=mission.seed, **settings).hyper
            ),
            "NUTS 200+100, 500 even in time": lambda: (
                fit_nuts(x, y, max_points=500, subset="time", seed=mission.seed, **settings).hyper
            ),
        }
        print(
            f"\n# weedmap000, full {mission.budget_s:.0f} s mission with MAP refits: {len(y)} observations, "
            f"{wall:.0f} s wall, its final RMSE {result.steps[-1].rmse:.4f}"
        )
        print("| hyperparameters | fit [s] | σf² | ℓ (unit) | σn² | final map RMSE |")
        print("|---|---|---|---|---|---|")
        rmses = {}
        for name, fit in fits.items():
            t_fit, hyper = timed(fit, 1)
            gp = state.gp.refit(hyper)
            mean_map = np.asarray(gp.grid_mean).reshape(area.grid.shape)
            rmses[name] = rmse(sample_grid(area.grid, mean_map, truth.eval_points_m), truth.eval_truth)
            print(
                f"| {name} | {t_fit:.1f} | {hyper.signal_var:.4f} | {hyper.lengthscale:.4f} | "
                f"{hyper.noise_var:.5f} | {rmses[name]:.5f} |",
                flush=True,
            )
    names = list(rmses)
    print(
        f"MAP's RMSE against NUTS's (all points): {100 * (rmses[names[0]] / rmses[names[1]] - 1):+.2f} %; "
        f"against NUTS on 500 points: {100 * (rmses[names[0]] / rmses[names[2]] - 1):+.2f} %"
    )


if __name__ == "__main__":
    main()
