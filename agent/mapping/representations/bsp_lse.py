"""BSP least-squared-error tree (Radha et al. 1991): recursive binary splits of convex polygons.

The root region is the whole grid (a rectangle). A region that is not homogeneous is cut by the
straight line that minimises the summed squared error of its two halves, and both halves are
treated the same way, until the maximum depth (the paper: 9) or the homogeneity criterion (the
paper: 2e-4) stops it. Every region is the intersection of the grid with the half-planes of its
ancestors' lines, so it is a convex polygon, digitised to the grid cells whose centres it holds.

Line candidates are sampled over the (θ, ρ) parameter domain: ρ exhaustively at pixel resolution
for every orientation (``lines.LineSearch`` gets all offsets of one orientation from one sort),
θ coarse-to-fine. Radha et al. prune candidate lines with thresholds on their LPL transform; here
the domain is pruned instead by keeping, per region, only the best of ``n_orientations`` coarse
orientations and refining around it with ``n_refinements`` finer ones (half and quarter steps).
All regions of one depth are searched together.

Homogeneity is the shared test of ``homogeneity.py`` (mean, and variance when given).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent.mapping.grid import Grid
from agent.mapping.representations.base import Partition, RepresentationError, check_maps
from agent.mapping.representations.homogeneity import group_error, scaled_channels
from agent.mapping.representations.lines import LineSearch, far_side, pixel_xy


@dataclass(frozen=True)
class BspLseSettings:
    """BSP-LSE parameters: ``max_depth`` 9 and ``mean_threshold`` 2e-4 are the paper's.

    ``var_threshold``: within-leaf variance allowed in the variance map relative to its largest
    value (``None`` ignores it; see ``homogeneity.py``).
    ``n_orientations``: coarse orientations in [0, π). ``n_refinements``: finer orientations
    tried around the best coarse one (an even number; offsets ±¼, ±½ … of the coarse step).
    ``min_leaf_px``: fewest cells on each side of a cut.
    """

    max_depth: int = 9
    mean_threshold: float = 2e-4
    var_threshold: float | None = 1e-3
    n_orientations: int = 32
    n_refinements: int = 4
    min_leaf_px: int = 1

    def __post_init__(self) -> None:
        for name in ("max_depth", "n_orientations", "min_leaf_px"):
            if getattr(self, name) < 1:
                raise RepresentationError(f"expected {name} >= 1, got {getattr(self, name)}")
        if self.n_refinements < 0 or self.n_refinements % 2:
            raise RepresentationError(f"expected an even n_refinements >= 0, got {self.n_refinements}")


def build_bsp_lse(
    grid: Grid,
    mean_map: np.ndarray,
    var_map: np.ndarray | None,
    settings: BspLseSettings = BspLseSettings(),
) -> Partition:
    """BSP-LSE partition of ``mean_map`` (``grid.shape``).

    The descriptor holds the tree: cut ``j`` (of ``n_leaves - 1``) is ``lines[j]`` = (cos θ,
    sin θ, ρ px) (float32) and splits leaf ``parent[j]`` (int32), whose cells beyond the line
    become leaf ``j + 1`` (see ``leaves_from_lines``); ``depth`` per leaf (int8).
    """
    mean, var = check_maps(grid, mean_map, var_map)
    chans = scaled_channels(mean, var, settings.mean_threshold, settings.var_threshold)
    flat = chans.reshape(chans.shape[0], -1)
    xy = pixel_xy(grid.shape)
    step = np.pi / settings.n_orientations
    search = LineSearch(xy, flat, np.arange(settings.n_orientations) * step)
    half = settings.n_refinements // 2
    offsets = [sign * step / 2.0 ** (j + 1) for j in range(half) for sign in (-1.0, 1.0)]

    labels = np.zeros(grid.size, dtype=np.int64)
    depth = np.zeros(1, dtype=np.int64)
    lines: list[np.ndarray] = []
    parents: list[np.ndarray] = []
    for level in range(settings.max_depth):
        n_regions = depth.size
        counts, mse = group_error(flat, labels, n_regions)
        split = (mse > 1.0) & (counts >= 2 * settings.min_leaf_px) & (depth == level)
        if not np.any(split):
            break
        regions = np.flatnonzero(split)
        sub = split[labels]
        pix = np.flatnonzero(sub)
        group = np.searchsorted(regions, labels[pix])
        cuts = search.best(pix, group, regions.size, settings.min_leaf_px)
        coarse = np.arctan2(cuts.sin, cuts.cos)
        for off in offsets:
            cuts = cuts.better(search.best_at(pix, group, regions.size, coarse + off, settings.min_leaf_px))
        cut = np.isfinite(cuts.sse)
        if not np.any(cut):
            break
        regions, cos, sin, rho = regions[cut], cuts.cos[cut], cuts.sin[cut], cuts.rho_px[cut]
        keep = cut[group]
        pix, group = pix[keep], np.searchsorted(regions, labels[pix[keep]])
        far = far_side(xy[pix], cos[group], sin[group], rho[group])
        labels[pix[far]] = n_regions + group[far]
        depth[regions] = level + 1
        depth = np.concatenate([depth, np.full(regions.size, level + 1)])
        lines.append(np.stack([cos, sin, rho], axis=1))
        parents.append(regions)

    descriptor: dict[str, np.ndarray] = {
        "lines": np.concatenate(lines).astype(np.float32) if lines else np.zeros((0, 3), np.float32),
        "parent": np.concatenate(parents).astype(np.int32) if parents else np.zeros(0, np.int32),
        "depth": depth.astype(np.int8),
    }
    return Partition.from_index_map(
        grid, labels.reshape(grid.shape), mean, var, snap_centroids=True, descriptor=descriptor
    )


def leaves_from_lines(shape: tuple[int, int], lines: np.ndarray, parent: np.ndarray) -> np.ndarray:
    """The index map ``shape`` that a BSP-LSE descriptor's cuts draw, in cut order.

    Float32 lines reproduce the build's index map except for cells within float32 rounding of
    a line.
    """
    xy = pixel_xy(shape)
    labels = np.zeros(xy.shape[0], dtype=np.int32)
    for j, ((c, s, rho), p) in enumerate(zip(np.asarray(lines, float), parent)):
        member = np.flatnonzero(labels == p)
        beyond = far_side(xy[member], np.full(member.size, c), np.full(member.size, s), np.full(member.size, rho))
        labels[member[beyond]] = j + 1
    return labels.reshape(shape)
