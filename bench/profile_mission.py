"""Where a mission's time goes: cProfile over the event loop and over every compute the workers
run (folding frames, thinking, refits), merged into one table.

Prints the top functions by their own time and by cumulative time, and the share of the wall
time spent in worker compute. With ``--continue RUN_DIR``: the next flight of that run directory
(its mission, its earlier flights' map loaded as ``weedmap-agent run --continue`` loads it; the
directory is left as it was), with the loading's own time, and the memory the final map state
holds, field by field (the numpy arrays each one reaches), beside the process's peak.

    python bench/profile_mission.py [--mission examples/missions/paper.yaml] [--budget-s 600]
                                    [--refit-schedule every|adaptive] [--top 25]
                                    [--continue RUN_DIR] [--timer wall|cpu] [--dump FILE]
"""

from __future__ import annotations

import argparse
import asyncio
import cProfile
import dataclasses
import pstats
import resource
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

import agent.mission.driver as driver
from agent.app import build_flight
from agent.config import load_mission, parse_mission

ROOT = Path(__file__).resolve().parents[1]


def profiled(
    fn: Callable[..., Any], profiles: list[cProfile.Profile], lock: threading.Lock, timer: Callable[[], float]
) -> Callable[..., Any]:
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        profile = cProfile.Profile(timer)
        try:
            return profile.runcall(fn, *args, **kwargs)
        finally:
            with lock:
                profiles.append(profile)

    return wrapper


def array_bytes(obj: Any, seen: set[int]) -> int:
    """The bytes of the numpy arrays ``obj`` reaches (each buffer counted once across calls)."""
    if id(obj) in seen or obj is None or isinstance(obj, (str, bytes, int, float, bool, type)):
        return 0
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        base = obj
        while isinstance(base.base, np.ndarray):
            base = base.base
        if id(base) in seen and base is not obj:
            return 0
        seen.add(id(base))
        return int(base.nbytes)
    if isinstance(obj, dict):
        return sum(array_bytes(v, seen) for v in obj.values())
    if isinstance(obj, (list, tuple, set, frozenset)):
        return sum(array_bytes(v, seen) for v in obj)
    total = 0
    for name in getattr(type(obj), "__slots__", ()):
        total += array_bytes(getattr(obj, name, None), seen)
    if hasattr(obj, "__dict__"):
        total += array_bytes(vars(obj), seen)
    return total


def memory_by_field(state: Any) -> list[tuple[str, int]]:
    """The map state's fields by the bytes of the arrays each holds (largest first)."""
    seen: set[int] = set()
    sizes = [(f.name, array_bytes(getattr(state, f.name), seen)) for f in dataclasses.fields(state)]
    return sorted(sizes, key=lambda item: -item[1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mission", type=Path, default=ROOT / "examples" / "missions" / "paper.yaml")
    parser.add_argument("--budget-s", type=float, default=600.0)
    parser.add_argument("--refit-schedule", choices=["every", "adaptive"])
    parser.add_argument("--top", type=int, default=25)
    parser.add_argument("--continue", dest="continue_dir", type=Path, help="profile the next flight of RUN_DIR")
    parser.add_argument(
        "--timer",
        choices=["wall", "cpu"],
        default="wall",
        help="what the profile counts: the wall clock, or each thread's CPU time (on a shared machine the "
        "others' load then inflates the counts far less; BLAS's and the grid workers' own threads are not counted)",
    )
    parser.add_argument("--dump", type=Path, help="also write the merged profile here, for pstats or snakeviz")
    args = parser.parse_args()
    if args.continue_dir is not None:
        args.mission = args.continue_dir / "mission.yaml"
    data = load_mission(args.mission).model_dump(mode="json")
    data["budget_s"] = args.budget_s
    if args.refit_schedule:
        data["gp"]["refit_schedule"] = args.refit_schedule
    mission = parse_mission(data, source="profile overrides")
    flight = build_flight(mission)

    workers: list[cProfile.Profile] = []
    lock = threading.Lock()
    timer = time.perf_counter if args.timer == "wall" else time.thread_time
    driver.fold_and_think = profiled(driver.fold_and_think, workers, lock, timer)
    driver.timed_refit = profiled(driver.timed_refit, workers, lock, timer)
    loop_profile = cProfile.Profile(timer)
    t0 = time.perf_counter()
    loop_profile.enable()
    resumed = None
    if args.continue_dir is not None:
        from agent.mission.resume import load_run

        resumed = load_run(args.continue_dir, mission, flight.area)
        load_s = time.perf_counter() - t0
        peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3
        print(
            f"flight {resumed.flight} of {args.continue_dir}: the earlier flights' map ({resumed.map.gp.n} "
            f"observations, {resumed.map.gp!r}) loaded in {load_s:.2f} s; peak resident memory so far {peak_mb:.0f} MB"
        )
    result = asyncio.run(flight.fly(resumed=resumed))
    loop_profile.disable()
    wall_s = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3
    print(f"peak resident memory {peak_mb:.0f} MB; the final map state's arrays by field:")
    for name, size in memory_by_field(result.state):
        if size >= 1e5:
            print(f"  {name:18s} {size / 1e6:8.1f} MB")
    impl = result.state.gp.impl
    basis = getattr(impl, "_basis", None)
    parts = [(f"_basis.{name}", getattr(basis, name)) for name in getattr(type(basis), "__slots__", ())]
    parts += [(name, getattr(impl, name)) for name in type(impl).__slots__]
    print(f"  the map, {impl!r}:")
    seen: set[int] = set()
    for name, value in parts:
        size = array_bytes(value, seen)
        if size >= 1e5:
            print(f"    {name:16s} {size / 1e6:8.1f} MB")
    stats = pstats.Stats(loop_profile)
    worker_s = 0.0
    for p in workers:
        s = pstats.Stats(p)
        worker_s += getattr(s, "total_tt", 0.0)
        stats.add(s)
    print(
        f"{args.mission.name}, {args.budget_s:.0f} s budget: {len(result.steps)} steps in {wall_s:.1f} s wall; "
        f"worker compute {worker_s:.1f} s ({100 * worker_s / wall_s:.0f} % of the wall time)"
    )
    if args.dump is not None:
        stats.dump_stats(args.dump)
    stats.sort_stats("tottime").print_stats(args.top)
    stats.sort_stats("cumulative").print_stats(args.top)


if __name__ == "__main__":
    main()
