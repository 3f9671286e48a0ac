"""Region-based BSP tree (Salembier & Garrido 2000), built bottom-up from the grid.

The grid is a 4-adjacency graph whose edges weigh the largest channel difference ``|Δ|`` of the
two cells (the mean map, and the variance map relative to its largest value when given, each
divided by its range allowance ``ω``, so a weight of 1 is the whole allowance). Kruskal's
algorithm — edges in increasing weight, union-find merging the two regions an edge joins —
builds the binary partition tree of the image (Najman et al., "Playing with Kruskal", 2013).
Plain Kruskal merging chains along smooth ramps (a GP mean has no flat zones) into one region,
so a merge is refused when the merged region's range would exceed ``ω`` (Soille's constrained
connectivity): the tree stops where regions stop being homogeneous. The tree is then pruned to
the minimum region size (the paper: 10 px): every region smaller than that is merged into the
neighbour across its lowest-weight boundary edge (the edge Kruskal meets first), repeatedly,
until none is left. Regions are 4-connected.

Speed: the union-find loop is plain Python over the edges in Kruskal order, shortened without
changing its result — the components of edges of weight ≤ ``α`` whose range fits are formed
first with ``scipy.sparse.csgraph`` (Kruskal is sure to form them, see ``_premerge``), and of
the edges between two regions only the lowest is kept.

``ω`` defaults to ``sqrt(12 · 2e-4) ≈ 0.049``: the range of a uniform spread whose variance is
the paper's BSP-LSE homogeneity, so that both BSP trees stop at the same homogeneity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from agent.mapping.grid import Grid
from agent.mapping.representations.base import (
    Partition,
    RepresentationError,
    check_maps,
    compact_labels,
)
from agent.mapping.representations.homogeneity import check_threshold, relative


@dataclass(frozen=True)
class BspRegionSettings:
    """BSP-region parameters: ``min_region_px`` 10 is the paper's.

    ``mean_range``: the largest range (max − min) of the mean map within a region before the
    pruning step. ``var_range``: the same for the variance map divided by its largest value
    (``None`` ignores it).
    ``n_levels``: altitudes at which the Kruskal tree is read.
    """

    min_region_px: int = 10
    mean_range: float = float(np.sqrt(12 * 2e-4))
    var_range: float | None = float(np.sqrt(12 * 1e-3))
    n_levels: int = 6

    def __post_init__(self) -> None:
        if self.min_region_px < 1:
            raise RepresentationError(f"expected min_region_px >= 1, got {self.min_region_px}")
        if self.n_levels < 1:
            raise RepresentationError(f"expected n_levels >= 1, got {self.n_levels}")


def build_bsp_region(
    grid: Grid,
    mean_map: np.ndarray,
    var_map: np.ndarray | None,
    settings: BspRegionSettings = BspRegionSettings(),
) -> Partition:
    """BSP-region partition of ``mean_map`` (``grid.shape``): connected regions of ≥ ``min_region_px`` cells.

    The leaves are arbitrary connected regions, so their geometry is the index map itself
    (``Partition.memory_bytes`` counts it; no descriptor).
    """
    mean, var = check_maps(grid, mean_map, var_map)
    check_threshold("mean_range", settings.mean_range)
    chans = [mean / settings.mean_range]
    if var is not None and settings.var_range is not None:
        check_threshold("var_range", settings.var_range)
        chans.append(relative(var) / settings.var_range)
    values = np.stack([c.ravel() for c in chans])  # (C, n)
    labels, (a, b, weight) = kruskal_regions(values, grid.shape, settings.n_levels)
    labels = _absorb_small(labels, a, b, weight, settings.min_region_px)
    return Partition.from_index_map(grid, labels.reshape(grid.shape), mean, var, snap_centroids=True)


def kruskal_regions(
    values: np.ndarray, shape: tuple[int, int], n_levels: int = 6
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Regions of constrained Kruskal merging, before pruning, and the edges in Kruskal order.

    ``values`` ``(C, ny*nx)`` are the scaled channels (C = 1 or 2); a region's range may not
    exceed 1 in any channel. Returns compact labels ``(ny*nx,)`` and ``(a, b, weight)``.
    """
    a, b = _four_adjacency(shape)
    weight = np.max(np.abs(values[:, a] - values[:, b]), axis=0)
    order = np.argsort(weight, kind="stable")  # Kruskal order
    a, b, weight = a[order], b[order], weight[order]
    node = _premerge(values, a, b, weight, n_levels)
    hi = np.full((values.shape[0], int(node.max()) + 1), -np.inf)
    lo = np.full_like(hi, np.inf)
    for c in range(values.shape[0]):
        np.maximum.at(hi[c], node, values[c])
        np.minimum.at(lo[c], node, values[c])
    ea, eb = node[a], node[b]
    cross = np.flatnonzero(ea != eb)
    # between two regions only the first (lowest) edge can merge them: a later one would
    # join supersets of the same two, whose range is no smaller
    pair = np.minimum(ea[cross], eb[cross]) * hi.shape[1] + np.maximum(ea[cross], eb[cross])
    first = np.sort(np.unique(pair, return_index=True)[1])
    root = _constrained_kruskal(ea[cross[first]], eb[cross[first]], hi, lo)
    return compact_labels(root[node]), (a, b, weight)


