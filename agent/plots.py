"""PNG figures of a mission: metric curves, the trajectory over the field, the final posterior."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from agent.mapping.grid import Grid  # noqa: E402
from agent.metrics import StepMetrics  # noqa: E402

_CURVES = (
    ("weed_coverage_pct", "weed coverage (%)"),
    ("map_coverage_pct", "map coverage (%)"),
    ("rmse", "RMSE (weed fraction)"),
    ("mean_variance", "mean posterior variance"),
)


def plot_metrics(runs: dict[str, Sequence[StepMetrics]], path: Path) -> None:
    """The four metric curves against mission time, one line per run."""
    fig, axes = plt.subplots(2, 2, figsize=(10, 7), constrained_layout=True)
    for ax, (key, label) in zip(axes.ravel(), _CURVES):
        for name, steps in runs.items():
            t = [s.budget_used_s for s in steps]
            v = [getattr(s, key) for s in steps]
            if all(x is None for x in v):
                continue
            ax.plot(t, [np.nan if x is None else x for x in v], label=name)
        ax.set_xlabel("mission time (s)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    if len(runs) > 1:
        axes[0, 0].legend()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_trajectory(
    background_rgb: np.ndarray,
    extent_m: tuple[float, float, float, float],
    trajectory_m: np.ndarray,
    path: Path,
    *,
    footprint_m: float | None = None,
) -> None:
    """The path flown over the field: start green, end red; ``background_rgb`` row 0 is south."""
    fig, ax = plt.subplots(figsize=(8, 8), constrained_layout=True)
    ax.imshow(background_rgb, origin="lower", extent=extent_m, interpolation="nearest")
    if len(trajectory_m):
        # The last point is the landing after the return to launch: drawn dashed.
        flown = trajectory_m[:-1] if len(trajectory_m) > 1 else trajectory_m
        ax.plot(flown[:, 0], flown[:, 1], "-", color="#ffd23f", lw=1.2, alpha=0.9)
        ax.plot(flown[:, 0], flown[:, 1], ".", color="#ffd23f", ms=3)
        if len(trajectory_m) > 1:
            ax.plot(trajectory_m[-2:, 0], trajectory_m[-2:, 1], "--", color="white", lw=1.0, label="return to launch")
        ax.plot(*flown[0], "o", color="#2ecc40", ms=10, mec="white", label="start")
        ax.plot(*flown[-1], "s", color="#ff4136", ms=9, mec="white", label="end")
        ax.legend(loc="upper right")
    title = f"{len(trajectory_m)} positions"
    if footprint_m:
        title += f", footprint {footprint_m:.2f} m"
    ax.set_title(title)
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_posterior(grid: Grid, mean_map: np.ndarray, var_map: np.ndarray, field_mask: np.ndarray, path: Path) -> None:
    """The final posterior mean and variance over the field (cells outside the field greyed out)."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.5), constrained_layout=True)
    for ax, data, title, cmap in (
        (axes[0], mean_map, "posterior mean (weed fraction)", "magma"),
        (axes[1], var_map, "posterior variance", "viridis"),
    ):
        shown = np.ma.masked_where(~field_mask, data)
        im = ax.imshow(shown, origin="lower", extent=grid.extent_m, cmap=cmap, interpolation="nearest")
        ax.set_facecolor("#cccccc")
        ax.set_title(title)
        ax.set_xlabel("x east (m)")
        ax.set_ylabel("y north (m)")
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_area_plan(
    outline_m: object,
    exclusions_m: Sequence[object],
    flyable_m: object,
    lanes_m: np.ndarray,
    start_m: tuple[float, float],
    path: Path,
    *,
    title: str,
) -> None:
    """The mission's area before the flight (field metres): the boundary, each no-fly zone grown
    by its margin, the fence, the take-off point and the lawnmower's frames in their order."""
    import shapely

    fig, ax = plt.subplots(figsize=(8, 6.5), constrained_layout=True)

    def rings(geom: object) -> list[np.ndarray]:
        parts = getattr(geom, "geoms", [geom])
        out = []
        for p in parts:
            out.append(np.asarray(p.exterior.coords))
            out += [np.asarray(i.coords) for i in p.interiors]
        return out

    for k, ring in enumerate(rings(flyable_m)):
        ax.plot(ring[:, 0], ring[:, 1], color="tab:orange", lw=1.0, ls="--", label="fence" if k == 0 else None)
    outline = np.asarray(shapely.get_exterior_ring(outline_m).coords)
    ax.fill(outline[:, 0], outline[:, 1], color="#d8e8c8", zorder=0)
    ax.plot(outline[:, 0], outline[:, 1], color="darkgreen", lw=1.6, label="boundary")
    for k, zone in enumerate(exclusions_m):
        ring = np.asarray(shapely.get_exterior_ring(zone).coords)
        ax.fill(
            ring[:, 0], ring[:, 1], color="tab:red", alpha=0.35, label="no-fly zone (with margin)" if k == 0 else None
        )
    if len(lanes_m):
        ax.plot(lanes_m[:, 0], lanes_m[:, 1], color="tab:blue", lw=0.6, alpha=0.7, label="lawnmower route")
    ax.plot(*start_m, marker="^", color="black", ms=9, ls="none", label="take-off")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8, framealpha=0.9)
    fig.savefig(path, dpi=110)
    plt.close(fig)
