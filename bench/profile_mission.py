"""Where a mission's time goes: cProfile over the event loop and over every compute the workers
run (folding frames, thinking, refits), merged into one table.

Prints the top functions by their own time and by cumulative time, and the share of the wall
time spent in worker compute.

    python bench/profile_mission.py [--mission examples/missions/paper.yaml] [--budget-s 600]
                                    [--refit-schedule every|adaptive] [--top 25]
"""

from __future__ import annotations

import argparse
import asyncio
import cProfile
import pstats
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import agent.mission.driver as driver
from agent.app import build_flight
from agent.config import load_mission, parse_mission

ROOT = Path(__file__).resolve().parents[1]


def profiled(fn: Callable[..., Any], profiles: list[cProfile.Profile], lock: threading.Lock) -> Callable[..., Any]:
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        profile = cProfile.Profile()
        try:
            return profile.runcall(fn, *args, **kwargs)
        finally:
            with lock:
                profiles.append(profile)

    return wrapper


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mission", type=Path, default=ROOT / "examples" / "missions" / "paper.yaml")
    parser.add_argument("--budget-s", type=float, default=600.0)
    parser.add_argument("--refit-schedule", choices=["every", "adaptive"])
    parser.add_argument("--top", type=int, default=25)
    args = parser.parse_args()
    data = load_mission(args.mission).model_dump(mode="json")
    data["budget_s"] = args.budget_s
    if args.refit_schedule:
        data["gp"]["refit_schedule"] = args.refit_schedule
    mission = parse_mission(data, source="profile overrides")
    flight = build_flight(mission)

    workers: list[cProfile.Profile] = []
    lock = threading.Lock()
    driver.fold_and_think = profiled(driver.fold_and_think, workers, lock)
    driver.timed_refit = profiled(driver.timed_refit, workers, lock)
    loop_profile = cProfile.Profile()
    t0 = time.perf_counter()
    loop_profile.enable()
    result = asyncio.run(flight.fly())
    loop_profile.disable()
    wall_s = time.perf_counter() - t0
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
    stats.sort_stats("tottime").print_stats(args.top)
    stats.sort_stats("cumulative").print_stats(args.top)


if __name__ == "__main__":
    main()
