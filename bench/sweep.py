"""Sweep throughput on Ray: missions per minute with 1 worker and with every core, Ray's overhead.

Flies the same set of missions (the default 60 x 40 m synthetic field, seeds as replicates)
three ways, in this one process: in-process one after another (no Ray), then as a sweep on a
local Ray with 1 worker, then with ``--workers`` (default: every core). Each sweep starts a
fresh Ray (its start-up time is printed apart) and a fresh sweep directory, so worker start-up
and JAX compilation in new workers are part of the figures. Prints medians over ``--repeats``.

    python bench/sweep.py [--missions 8] [--budget-s 600] [--repeats 3] [--workers N]

Overhead per mission = (workers · sweep wall − Σ mission wall inside the workers) / missions:
what Ray, worker start-up and idle cores at the tail add to each mission.
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import tempfile
import time
import warnings
from pathlib import Path

import ray

from agent.lab.results import read_table
from agent.lab.run import ONE_THREAD_ENV, fly_run
from agent.lab.sweep import run_sweep
from agent.lab.sweepfile import parse_sweep


def plan_for(missions: int, budget_s: float):
    sweep = {"name": "bench", "base": {"budget_s": budget_s}, "axes": {"seed": list(range(missions))}}
    return parse_sweep(sweep, base_dir=Path("."))


def in_process(plan) -> float:
    t0 = time.perf_counter()
    for run in plan.runs:
        outcome = fly_run(run.mission.to_yaml(), timeout_s=3600)
        assert outcome["status"] == "ok", outcome["error"]
    return time.perf_counter() - t0


def on_ray(plan, workers: int) -> tuple[float, float, float]:
    """(Ray start-up s, sweep wall s, Σ mission wall s inside the workers)."""
    t0 = time.perf_counter()
    ray.init(
        num_cpus=workers,
        include_dashboard=False,
        log_to_driver=False,
        logging_level=logging.WARNING,
        object_store_memory=256 * 1024 * 1024,
        runtime_env={"env_vars": dict(ONE_THREAD_ENV)},
    )
    startup = time.perf_counter() - t0
    try:
        with tempfile.TemporaryDirectory() as tmp:
            t1 = time.perf_counter()
            outcome = run_sweep(plan, Path(tmp), max_parallel=workers)
            wall = time.perf_counter() - t1
            assert outcome.failed == 0 and outcome.done == len(plan.runs)
            inside = sum(r["wall_s"] for r in read_table(Path(tmp) / "results.csv"))
    finally:
        ray.shutdown()
    return startup, wall, inside


def round_trip_ms(samples: int = 20) -> float:
    ray.init(
        num_cpus=1,
        include_dashboard=False,
        log_to_driver=False,
        logging_level=logging.WARNING,
        object_store_memory=128 * 1024 * 1024,
    )
    try:
        noop = ray.remote(num_cpus=1)(lambda: None)
        ray.get(noop.remote())  # the worker is up
        times = []
        for _ in range(samples):
            t0 = time.perf_counter()
            ray.get(noop.remote())
            times.append(time.perf_counter() - t0)
    finally:
        ray.shutdown()
    return 1e3 * statistics.median(times)


def main() -> None:
    warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--missions", type=int, default=8)
    parser.add_argument("--budget-s", type=float, default=600.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args()
    plan = plan_for(args.missions, args.budget_s)
    print(
        f"# {args.missions} missions of {args.budget_s:g} s on the default 60 x 40 m field; "
        f"{os.cpu_count()} CPUs; medians of {args.repeats}"
    )
    serial = statistics.median(in_process(plan) for _ in range(args.repeats))
    print(f"in-process, one after another: {serial:6.1f} s  {60 * args.missions / serial:6.1f} missions/min")
    per_workers = {}
    for workers in sorted({1, args.workers}):
        results = [on_ray(plan, workers) for _ in range(args.repeats)]
        startup = statistics.median(r[0] for r in results)
        wall = statistics.median(r[1] for r in results)
        inside = statistics.median(r[2] for r in results)
        overhead = (workers * wall - inside) / args.missions
        per_workers[workers] = wall
        print(
            f"Ray, {workers} worker(s): {wall:6.1f} s  {60 * args.missions / wall:6.1f} missions/min  "
            f"overhead {overhead:5.2f} s per mission  (Ray start-up {startup:.1f} s, missions inside "
            f"the workers {inside / args.missions:.2f} s each)"
        )
    if len(per_workers) > 1:
        print(f"speed-up of {args.workers} workers over 1: {per_workers[1] / per_workers[args.workers]:.2f}x")
    print(f"an empty task's round trip: {round_trip_ms():.2f} ms (median of 20)")


if __name__ == "__main__":
    main()
