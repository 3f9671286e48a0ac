"""Candidate paths: every simple path of a fixed number of steps from a start node.

The frontier of partial paths is expanded one step at a time for all paths at once: each path
is repeated once per neighbour of its last node (gathered from the CSR adjacency), and the
extensions that revisit a node already on the path are dropped.
"""

from __future__ import annotations

import numpy as np

from agent.planning.graph import CandidateGraph


def enumerate_paths(graph: CandidateGraph, start: int, horizon: int, *, max_paths: int = 20000) -> np.ndarray:
    """Simple paths of ``horizon`` steps from ``start``, shape ``(P, k + 1)`` of node ids.

    Column 0 is ``start``; no node appears twice in a row. ``k == horizon`` unless no simple path
    of that many steps exists, in which case ``k`` is the longest length reached (``k == 0``
    returns ``[[start]]``). Rows are in lexicographic order of the neighbour lists.

    When an expansion step produces more than ``max_paths`` partial paths, an evenly spaced,
    deterministic subset of ``max_paths`` of them is kept (rows ``round(linspace(0, n-1,
    max_paths))``), so every first step stays represented as far as the cap allows.
    """
    if not 0 <= start < graph.n_nodes:
        raise ValueError(f"expected start in [0, {graph.n_nodes}), got {start}")
    if horizon < 0:
        raise ValueError(f"expected horizon >= 0, got {horizon}")
    if max_paths < 1:
        raise ValueError(f"expected max_paths >= 1, got {max_paths}")
    indptr, indices = graph.indptr, graph.indices
    paths = np.array([[start]], dtype=np.int64)
    for _ in range(horizon):
        last = paths[:, -1]
        counts = indptr[last + 1] - indptr[last]
        total = int(counts.sum())
        if total == 0:
            break
        row = np.repeat(np.arange(paths.shape[0]), counts)
        first = np.cumsum(counts) - counts
        offset = np.arange(total) - np.repeat(first, counts)
        nxt = indices[np.repeat(indptr[last], counts) + offset]
        grown = np.concatenate([paths[row], nxt[:, None]], axis=1)
        simple = ~(grown[:, :-1] == nxt[:, None]).any(axis=1)
        if not simple.any():
            break
        grown = grown[simple]
        if grown.shape[0] > max_paths:
            keep = np.round(np.linspace(0, grown.shape[0] - 1, max_paths)).astype(np.int64)
            grown = grown[keep]
        paths = grown
    return paths
