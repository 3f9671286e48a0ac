"""The sweep's figures: mean ± std curves, the per-stage time breakdown, trajectory panels."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection

LABELS = {
    "weed_coverage_pct": "weed coverage (%)",
    "map_coverage_pct": "map coverage (%)",
    "cell_rmse": "RMSE on the grid's cells (weed fraction)",
    "zone_recall_pct": "weed inside a treatment zone (%)",
    "sprayed_pct": "field sprayed (%)",
    "mean_variance": "mean posterior variance",
}
LOG_SCALE = ("mean_variance",)  # spans orders of magnitude within a mission
STAGE_LABELS = {"gp": "GP", "representation": "representation", "planning": "planning", "travel": "travel"}


def _save(fig: plt.Figure, stem: Path, *, dpi: int = 120) -> list[Path]:
    out = []
    for suffix in (".png", ".svg"):
        path = stem.with_suffix(suffix)
        fig.savefig(path, dpi=dpi)
        out.append(path)
    plt.close(fig)
    return out


def plot_curves(
    times_s: np.ndarray,
    curves: dict[str, dict[str, tuple[np.ndarray, np.ndarray, int]]],
    title: str,
    stem: Path,
) -> list[Path]:
    """``curves[metric][method] = (mean, std, n_runs)``: a 2 × 3 panel, one line per method
    with its ± std band."""
    fig, axes = plt.subplots(2, 3, figsize=(15, 7.5), constrained_layout=True)
    for ax, metric in zip(axes.ravel(), LABELS):
        for i, (method, (mean, std, n)) in enumerate(curves.get(metric, {}).items()):
            colour = f"C{i % 10}"
            low = mean - std
            if metric in LOG_SCALE:  # a band below zero has no place on a log axis
                low = np.maximum(low, 0.5 * mean)
            ax.plot(times_s, mean, color=colour, label=f"{method} (n={n})")
            ax.fill_between(times_s, low, mean + std, color=colour, alpha=0.18, linewidth=0)
        ax.set_xlabel("mission time (s)")
        ax.set_ylabel(LABELS[metric])
        if metric in LOG_SCALE:
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"{title}: mean ± std over runs")
    return _save(fig, stem)


def plot_time_breakdown(breakdown: dict[str, dict[str, float]], title: str, stem: Path) -> list[Path]:
    """``breakdown[method][stage]`` mean seconds per run: the compute stages stacked (GP,
    representation, planning) beside the travel, one bar per method."""
    methods = list(breakdown)
    fig, (ax_c, ax_t) = plt.subplots(1, 2, figsize=(max(9.0, 2.2 * len(methods) + 3), 4.8), constrained_layout=True)
    bottom = np.zeros(len(methods))
    for i, (stage, label) in enumerate(STAGE_LABELS.items()):
        values = np.array([breakdown[m].get(stage, 0.0) for m in methods])
        if stage == "travel":
            ax_t.bar(methods, values, color=f"C{i}")
            continue
        ax_c.bar(methods, values, bottom=bottom, label=label, color=f"C{i}")
        bottom += values
    ax_c.set_ylabel("compute, seconds per mission (mean)")
    ax_c.set_title("compute per stage")
    ax_c.legend()
    ax_t.set_ylabel("travel, seconds per mission (mean)")
    ax_t.set_title("travel")
    for ax in (ax_c, ax_t):
        ax.tick_params(axis="x", labelrotation=20)
    fig.suptitle(f"{title}: where the mission time goes")
    return _save(fig, stem)


def plot_trajectories(
    background_rgb: np.ndarray,
    extent_m: tuple[float, float, float, float],
    paths: dict[str, tuple[np.ndarray, np.ndarray]],
    title: str,
    stem: Path,
) -> list[Path]:
    """``paths[method] = (xy_m (n, 2), t_s (n,))``: one panel per method, the path coloured by
    mission time over the field, start green and end red."""
    n = max(1, len(paths))
    cols = min(n, 3)
    rows = (n + cols - 1) // cols
    width, height = extent_m[1] - extent_m[0], extent_m[3] - extent_m[2]
    panel_w = 4.5
    panel_h = max(2.5, min(7.0, panel_w * height / max(width, 1e-9)))
    fig, axes = plt.subplots(
        rows, cols, figsize=(panel_w * cols, panel_h * rows + 0.6), squeeze=False, constrained_layout=True
    )
    t_max = max((float(t.max()) for _, t in paths.values() if t.size), default=1.0)
    line = None
    for ax, (method, (xy, t)) in zip(axes.ravel(), paths.items()):
        ax.imshow(background_rgb, extent=extent_m, origin="lower")
        if xy.shape[0] > 1:
            segments = np.stack([xy[:-1], xy[1:]], axis=1)
            line = LineCollection(list(segments), cmap="viridis", linewidths=1.3)
            line.set_array(t[:-1])
            line.set_clim(0.0, t_max)
            ax.add_collection(line)
        if xy.shape[0]:
            ax.plot(*xy[0], "o", color="lime", markersize=6)
            ax.plot(*xy[-1], "s", color="red", markersize=6)
        ax.set_title(method, fontsize=9)
        ax.set_xlim(extent_m[0], extent_m[1])
        ax.set_ylim(extent_m[2], extent_m[3])
        ax.set_aspect("equal")
    for ax in axes.ravel()[len(paths) :]:
        ax.axis("off")
    if line is not None:
        fig.colorbar(line, ax=axes.ravel().tolist(), label="mission time (s)", shrink=0.8)
    fig.suptitle(title)
    return _save(fig, stem, dpi=80)


def slug(text: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in text).strip("_").lower() or "field"


def stack_paths(steps: Sequence[dict]) -> tuple[np.ndarray, np.ndarray]:
    xy = np.array([[s["x_m"], s["y_m"]] for s in steps], dtype=float).reshape(-1, 2)
    t = np.array([s["budget_used_s"] for s in steps], dtype=float)
    return xy, t
