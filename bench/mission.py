"""Full 2400 s missions on WeedMap field 000: the receding-horizon planner (the paper's objective
and the weed-seeking one, with the quadtree and with Voronoi cells) and the lawnmower; and the
weed-seeking planner on a 4 ha field (1200 s), where a mission takes more than 500 frames.

Prints wall time, steps, per-stage compute per step (median, p95), weed coverage / map coverage /
RMSE at 60…2400 s, the time to reach 50/80/95 % weed coverage, the share of the budget charged to
compute, and the step compute (GP update + representation + plan) around 500 observations, with
its p95 over the steps without a hyperparameter refit.

    python bench/mission.py [--budget-s 2400] [--accounting serial|overlapped] [--runs 1]
                            [--hyper map|nuts] [--background] [--nuts-max-points N]
                            [--only paper|weed|voronoi|lawnmower|large]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import time
from pathlib import Path

import numpy as np

from agent.app import build_flight
from agent.app.ground import build_world
from agent.config import load_mission, parse_mission
from agent.report import CHECKPOINTS_S, COVERAGE_LEVELS_PCT, summarize

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = {  # name: (mission file, budget in s: None for --budget-s, overrides)
    "paper": (ROOT / "examples" / "missions" / "paper.yaml", None, {}),
    "weed": (ROOT / "examples" / "missions" / "weedmap000.yaml", None, {}),
    "voronoi": (ROOT / "examples" / "missions" / "weedmap000.yaml", None, {"representation": {"kind": "voronoi"}}),
    "lawnmower": (ROOT / "examples" / "missions" / "weedmap000_lawnmower.yaml", None, {}),
    "large": (ROOT / "examples" / "missions" / "large_patchy.yaml", 1200.0, {}),
}


def machine() -> str:
    """The CPU, its cores and the BLAS the figures were measured with."""
    import os
    import platform

    from threadpoolctl import threadpool_info

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    blas = ", ".join(
        f"{p.get('internal_api')} {p.get('version')} ({p.get('threading_layer', '?')})"
        for p in threadpool_info()
        if p.get("user_api") == "blas"
    )
    return f"{cpu}, {os.cpu_count()} cores; BLAS {blas or 'unknown'}; load {os.getloadavg()[0]:.1f}"


def with_hyper(mission, hyper: dict | None):
    """``mission`` with ``gp.hyper`` settings overridden (validated as the YAML would be)."""
    if not hyper:
        return mission
    data = mission.model_dump(mode="json")
    data["gp"]["hyper"] = {**data["gp"]["hyper"], **hyper}
    if "nuts" in hyper:
        data["gp"]["hyper"]["nuts"] = {**mission.gp.hyper.nuts.model_dump(mode="json"), **hyper["nuts"]}
    return parse_mission(data, source="bench overrides")


def fly_once(
    path: Path,
    *,
    budget_s: float,
    accounting: str,
    world=None,
    hyper: dict | None = None,
    overrides: dict | None = None,
):
    mission = load_mission(path)
    if overrides:
        data = mission.model_dump(mode="json")
        for key, value in overrides.items():
            data[key] = {**data[key], **value}
        mission = parse_mission(data, source="bench overrides")
    mission = mission.model_copy(update={"budget_s": budget_s, "accounting": accounting})
    mission = with_hyper(mission, hyper)
    world = world or build_world(mission)
    flight = build_flight(mission, world=world)
    t0 = time.perf_counter()
    result = asyncio.run(flight.fly())
    return time.perf_counter() - t0, result, summarize(result, budget_s), world


def fmt(v, spec=".1f"):
    return "   n/a" if v is None else format(v, spec)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget-s", type=float, default=2400.0)
    parser.add_argument("--accounting", choices=["serial", "overlapped"], default="serial")
    parser.add_argument("--runs", type=int, default=1, help="missions per planner (wall time is their median)")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    parser.add_argument("--hyper", choices=["map", "nuts"], default="map", help="gp.hyper.method")
    parser.add_argument("--background", action="store_true", help="gp.hyper.background: refits off the loop")
    parser.add_argument("--nuts-max-points", type=int, help="gp.hyper.nuts.max_points")
    parser.add_argument("--only", choices=list(MISSIONS), help="fly one mission only")
    parser.add_argument(
        "--refit-schedule", choices=["every", "adaptive"], help="gp.refit_schedule (default: the mission's)"
    )
    args = parser.parse_args()
    hyper: dict = {"method": args.hyper, "background": args.background}
    if args.nuts_max_points is not None:
        hyper["nuts"] = {"max_points": args.nuts_max_points}
    print(f"# machine: {machine()}")
    print(f"# gp.hyper: {hyper}; gp.refit_schedule: {args.refit_schedule or 'the mission file'}")
    out = {}
    worlds: dict = {}
    for name, (path, budget, overrides) in MISSIONS.items():
        if args.only and name != args.only:
            continue
        budget_s = args.budget_s if budget is None else budget
        if args.refit_schedule:
            overrides = {**overrides, "gp": {**overrides.get("gp", {}), "refit_schedule": args.refit_schedule}}
        walls: list[float] = []
        for _ in range(max(1, args.runs)):
            wall, result, summary, worlds[path] = fly_once(
                path,
                budget_s=budget_s,
                accounting=args.accounting,
                world=worlds.get(path),
                hyper=hyper,
                overrides=overrides,
            )
            walls.append(wall)
        st = summary["stage_times_s"]
        print(f"\n== {name} ({args.accounting} accounting, budget {budget_s:.0f} s) ==")
        print(
            f"wall time: {statistics.median(walls):.1f} s (median of {len(walls)}); "
            f"simulated steps: {summary['steps']}; observations: {summary['observations']}; "
            f"stop: {summary['stop_reason']}; distance {summary['distance_m']:.0f} m"
        )
        for key in ("gp_s", "representation_s", "planning_s", "step_compute_s"):
            print(
                f"  {key:18s} median {st[key]['median'] * 1e3:8.2f} ms   p95 {st[key]['p95'] * 1e3:8.2f} ms   "
                f"total {st[key]['total']:7.1f} s"
            )
        h = result.state.gp.hyper
        print(f"  final hyperparameters: σf² {h.signal_var:.4f}, ℓ {h.lengthscale:.4f} (unit), σn² {h.noise_var:.5f}")
        print(
            f"  compute charged to the budget: {summary['compute_share_of_budget_pct']:.1f} % "
            f"({st['charged_compute_s']['total']:.1f} s of {budget_s:.0f} s)"
        )
        around = [s for s in result.steps if 450 <= s.n_observations <= 550]
        near = [s.gp_s + s.representation_s + s.planning_s for s in around]
        plain = [s.gp_s + s.representation_s + s.planning_s for s in around if s.refit_s == 0.0]
        if near:
            print(
                f"  step compute at 450-550 observations: median {np.median(near) * 1e3:.1f} ms, "
                f"p95 {np.percentile(near, 95) * 1e3:.1f} ms over {len(near)} steps; without a refit: "
                + (f"p95 {np.percentile(plain, 95) * 1e3:.1f} ms over {len(plain)} steps" if plain else "no such step")
            )
            for key in ("gp_s", "representation_s", "planning_s"):
                values = [getattr(s, key) - (s.refit_s if key == "gp_s" else 0.0) for s in around]
                print(f"    {key:18s} median {np.median(values) * 1e3:7.2f} ms  (gp_s less refits)")
        print("  t (s)   weed cov %   map cov %    RMSE")
        for t in CHECKPOINTS_S:
            row = summary["at_time_s"][str(t)]
            print(
                f"  {t:5d}   {fmt(row['weed_coverage_pct']):>9s}   {fmt(row['map_coverage_pct']):>9s}   "
                f"{fmt(row['rmse'], '.4f'):>7s}"
            )
        reach = summary["time_to_weed_coverage_s"]
        print(
            "  time to weed coverage: "
            + ", ".join(f"{lvl} %: {fmt(reach[str(lvl)], '.0f')} s" for lvl in COVERAGE_LEVELS_PCT)
        )
        out[name] = {"wall_s": walls, **summary}
    if args.json:
        args.json.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
