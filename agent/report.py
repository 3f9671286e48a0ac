"""The end of a run: summary figures, and the files a run directory holds besides its log."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from agent.area import MissionArea
from agent.compute.map_state import MapState
from agent.journal import Journal, JournalContents
from agent.metrics import StepMetrics, is_good_prescription
from agent.mission.driver import MissionResult
from agent.mission.resume import earlier_steps
from agent.plots import plot_metrics, plot_posterior, plot_trajectory
from agent.stop_reason import StopReason

CHECKPOINTS_S = (60, 120, 300, 600, 1200, 2400)
COVERAGE_LEVELS_PCT = (50, 80, 95)


def value_at(steps: Sequence[StepMetrics], key: str, t_s: float) -> float | None:
    """The last recorded value of ``key`` at or before mission time ``t_s``."""
    last = None
    for s in steps:
        if s.budget_used_s > t_s:
            break
        last = getattr(s, key)
    return last


def time_to_reach(steps: Sequence[StepMetrics], key: str, level: float) -> float | None:
    """The first mission time at which ``key`` reached ``level``; ``None`` if it never did."""
    for s in steps:
        v = getattr(s, key)
        if v is not None and v >= level:
            return s.budget_used_s
    return None


def stage_times(steps: Sequence[StepMetrics]) -> dict[str, dict[str, float]]:
    """Per-step compute time of each stage: median, 95th percentile and total, in seconds."""
    out = {}
    for key in ("gp_s", "representation_s", "planning_s", "charged_compute_s", "travel_s"):
        v = np.array([getattr(s, key) for s in steps], dtype=float)
        out[key] = {
            "median": float(np.median(v)) if len(v) else 0.0,
            "p95": float(np.percentile(v, 95)) if len(v) else 0.0,
            "total": float(v.sum()),
        }
    step_compute = np.array([s.gp_s + s.representation_s + s.planning_s for s in steps], dtype=float)
    out["step_compute_s"] = {
        "median": float(np.median(step_compute)) if len(step_compute) else 0.0,
        "p95": float(np.percentile(step_compute, 95)) if len(step_compute) else 0.0,
        "total": float(step_compute.sum()),
    }
    return out


def flight_figures(contents: JournalContents) -> list[dict[str, Any]]:
    """Each flight of a run directory's log: its steps and frames, the budget it used, the ground
    it covered, the coverage it ended with, and why it ended ("no end record": it crashed)."""
    ends = {int(r["flight"]): r for r in contents.records if r.get("kind") == "end"}
    by_flight: dict[int, list[dict[str, Any]]] = {}
    for r in contents.steps:
        by_flight.setdefault(int(r.get("flight", 1)), []).append(r)
    out = []
    for flight in sorted(set(by_flight) | set(ends)):
        steps = by_flight.get(flight, [])
        last = steps[-1] if steps else {}
        end = ends.get(flight, {})
        out.append(
            {
                "flight": flight,
                "steps": len(steps),
                "frames": sum(1 for r in steps if "observations" in r),
                "budget_used_s": end.get("budget_used_s", last.get("budget_used_s", 0.0)),
                "distance_m": last.get("distance_m", 0.0),
                "weed_coverage_pct": last.get("weed_coverage_pct"),
                "map_coverage_pct": last.get("map_coverage_pct"),
                "stop_reason": end.get("stop_reason", "no end record"),
            }
        )
    return out


def failed_summary(error: BaseException, budget_s: float, contents: JournalContents) -> dict[str, Any]:
    """The summary of a flight that ended in an error before the mission could sum itself up:
    what the log holds (each flight's figures, the events), and the error."""
    figures = flight_figures(contents)
    events = [r for r in contents.records if r.get("kind") == "event"]
    return {
        "stop_reason": StopReason.ERROR,
        "error": str(error),
        "budget_s": budget_s,
        "flight": figures[-1]["flight"] if figures else 1,
        "flights": figures,
        "events": dict(Counter(str(r.get("event")) for r in events)),
    }


def all_flights(result: MissionResult, contents: JournalContents) -> MissionResult:
    """``result`` with the steps and path of every flight in the log (mission time running on
    from one flight to the next), for the plots of a run of several flights."""
    figures = flight_figures(contents)
    if len(figures) <= 1:
        return result
    offset = {}
    t = 0.0
    for f in figures:
        offset[f["flight"]] = t
        t += float(f["budget_used_s"])
    steps = [replace(m, budget_used_s=m.budget_used_s + offset.get(k, 0.0)) for k, m in earlier_steps(contents)]
    trajectory = np.asarray([(m.x_m, m.y_m) for m in steps] + [tuple(result.trajectory_m[-1])], dtype=float)
    return replace(result, steps=steps, trajectory_m=trajectory)


TRUTH_KEYS = (
    "weed_coverage_pct",
    "map_coverage_pct",
    "rmse",
    "cell_rmse",
    "zone_recall_pct",
    "sprayed_pct",
    "at_time_s",
    "time_to_weed_coverage_s",
    "time_to_prescription_s",
)


def time_to_prescription(steps: Sequence[StepMetrics], oracle_sprayed_pct: float) -> float | None:
    """The first mission time at which the map's zones are a good prescription
    (``is_good_prescription``); ``None`` if they never were."""
    for s in steps:
        if s.zone_recall_pct is None or s.sprayed_pct is None:
            continue
        if is_good_prescription(s.zone_recall_pct, s.sprayed_pct, oracle_sprayed_pct):
            return s.budget_used_s
    return None


def summarize(
    result: MissionResult,
    budget_s: float,
    contents: JournalContents | None = None,
    *,
    area: MissionArea | None = None,
    truth_figures: dict[str, float] | None = None,
    zones_from_frames: bool = True,
) -> dict[str, Any]:
    """The summary of the flight just flown; with the run's log, ``flights`` has every flight's
    figures and ``observations`` counts them all. With ``area``: the figures that need no
    ground truth (``area_figures``, its weed area in the map the zones are drawn from:
    ``zones_from_frames``, ``export.zones_from``). ``truth_figures``: the evaluator's figures of the run as a
    whole (the truth's own prescription), which also give ``time_to_prescription_s``. A flight
    with no truth (a real one) has no truth's figure: its keys are left out, never filled with a
    number made up."""
    out = _summarize(result, budget_s)
    if truth_figures:
        out.update(truth_figures)
        oracle = truth_figures.get("oracle_sprayed_pct")
        if oracle is not None:
            out["time_to_prescription_s"] = time_to_prescription(result.steps, oracle)
    if result.steps and all(s.weed_coverage_pct is None and s.rmse is None for s in result.steps):
        for key in TRUTH_KEYS:
            out.pop(key, None)
    if area is not None:
        out.update(area_figures(result, area, zones_from_frames=zones_from_frames))
    if contents is not None:
        figures = flight_figures(contents)
        out["flight"] = figures[-1]["flight"] if figures else 1
        out["flights"] = figures
    return out


def _summarize(result: MissionResult, budget_s: float) -> dict[str, Any]:
    steps = result.steps
    last = steps[-1] if steps else None
    stages = stage_times(steps)
    return {
        "stop_reason": result.stop_reason,
        "steps": len(steps),
        "observations": last.n_observations if last else 0,
        "budget_s": budget_s,
        "budget_used_s": result.budget_used_s,
        "budget_left_s": max(0.0, budget_s - result.budget_used_s),  # battery left when the mission ended itself
        "compute_share_of_budget_pct": 100.0 * stages["charged_compute_s"]["total"] / budget_s,
        "distance_m": last.distance_m if last else 0.0,
        "weed_coverage_pct": last.weed_coverage_pct if last else None,
        "map_coverage_pct": last.map_coverage_pct if last else None,
        "rmse": last.rmse if last else None,
        "cell_rmse": last.cell_rmse if last else None,
        "zone_recall_pct": last.zone_recall_pct if last else None,
        "sprayed_pct": last.sprayed_pct if last else None,
        "mean_variance": last.mean_variance if last else None,
        "wall_s": result.wall_s,
        "events": dict(Counter(e.kind for e in result.events)),  # what the failsafes did, by kind
        "telemetry": result.telemetry,  # what the backend kept out: implausible, foreign, mode flaps
        "stage_times_s": stages,
        "at_time_s": {
            str(t): {
                "weed_coverage_pct": value_at(steps, "weed_coverage_pct", t),
                "map_coverage_pct": value_at(steps, "map_coverage_pct", t),
                "rmse": value_at(steps, "rmse", t),
                "cell_rmse": value_at(steps, "cell_rmse", t),
                "zone_recall_pct": value_at(steps, "zone_recall_pct", t),
                "sprayed_pct": value_at(steps, "sprayed_pct", t),
            }
            for t in CHECKPOINTS_S
        },
        "time_to_weed_coverage_s": {
            str(level): time_to_reach(steps, "weed_coverage_pct", level) for level in COVERAGE_LEVELS_PCT
        },
        "map": result.state.gp.form(),  # exact, or sparse: its inducing points, when and why it went sparse
        "hyperparameters": {
            "signal_var": result.state.gp.hyper.signal_var,
            "lengthscale": result.state.gp.hyper.lengthscale,
            "noise_var": result.state.gp.hyper.noise_var,
        },
    }


def area_figures(result: MissionResult, area: MissionArea, *, zones_from_frames: bool = True) -> dict[str, Any]:
    """What the map says of the area, no ground truth needed: its size, the share the frames
    have seen, the weed area there (in the map the zones are drawn from: what the frames saw
    where they looked and the posterior mean elsewhere, or with ``zones_from_frames`` False the
    posterior mean alone), and the mean posterior variance."""
    mask = area.field_mask
    cell_m2 = area.grid.cell_m**2
    state = result.state
    mean = np.clip(state.zones_map(area) if zones_from_frames else state.mean_map(area), 0.0, 1.0)
    seen = result.state.coverage.seen
    return {
        "area_m2": float(mask.sum()) * cell_m2,
        "area_seen_pct": 100.0 * float(np.count_nonzero(seen & mask)) / max(1, int(mask.sum())),
        "expected_weed_m2": float(mean[mask].sum()) * cell_m2,
        "area_mean_variance": float(np.asarray(result.state.var_map(area))[mask].mean()),
    }


def save_maps(run_dir: Path, state: MapState, area: MissionArea, trajectory_m: np.ndarray) -> Path:
    """``maps.npz``: the posterior mean and variance on the planner's grid, the map the treatment
    zones are drawn from and the frames' weed and ground per cell under it, the field mask, the
    path flown and the grid's place (what ``export`` reads)."""
    path = run_dir / "maps.npz"
    arrays: dict[str, np.ndarray] = {
        "posterior_mean": state.mean_map(area),
        "posterior_variance": state.var_map(area),
        "zones_mean": state.zones_map(area),
        "field_mask": area.field_mask,
        "trajectory_m": np.asarray(trajectory_m, dtype=float).reshape(-1, 2),
        "grid_origin_m": np.asarray(area.grid.origin_m, dtype=float),
        "grid_cell_m": np.asarray(area.grid.cell_m, dtype=float),
    }
    if state.shares is not None:
        arrays |= {
            "seen_weed_m2": state.shares.weed_m2,
            "seen_m2": state.shares.seen_m2,
            "seen_cover": state.shares.cover,
        }
    np.savez_compressed(path, **arrays)  # type: ignore[arg-type]
    return path


def write_outputs(
    journal: Journal,
    result: MissionResult,
    area: MissionArea,
    summary: dict[str, Any],
    *,
    background_rgb: np.ndarray,
    footprint_m: float,
    name: str,
) -> None:
    """``summary.json``, the final maps (``maps.npz``) and the PNG plots of a run."""
    journal.write_summary(summary)
    mean, var = result.state.mean_map(area), result.state.var_map(area)
    save_maps(journal.path, result.state, area, result.trajectory_m)
    plot_metrics({name: result.steps}, journal.path / "metrics.png")
    extent = (0.0, area.width_m, 0.0, area.height_m)
    plot_trajectory(
        background_rgb, extent, result.trajectory_m, journal.path / "trajectory.png", footprint_m=footprint_m
    )
    plot_posterior(area.grid, mean, var, area.field_mask, journal.path / "posterior.png")
