"""The figures of one run, and the sweep's results table (``results.csv``, one row per run).

A run's row holds every axis value, the final figures, the times to 50/80/95 % weed coverage,
the figures at fixed mission times, the compute of each stage, the wall time and the host.
The same row is kept in the run's directory (``result.json``): the table is rebuilt from those,
so a sweep that was killed loses no finished run.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agent.metrics import StepMetrics
from agent.report import COVERAGE_LEVELS_PCT, stage_times, time_to_reach, value_at

CHECKPOINTS_S = (60, 120, 300, 600, 900, 1200, 2400)
FIXED = ("run_id", "status", "error", "method", "field", "start_x_m", "start_y_m")
TEXT = ("run_id", "status", "error", "method", "field", "stop_reason", "host")
STAGES = ("gp_s", "representation_s", "planning_s", "travel_s", "charged_compute_s")


def run_figures(steps: Sequence[StepMetrics], summary: dict[str, Any]) -> dict[str, Any]:
    """The figures of a finished run, flat: final values, t50/t80/t95, values at fixed times,
    per-stage compute totals and the median step."""
    out: dict[str, Any] = {
        key: summary[key]
        for key in (
            "stop_reason",
            "steps",
            "observations",
            "budget_s",
            "budget_used_s",
            "budget_left_s",
            "weed_coverage_pct",
            "map_coverage_pct",
            "rmse",
            "mean_variance",
            "distance_m",
            "compute_share_of_budget_pct",
        )
    }
    for key in (
        "cell_rmse",
        "zone_recall_pct",
        "sprayed_pct",
        "oracle_zone_recall_pct",
        "oracle_sprayed_pct",
        "perfect_map_good_recall_pct",
        "perfect_map_good_sprayed_pct",
        "time_to_prescription_s",
    ):
        out[key] = summary.get(key)
    for level in COVERAGE_LEVELS_PCT:
        out[f"t{level}_s"] = time_to_reach(steps, "weed_coverage_pct", level)
    for t in CHECKPOINTS_S:
        out[f"weed_coverage_pct_at_{t}s"] = value_at(steps, "weed_coverage_pct", t)
        out[f"map_coverage_pct_at_{t}s"] = value_at(steps, "map_coverage_pct", t)
        out[f"rmse_at_{t}s"] = value_at(steps, "rmse", t)
        for key in ("cell_rmse", "zone_recall_pct", "sprayed_pct"):
            out[f"{key}_at_{t}s"] = value_at(steps, key, t)
    stages = stage_times(steps)
    for key in STAGES:
        out[f"{key.removesuffix('_s')}_total_s"] = stages[key]["total"]
    out["step_compute_median_ms"] = 1e3 * stages["step_compute_s"]["median"]
    out["step_compute_p95_ms"] = 1e3 * stages["step_compute_s"]["p95"]
    return out


def make_row(
    *,
    run_id: str,
    status: str,
    error: str | None,
    method: str,
    field: str,
    axes: dict[str, Any],
    start_m: tuple[float, float] | None,
    figures: dict[str, Any] | None,
    wall_s: float | None,
    host: str | None,
) -> dict[str, Any]:
    row: dict[str, Any] = {
        "run_id": run_id,
        "status": status,
        "error": error,
        "method": method,
        "field": field,
        "start_x_m": None if start_m is None else start_m[0],
        "start_y_m": None if start_m is None else start_m[1],
    }
    row.update({key: value for key, value in axes.items()})
    row.update(figures or {})
    row["wall_s"] = wall_s
    row["host"] = host
    return row


def _cell(value: Any) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return ""
    if isinstance(value, (list, dict)):
        return json.dumps(value, separators=(",", ":"))
    return str(value)


def write_table(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    """``rows`` as CSV (atomically): the fixed columns first, then every other column in order
    of first appearance. Lists are JSON; missing values are empty cells."""
    columns = list(FIXED)
    for row in rows:
        columns += [k for k in row if k not in columns]
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _cell(row.get(k)) for k in columns})
    tmp.replace(path)


def _value(column: str, text: str) -> Any:
    if text == "":
        return None
    if column in TEXT:
        return text
    if text[0] in "[{":
        return json.loads(text)
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


MAX_TABLE_BYTES = 200_000_000  # a results.csv: about 2 kB a run, and at most MAX_RUNS runs
STATUSES = ("ok", "failed")


class ResultsError(ValueError):
    """A ``results.csv`` that is not one a sweep wrote: the message names the file, the line and
    the column, and what was expected."""


NUMBER_COLUMNS = (
    "start_x_m",
    "start_y_m",
    "wall_s",
    "steps",
    "observations",
    "distance_m",
    "rmse",
    "cell_rmse",
    "mean_variance",
)
NUMBER_PREFIXES = (
    "budget_",
    "weed_coverage_pct",
    "map_coverage_pct",
    "rmse_at_",
    "cell_rmse_at_",
    "step_compute_",
    "time_to_",
)


def _figure_column(column: str) -> bool:
    """A column the table's figures fill with numbers (not an axis, which may hold anything)."""
    return (
        column in NUMBER_COLUMNS
        or column.startswith(NUMBER_PREFIXES)
        or column.endswith(("_total_s", "_pct"))
        or (column.startswith("t") and column.endswith("_s") and column[1:-2].isdigit())
    )


def read_table(path: Path) -> list[dict[str, Any]]:
    """The rows of a ``results.csv``, numbers and lists parsed back, empty cells as None;
    ``ResultsError`` for a table a sweep could not have written (too large, a missing column, a
    row with more cells than columns, a figure that is not a finite number, a status other than
    ok or failed, a cell that is not the JSON it starts as)."""
    size = path.stat().st_size
    if size > MAX_TABLE_BYTES:
        raise ResultsError(f"{path}: {size} bytes, more than the {MAX_TABLE_BYTES} a sweep's table can hold")
    rows: list[dict[str, Any]] = []
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            missing = [c for c in FIXED if c not in (reader.fieldnames or [])]
            if missing:
                raise ResultsError(f"{path}: no column {', '.join(missing)}; a sweep's table has {', '.join(FIXED)}")
            for row in reader:
                line = reader.line_num
                if None in row:
                    raise ResultsError(
                        f"{path}, line {line}: more cells than the {len(reader.fieldnames or [])} columns"
                    )
                rows.append({k: _checked(path, line, k, v) for k, v in row.items()})
    except UnicodeDecodeError as exc:
        raise ResultsError(f"{path}: not UTF-8 text ({exc.reason})") from None
    except csv.Error as exc:
        raise ResultsError(f"{path}: not a CSV table ({exc})") from None
    return rows


def _checked(path: Path, line: int, column: str, text: str | None) -> Any:
    where = f"{path}, line {line}, column {column}"
    if text is None:
        raise ResultsError(f"{where}: the row ends before it")
    try:
        value = _value(column, text)
    except json.JSONDecodeError as exc:
        raise ResultsError(f"{where}: {text[:40]!r} is not the JSON it starts as ({exc.msg})") from None
    if column == "status" and value not in STATUSES:
        raise ResultsError(f"{where}: {text[:40]!r}, expected one of {', '.join(STATUSES)}")
    if value is not None and _figure_column(column):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ResultsError(f"{where}: {text[:40]!r} is not a finite number")
    return value
