"""``weedmap-agent report SWEEP_DIR``: the paper's figures and a markdown table from a sweep.

Per field, and pooled over fields when there are several: mean ± std curves of weed coverage,
map coverage, RMSE and mean posterior variance against mission time, one line per method; the
stacked per-stage time breakdown; a trajectory panel (the first finished run of each method,
coloured by time); and ``report.md`` with t50/t80/t95 and weed coverage at fixed times
(mean ± std, with how many runs reached a level when not all did), the ratios of t80 to the
lawnmower's and the oracle's (paired run by run on the same field, start point and seed), and the
number of runs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml

from agent.journal import read_log
from agent.lab import aggregate as agg
from agent.lab.figures import (
    plot_curves,
    plot_time_breakdown,
    plot_trajectories,
    slug,
    stack_paths,
)
from agent.lab.results import CHECKPOINTS_S, read_table

STAGES = ("gp", "representation", "planning", "travel")
TRAJECTORY_BACKGROUND_PX = 450  # the field under the trajectory panels, longer side


class _Logs:
    """Each run's step records, read once."""

    def __init__(self, sweep_dir: Path) -> None:
        self._dir = sweep_dir / "runs"
        self._cache: dict[str, list[dict[str, Any]]] = {}

    def steps(self, run_id: str) -> list[dict[str, Any]]:
        if run_id not in self._cache:
            path = self._dir / run_id / "log.jsonl"
            records = read_log(path) if path.is_file() else []
            self._cache[run_id] = [r for r in records if r.get("kind") == "step"]
        return self._cache[run_id]


def _curves(
    per_method: dict[str, list[dict[str, Any]]], logs: _Logs, times_s: np.ndarray
) -> dict[str, dict[str, tuple[np.ndarray, np.ndarray, int]]]:
    out: dict[str, dict[str, tuple[np.ndarray, np.ndarray, int]]] = {}
    for metric in agg.CURVES:
        for method, rows in per_method.items():
            runs = [agg.curve_on(times_s, logs.steps(r["run_id"]), metric) for r in rows]
            runs = [c for c in runs if not np.all(np.isnan(c))]
            if runs:
                mean, std = agg.mean_std(runs)
                out.setdefault(metric, {})[method] = (mean, std, len(runs))
    return out


def _breakdown(per_method: dict[str, list[dict[str, Any]]]) -> dict[str, dict[str, float]]:
    return {
        method: {s: agg.stat(r.get(f"{s}_total_s") for r in rows).mean for s in STAGES}
        for method, rows in per_method.items()
    }


def _field_background(sweep_dir: Path, run_id: str) -> tuple[np.ndarray, tuple[float, float, float, float]] | None:
    from agent.app.ground import field_preview, load_field, mission_ground
    from agent.config import ConfigError, parse_mission

    path = sweep_dir / "runs" / run_id / "mission.yaml"
    try:
        mission = parse_mission(yaml.safe_load(path.read_text(encoding="utf-8")), source=str(path))
        if mission.area is not None:  # the world placed under the area
            _, world = mission_ground(mission)
            if world is None:
                return None
            field = world.field
        else:
            field = load_field(mission)
    except (OSError, ConfigError):
        return None
    return field_preview(field, max_px=TRAJECTORY_BACKGROUND_PX), (0.0, field.width_m, 0.0, field.height_m)