def _four_adjacency(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Edges ``(a, b)`` of the 4-adjacency graph over row-major cell indices."""
    ny, nx = shape
    idx = np.arange(ny * nx).reshape(shape)
    a = np.concatenate([idx[:, :-1].ravel(), idx[:-1, :].ravel()])
    b = np.concatenate([idx[:, 1:].ravel(), idx[1:, :].ravel()])
    return a, b


def _premerge(values: np.ndarray, a: np.ndarray, b: np.ndarray, weight: np.ndarray, n_levels: int) -> np.ndarray:
    """Regions ``(n,)`` (compact ids) that constrained Kruskal is sure to form.

    An ``α``-connected component whose range is within the allowance is one region once
    Kruskal has passed the edges of weight ≤ ``α``: its inner edges all come before any edge
    leaving it, and no merge of its parts can break the range. Walking up the altitudes
    ``α = 2^-k`` (``k = n_levels-1 … 0``), every cell takes the component of the highest
    altitude at which its component still fits (Soille's constrained connectivity); cells
    that fit nowhere stay alone. ``(a, b, weight)`` are the edges in Kruskal order.
    """
    n = values.shape[1]
    alphas = 2.0 ** -np.arange(n_levels - 1, -1, -1, dtype=float)
    ends = np.searchsorted(weight, alphas, side="right")
    node = np.arange(n)  # component of every cell at the current altitude
    hi, lo = values.copy(), values.copy()  # (C, n_nodes) channel max / min per component
    labels = np.arange(n)
    offset = n
    start = 0
    for end in ends:
        comp = _components(hi.shape[1], node[a[start:end]], node[b[start:end]])
        n_comp = int(comp.max()) + 1
        new_hi = np.full((values.shape[0], n_comp), -np.inf)
        new_lo = np.full((values.shape[0], n_comp), np.inf)
        for c in range(values.shape[0]):
            np.maximum.at(new_hi[c], comp, hi[c])
            np.minimum.at(new_lo[c], comp, lo[c])
        hi, lo = new_hi, new_lo
        node = comp[node]
        ok = (np.max(hi - lo, axis=0) <= 1.0)[node]
        labels[ok] = offset + node[ok]
        offset += n_comp
        start = end
    return compact_labels(labels)


def _constrained_kruskal(a: np.ndarray, b: np.ndarray, hi: np.ndarray, lo: np.ndarray) -> np.ndarray:
    """Root ``(n,)`` of every node after Kruskal merging over edges ``(a, b)`` in order.

    Union-find (path halving, union by size); an edge merges its two regions only when the
    merged region's range ``max − min`` is at most 1 in every channel (``hi``, ``lo``:
    ``(C, n)`` per-node channel max and min).
    """
    n = hi.shape[1]
    if hi.shape[0] > 2:
        raise RepresentationError(f"expected 1 or 2 channels, got {hi.shape[0]}")
    if hi.shape[0] == 1:
        return _roots(_kruskal_one_channel(a.tolist(), b.tolist(), hi[0].tolist(), lo[0].tolist()))
    parent = list(range(n))
    size = [1] * n
    h0, l0 = hi[0].tolist(), lo[0].tolist()
    h1, l1 = hi[1].tolist(), lo[1].tolist()
    for x, y in zip(a.tolist(), b.tolist()):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        while parent[y] != y:
            parent[y] = parent[parent[y]]
            y = parent[y]
        if x == y:
            continue
        ha = h0[x] if h0[x] > h0[y] else h0[y]
        la = l0[x] if l0[x] < l0[y] else l0[y]
        if ha - la > 1.0:
            continue
        hb = h1[x] if h1[x] > h1[y] else h1[y]
        lb = l1[x] if l1[x] < l1[y] else l1[y]
        if hb - lb > 1.0:
            continue
        if size[x] < size[y]:
            x, y = y, x
        parent[y] = x
        size[x] += size[y]
        h0[x], l0[x], h1[x], l1[x] = ha, la, hb, lb
    return _roots(parent)


def _kruskal_one_channel(a: list[int], b: list[int], h0: list[float], l0: list[float]) -> list[int]:
    """``_constrained_kruskal``'s loop for one channel: the parent list (same regions).

    Union by size is left out: with one channel the trees stay shallow under path halving
    and the loop runs about a fifth faster; the regions do not depend on which node is root.
    """
    parent = list(range(len(h0)))
    for x, y in zip(a, b):
        px = parent[x]
        while px != x:
            gx = parent[px]
            parent[x] = gx
            x = gx
            px = parent[x]
        py = parent[y]
        while py != y:
            gy = parent[py]
            parent[y] = gy
            y = gy
            py = parent[y]
        if x == y:
            continue
        hx, hy, lx, ly = h0[x], h0[y], l0[x], l0[y]
        ha = hx if hx > hy else hy
        la = lx if lx < ly else ly
        if ha - la > 1.0:
            continue
        parent[y] = x
        h0[x] = ha
        l0[x] = la
    return parent


def _roots(parent: list[int]) -> np.ndarray:
    """The root ``(n,)`` of every node of a union-find parent list."""
    root = np.asarray(parent)
    while True:
        up = root[root]
        if np.array_equal(up, root):
            return root
        root = up


def _components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Connected-component label ``(n,)`` of every node of the graph with edges ``(a, b)``."""
    graph = coo_matrix((np.ones(a.size, np.int8), (a, b)), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def _absorb_small(labels: np.ndarray, a: np.ndarray, b: np.ndarray, weight: np.ndarray, min_px: int) -> np.ndarray:
    """Merge every region of fewer than ``min_px`` cells into its lowest-weight neighbour."""
    labels = labels.ravel()
    while True:
        n_regions = int(labels.max()) + 1
        size = np.bincount(labels, minlength=n_regions)
        small = size < min_px
        if not np.any(small) or n_regions == 1:
            return labels
        la, lb = labels[a], labels[b]
        cross = la != lb
        src = np.concatenate([la[cross], lb[cross]])
        dst = np.concatenate([lb[cross], la[cross]])
        w = np.concatenate([weight[cross], weight[cross]])
        from_small = small[src]
        src, dst, w = src[from_small], dst[from_small], w[from_small]
        lowest = np.full(n_regions, np.inf)
        np.minimum.at(lowest, src, w)
        best = np.flatnonzero(w == lowest[src])[::-1]
        target = np.full(n_regions, -1)
        target[src[best]] = dst[best]  # ties: the last write is the first such edge
        movers = np.flatnonzero(target >= 0)
        merged = _components(n_regions, movers, target[movers])
        labels = compact_labels(merged[labels])
