"""Wedgelet partition (Donoho 1999; Gao et al. 2008 for images): a quadtree whose squares may be
cut once by a straight line.

Top-down over the dyadic squares of the grid (a square of side ``2**k`` cells covering the grid;
squares are clipped to it): a homogeneous square is a leaf; a non-homogeneous square is searched
for its best straight dividing line — ``n_orientations`` orientations in [0, π), every offset at
pixel resolution (``lines.LineSearch``) — and when the two halves together meet the threshold
(their summed squared error per cell is at most the homogeneity threshold) the square becomes
two wedge leaves; otherwise it splits into four and the children are treated the same way, down
to ``min_side_px``. Squares that no two-part split of their values could make homogeneous
(``lines.two_piece_sse_bound``, a lower bound on every line's error) skip the line search: the
result is the same, the large squares of the first levels cost one sort instead of one per
orientation. Leaves are therefore squares or the two halves of a square cut by a line.

Homogeneity is the shared test of ``homogeneity.py`` (mean, and variance when given).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent.mapping.grid import Grid
from agent.mapping.representations.base import (
    Partition,
    RepresentationError,
    check_maps,
    compact_labels,
)
from agent.mapping.representations.homogeneity import group_error, scaled_channels
from agent.mapping.representations.lines import LineSearch, far_side, pixel_xy, two_piece_sse_bound

_BOUND_MARGIN = 1e-6  # relative slack on the lower bound, against rounding in the sums


@dataclass(frozen=True)
class WedgeletSettings:
    """Wedgelet parameters (the paper gives none; these are documented defaults).

    ``mean_threshold``: largest within-leaf variance of the mean map (the paper's BSP-LSE
    homogeneity, 2e-4, used for every top-down representation). ``var_threshold``: the same for
    the variance map relative to its largest value (``None`` ignores it). ``max_depth``: deepest
    quadtree level below the root square. ``min_side_px``: smallest square side.
    ``n_orientations``: sampled line orientations in [0, π). ``min_wedge_side_px``: smallest square a line may cut.
    """

    mean_threshold: float = 2e-4
    var_threshold: float | None = 1e-3
    max_depth: int = 8
    min_side_px: int = 2
    n_orientations: int = 24
    min_wedge_side_px: int = 4

    def __post_init__(self) -> None:
        for name in ("max_depth", "min_side_px", "n_orientations", "min_wedge_side_px"):
            if getattr(self, name) < 1:
                raise RepresentationError(f"expected {name} >= 1, got {getattr(self, name)}")


def build_wedgelet(
    grid: Grid,
    mean_map: np.ndarray,
    var_map: np.ndarray | None,
    settings: WedgeletSettings = WedgeletSettings(),
) -> Partition:
    """Wedgelet partition of ``mean_map`` (``grid.shape``), optionally also homogeneous in ``var_map``.

    The descriptor holds per leaf ``square`` = (level, row, col) of its dyadic square (int16) and,
    for wedge leaves, the cut line ``line`` = (cos θ, sin θ, ρ px) (float32) and the side (int8).
    """
    mean, var = check_maps(grid, mean_map, var_map)
    chans = scaled_channels(mean, var, settings.mean_threshold, settings.var_threshold)
    ny, nx = grid.shape
    flat = chans.reshape(chans.shape[0], -1)
    xy = pixel_xy(grid.shape)
    angles = np.arange(settings.n_orientations) * (np.pi / settings.n_orientations)
    search = LineSearch(xy, flat, angles)
    iy, ix = np.indices(grid.shape)
    iy, ix = iy.ravel(), ix.ravel()

    root_side = 1 << int(np.ceil(np.log2(max(ny, nx))))
    labels = np.full(ny * nx, -1, dtype=np.int64)
    next_label = 0
    squares: list[np.ndarray] = []  # per leaf (level, row, col)
    lines: list[np.ndarray] = []  # per leaf (cos, sin, rho px, side); side -1 for a square
    active = np.arange(ny * nx)
    level = 0
    while active.size:
        side = root_side >> level
        bx = ix[active] // side
        by = iy[active] // side
        key = by * (root_side // side + 1) + bx
        uniq, block = np.unique(key, return_inverse=True)
        n_blocks = uniq.size
        counts, mse = group_error(flat[:, active], block, n_blocks)
        first = np.unique(block, return_index=True)[1]
        rows, cols = by[first], bx[first]
        leaf_square = mse <= 1.0
        last = level >= settings.max_depth or side // 2 < settings.min_side_px
        wedge = np.zeros(n_blocks, dtype=bool)
        hopeful = ~leaf_square
        if side >= settings.min_wedge_side_px and np.any(hopeful):
            # no line can make a square homogeneous when even the best value split cannot
            bound = two_piece_sse_bound(flat[:, active], block, n_blocks)
            hopeful &= bound <= counts * (1.0 + _BOUND_MARGIN)
        if side >= settings.min_wedge_side_px and np.any(hopeful):
            todo = hopeful[block]
            sub_blocks, sub_group = np.unique(block[todo], return_inverse=True)
            cuts = search.best(active[todo], sub_group, sub_blocks.size)
            fits = cuts.sse / counts[sub_blocks] <= 1.0
            wedge[sub_blocks[fits]] = True
            in_wedge = wedge[block]
            pix = active[in_wedge]
            g = np.searchsorted(sub_blocks, block[in_wedge])
            far = far_side(xy[pix], cuts.cos[g], cuts.sin[g], cuts.rho_px[g])
            wedge_ids = np.flatnonzero(wedge)
            labels[pix] = next_label + 2 * np.searchsorted(wedge_ids, block[in_wedge]) + far
            gi = np.repeat(np.searchsorted(sub_blocks, wedge_ids), 2)
            wb = np.repeat(wedge_ids, 2)
            squares.append(np.stack([np.full(wb.size, level), rows[wb], cols[wb]], axis=1))
            halves = np.tile([0.0, 1.0], wedge_ids.size)
            lines.append(np.stack([cuts.cos[gi], cuts.sin[gi], cuts.rho_px[gi], halves], axis=1))
            next_label += 2 * wedge_ids.size
        done = leaf_square | (last & ~wedge)
        done_ids = np.flatnonzero(done)
        in_done = done[block]
        labels[active[in_done]] = next_label + np.searchsorted(done_ids, block[in_done])
        squares.append(np.stack([np.full(done_ids.size, level), rows[done_ids], cols[done_ids]], axis=1))
        no_line = np.zeros((done_ids.size, 4))
        no_line[:, 3] = -1.0
        lines.append(no_line)
        next_label += done_ids.size
        active = active[~(done | wedge)[block]]
        level += 1

    index_map = compact_labels(labels.reshape(grid.shape))
    # compact_labels keeps label order, so the per-leaf rows stay aligned
    descriptor: dict[str, np.ndarray] = {
        "square": np.concatenate(squares).astype(np.int16),
        "line": np.concatenate(lines).astype(np.float32),
    }
    return Partition.from_index_map(grid, index_map, mean, var, snap_centroids=True, descriptor=descriptor)


def leaves_from_descriptor(shape: tuple[int, int], square: np.ndarray, line: np.ndarray) -> np.ndarray:
    """The index map ``shape`` that a wedgelet descriptor draws (leaf ``i`` = row ``i``)."""
    ny, nx = shape
    root_side = 1 << int(np.ceil(np.log2(max(ny, nx))))
    xy = pixel_xy(shape)
    iy, ix = np.indices(shape)
    iy, ix = iy.ravel(), ix.ravel()
    labels = np.full(ny * nx, -1, dtype=np.int32)
    for i, ((level, row, col), (c, s, rho, half)) in enumerate(zip(square, np.asarray(line, float))):
        side = root_side >> int(level)
        member = (iy // side == row) & (ix // side == col)
        if half >= 0:
            idx = np.flatnonzero(member)
            beyond = far_side(xy[idx], np.full(idx.size, c), np.full(idx.size, s), np.full(idx.size, rho))
            member[idx[beyond != bool(half)]] = False
        labels[member] = i
    return labels.reshape(shape)
