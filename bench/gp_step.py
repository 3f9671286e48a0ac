"""Micro-benchmark of one GP step: add(), covariance(), predict(), refit(), fit_map().

    python bench/gp_step.py [--n 500] [--cells 128] [--queries 300] [--repeats 7] [--float32]

Prints the median (and min) wall time of each operation over ``--repeats`` runs, after one
warm-up call (JAX compilation is reported separately). No assertions: figures only.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agent.mapping.gp import GPMap, Hyperparameters  # noqa: E402
from agent.mapping.hyper import fit_map_result  # noqa: E402


def _time(fn, repeats: int) -> tuple[float, float]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3, min(times) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=500, help="observations in the map")
    parser.add_argument("--cells", type=int, default=128, help="grid cells per side (M = cells²)")
    parser.add_argument("--queries", type=int, default=300, help="points for covariance()")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--float32", action="store_true", help="store the N × M grid state in float32")
    args = parser.parse_args()

    rng = np.random.default_rng(0)
    side = (np.arange(args.cells) + 0.5) / args.cells
    gx, gy = np.meshgrid(side, side)
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)
    x = rng.random((args.n + 64, 2))
    y = np.clip(0.3 * np.sin(8 * x[:, 0]) * np.cos(6 * x[:, 1]) + 0.05 * rng.standard_normal(len(x)), 0, 1)
    hyper = Hyperparameters.prior_median()
    q = rng.random((args.queries, 2))
    print(
        f"M = {grid.shape[0]} grid points, N = {args.n} observations, "
        f"{args.queries} query points, median (min) of {args.repeats} runs; "
        f"numpy fit = Newton, jax fit = L-BFGS-B"
    )

    t0 = time.perf_counter()
    dtype = np.float32 if args.float32 else np.float64
    base = GPMap.create(grid, hyper, grid_dtype=dtype).add(x[: args.n], y[: args.n])
    print(f"  first build (incl. JAX compile)  {1e3 * (time.perf_counter() - t0):8.1f} ms")
    base = base.refit(hyper)  # compiled now; fresh buffers with spare capacity

    # Each add() starts from the same map: the first claims its buffer rows, later ones branch
    # off an older map and copy; time a chain instead, which is what the mission loop does.
    chain = [base]
    k = iter(range(args.n, args.n + 64))

    def add_one() -> None:
        i = next(k)
        chain.append(chain[-1].add(x[i : i + 1], y[i : i + 1]))

    med, best = _time(add_one, args.repeats)
    print(f"  add() one point                  {med:8.2f} ms  ({best:.2f})")
    latest = chain[-1]
    latest.covariance(q)
    med, best = _time(lambda: latest.covariance(q), args.repeats)
    print(f"  covariance() of {args.queries} points        {med:8.2f} ms  ({best:.2f})")
    med, best = _time(lambda: latest.predict(q), args.repeats)
    print(f"  predict() of {args.queries} points           {med:8.2f} ms  ({best:.2f})")
    med, best = _time(lambda: base.refit(hyper), max(3, args.repeats // 2))
    print(f"  refit() at N = {args.n}              {med:8.1f} ms  ({best:.1f})")

    xs, ys = base.X_unit, base.y
    for backend in ("jax", "numpy"):
        t0 = time.perf_counter()
        fit_map_result(xs, ys, backend=backend)
        print(f"  fit_map [{backend}] first call (incl. compile) {1e3 * (time.perf_counter() - t0):6.1f} ms")
        fits = []
        med, best = _time(lambda: fits.append(fit_map_result(xs, ys, backend=backend)), max(3, args.repeats // 2))
        r = fits[-1]
        print(
            f"  fit_map [{backend}] from the prior median  {med:8.1f} ms  ({best:.1f})  "
            f"{r.n_iter} iterations, {r.n_eval} evaluations"
        )
        # the mission's pattern: warm start from the fit 10 observations earlier
        prev = fit_map_result(xs[:-10], ys[:-10], backend=backend).hyper
        med, best = _time(
            lambda: fits.append(fit_map_result(xs, ys, init=prev, backend=backend)), max(3, args.repeats // 2)
        )
        print(
            f"  fit_map [{backend}] warm (fit at N-10)     {med:8.1f} ms  ({best:.1f})  "
            f"{fits[-1].n_iter} iterations, {fits[-1].n_eval} evaluations"
        )
    print(f"  estimate: {r.hyper}")


if __name__ == "__main__":
    main()