def _table(per_method: dict[str, list[dict[str, Any]]], budget_s: float) -> list[str]:
    methods = list(per_method)
    lawnmower, oracle = agg.reference(methods, "lawnmower"), agg.reference(methods, "oracle")
    times = [t for t in CHECKPOINTS_S if t <= budget_s]
    head = ["method", "runs", "t50 (s)", "t80 (s)", "t95 (s)"]
    refs = [(name, m) for name, m in (("lawnmower", lawnmower), ("oracle", oracle)) if m is not None]
    head += [f"t80 ÷ {name}" for name, _ in refs]
    head += [f"weed % at {t} s" for t in times]
    head += [
        "final weed %",
        "final map %",
        "final RMSE (cells)",
        "weed in zones %",
        "sprayed %",
        "truth's zones sprayed %",
        "a perfect map's good zones sprayed %",
        "good zones at (s)",
        "compute % of budget",
        "budget left (s)",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for method, rows in per_method.items():
        cells = [method, str(len(rows))]
        cells += [agg.stat(r.get(f"t{lvl}_s") for r in rows).show() for lvl in (50, 80, 95)]
        cells += [agg.paired_ratio(rows, per_method[ref], "t80_s").show(".2f") for _, ref in refs]
        cells += [agg.stat(r.get(f"weed_coverage_pct_at_{t}s") for r in rows).show(".1f") for t in times]
        cells += [
            agg.stat(r.get(k) for r in rows).show(spec)
            for k, spec in (
                ("weed_coverage_pct", ".1f"),
                ("map_coverage_pct", ".1f"),
                ("cell_rmse", ".4f"),
                ("zone_recall_pct", ".1f"),
                ("sprayed_pct", ".1f"),
                ("oracle_sprayed_pct", ".1f"),
                ("perfect_map_good_sprayed_pct", ".1f"),
                ("time_to_prescription_s", ".0f"),
                ("compute_share_of_budget_pct", ".1f"),
                ("budget_left_s", ".0f"),
            )
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def write_report(sweep_dir: Path, out_dir: Path) -> list[Path]:
    """Write the figures (PNG and SVG) and ``report.md`` of the sweep in ``sweep_dir``."""
    rows = read_table(sweep_dir / "results.csv")
    logs = _Logs(sweep_dir)
    for row in rows:  # every run's log read (and refused if damaged) before anything is written
        if row.get("status") == "ok":
            logs.steps(str(row["run_id"]))
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    failed = [r for r in rows if r.get("status") != "ok"]
    md = [
        f"# Sweep report: {sweep_dir.name}",
        "",
        (
            f"{len(rows) - len(failed)} runs finished, {len(failed)} failed. Times are mission seconds; "
            "each cell is mean ± std over the runs (start points, seeds); `(k/n)` says how many runs "
            "reached a level when not all did; ratios are paired run by run (same field, start, seed). "
            "RMSE (cells) is every planner's map against each grid cell's weed share; the zones are the "
            "treatment zones the final map gives (export's threshold and buffer, drawn from the frames' own "
            "weed share where they looked and the map's mean elsewhere); good zones at: the first "
            "time they held 95 % of the weed while spraying at most 1.2 times the truth's own zones."
        ),
        "",
    ]
    for field, per_method in agg.groups(rows).items():
        budget_s = max(float(r["budget_s"]) for rs in per_method.values() for r in rs)
        times_s = agg.time_grid(budget_s)
        stem = out_dir / slug(field)
        md += [f"## {field}", ""]
        md += _table(per_method, budget_s)
        curves = plot_curves(times_s, _curves(per_method, logs, times_s), field, stem.with_name(f"curves_{stem.name}"))
        breakdown = plot_time_breakdown(_breakdown(per_method), field, stem.with_name(f"time_{stem.name}"))
        written += curves + breakdown
        md += ["", f"![curves]({curves[0].name})", "", f"![time breakdown]({breakdown[0].name})", ""]
        if field != agg.POOLED:
            first = {m: rs[0] for m, rs in per_method.items()}
            background = _field_background(sweep_dir, next(iter(first.values()))["run_id"])
            if background is not None:
                paths = {m: stack_paths(logs.steps(r["run_id"])) for m, r in first.items()}
                panel = plot_trajectories(
                    *background, paths, f"{field}: one run per method", stem.with_name(f"trajectories_{stem.name}")
                )
                written += panel
                md += [f"![trajectories]({panel[0].name})", ""]
    if failed:
        md += (
            ["## Failed runs", ""]
            + [
                f"- `{r['run_id']}` ({r.get('method')}, {r.get('field')}): "
                f"{str(r.get('error') or '').splitlines()[0] if r.get('error') else ''}"
                for r in failed
            ]
            + [""]
        )
    report = out_dir / "report.md"
    report.write_text("\n".join(md), encoding="utf-8")
    return [report] + written
