"""Sweep statistics, pure: curves on a common time grid, mean ± std per group, ratios.

A run's curve is its metric as a step function of mission time (the last value recorded at or
before each time), held after the run ended (a lawnmower that finished keeps its coverage).
Groups are the sweep's methods (planner, representation and the other compared axes), per field
and pooled over fields; replicates (start points, seeds) make the spread.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

CURVES = ("weed_coverage_pct", "map_coverage_pct", "cell_rmse", "zone_recall_pct", "sprayed_pct", "mean_variance")
POOLED = "all fields"


@dataclass(frozen=True)
class Stat:
    """Mean ± sample std of the values that exist, with how many of how many runs gave one."""

    mean: float
    std: float
    n: int
    of: int

    def show(self, spec: str = ".0f") -> str:
        if self.n == 0:
            return "–"
        text = format(self.mean, spec) + (f" ± {format(self.std, spec)}" if self.n > 1 else "")
        return text + (f" ({self.n}/{self.of})" if self.n < self.of else "")


def stat(values: Iterable[Any]) -> Stat:
    vals = list(values)
    ok = np.array([float(v) for v in vals if v is not None and math.isfinite(float(v))], dtype=float)
    if ok.size == 0:
        return Stat(math.nan, math.nan, 0, len(vals))
    std = float(np.std(ok, ddof=1)) if ok.size > 1 else 0.0
    return Stat(float(np.mean(ok)), std, int(ok.size), len(vals))


def curve_on(times_s: np.ndarray, steps: Sequence[dict[str, Any]], key: str) -> np.ndarray:
    """``key`` of the journal's step records as a step function sampled at ``times_s``: the last
    value at or before each time, the first value before it, NaN where a run recorded none."""
    t = np.array([s["budget_used_s"] for s in steps if s.get(key) is not None], dtype=float)
    v = np.array([s[key] for s in steps if s.get(key) is not None], dtype=float)
    if t.size == 0:
        return np.full(times_s.shape, np.nan)
    order = np.argsort(t, kind="stable")
    t, v = t[order], v[order]
    idx = np.searchsorted(t, times_s, side="right") - 1
    return v[np.clip(idx, 0, None)]


def time_grid(budget_s: float, points: int = 241) -> np.ndarray:
    return np.linspace(0.0, budget_s, points)


def mean_std(curves: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Mean and sample std over runs at each time (std 0 for one run)."""
    stack = np.vstack(curves)
    mean = np.nanmean(stack, axis=0)
    std = np.nanstd(stack, axis=0, ddof=1) if stack.shape[0] > 1 else np.zeros(stack.shape[1])
    return mean, std


def groups(rows: Sequence[dict[str, Any]]) -> dict[str, dict[str, list[dict[str, Any]]]]:
    """``{field: {method: [rows]}}`` of the runs that finished, with every field pooled as
    ``POOLED`` too (only when there is more than one field). Methods keep the table's order."""
    out: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for row in rows:
        if row.get("status") != "ok":
            continue
        out.setdefault(str(row["field"]), {}).setdefault(str(row["method"]), []).append(row)
    if len(out) > 1:
        pooled: dict[str, list[dict[str, Any]]] = {}
        for per_method in out.values():
            for method, rs in per_method.items():
                pooled.setdefault(method, []).extend(rs)
        out[POOLED] = pooled
    return out


def reference(methods: Iterable[str], kind: str) -> str | None:
    """The method that is the ``kind`` baseline (``lawnmower``, ``oracle``), if the sweep has one."""
    for m in methods:
        if m.split(" ")[0] == kind:
            return m
    return None


def ratio(a: Stat, b: Stat) -> float | None:
    """Ratio of means, or None when either is missing."""
    if a.n == 0 or b.n == 0 or b.mean == 0:
        return None
    return a.mean / b.mean


def paired_ratio(rows_a: Sequence[dict[str, Any]], rows_b: Sequence[dict[str, Any]], key: str) -> Stat:
    """``key`` of ``rows_a`` over ``key`` of ``rows_b`` run by run, pairing runs on the same
    field, start point and seed: mean ± std of those ratios."""

    def pair_key(r: dict[str, Any]) -> tuple[Any, ...]:
        return (r.get("field"), r.get("start_x_m"), r.get("start_y_m"), r.get("seed"), r.get("field.synthetic.seed"))

    by_key = {pair_key(r): r for r in rows_b}
    ratios = []
    for r in rows_a:
        other = by_key.get(pair_key(r))
        if other is None:
            continue
        a, b = r.get(key), other.get(key)
        ratios.append(None if a is None or b is None or b == 0 else a / b)
    return stat(ratios)
