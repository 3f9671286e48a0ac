"""The candidate graph: a Delaunay triangulation over candidate viewpoints, stored as CSR.

Nodes are candidate positions in field metres; two nodes are neighbours when they share a
Delaunay edge. Inputs the triangulation cannot handle get a graph that is still connected:

* one node: no edges; two nodes: one edge;
* collinear (or all coincident) nodes: a chain in order along the line;
* nodes Qhull leaves out of the triangulation (duplicates of another node): an edge to their
  nearest triangulated node.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import Delaunay, QhullError

_COLLINEAR_RTOL = 1e-9


@dataclass(frozen=True, eq=False)
class CandidateGraph:
    """Undirected graph over ``nodes_m`` (``(C, 2)`` field metres).

    ``indices[indptr[i]:indptr[i+1]]`` are the neighbours of node ``i``, sorted ascending, with no
    self-loops; ``indptr`` is ``(C+1,)`` and the adjacency is symmetric.
    """

    nodes_m: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray

    @property
    def n_nodes(self) -> int:
        return int(self.nodes_m.shape[0])

    @property
    def degrees(self) -> np.ndarray:
        """``(C,)`` number of neighbours of each node."""
        return np.diff(self.indptr)

    @classmethod
    def build(cls, nodes_m: np.ndarray) -> CandidateGraph:
        """Delaunay graph over ``nodes_m`` (``(C, 2)``, ``C >= 1``), with the fallbacks above."""
        nodes = np.asarray(nodes_m, dtype=float)
        if nodes.ndim != 2 or nodes.shape[1] != 2:
            raise ValueError(f"expected nodes_m of shape (C, 2), got {nodes.shape}")
        if nodes.shape[0] == 0:
            raise ValueError("expected at least one node, got 0")
        if not np.isfinite(nodes).all():
            raise ValueError("expected finite node coordinates, found NaN or inf")
        edges = _edges(nodes)
        indptr, indices = _csr(edges, nodes.shape[0])
        nodes = nodes.copy()
        for a in (nodes, indptr, indices):
            a.setflags(write=False)
        return cls(nodes_m=nodes, indptr=indptr, indices=indices)

    def neighbours(self, i: int) -> np.ndarray:
        """Node ids adjacent to node ``i``."""
        if not 0 <= i < self.n_nodes:
            raise IndexError(f"expected a node id in [0, {self.n_nodes}), got {i}")
        return self.indices[self.indptr[i] : self.indptr[i + 1]]

    def nearest(self, xy_m: np.ndarray) -> int:
        """Id of the node closest to the point ``xy_m`` (``(2,)`` field metres); ties → lowest id."""
        p = np.asarray(xy_m, dtype=float).reshape(2)
        return int(np.argmin(np.sum((self.nodes_m - p) ** 2, axis=1)))


def _chain_edges(nodes: np.ndarray) -> np.ndarray:
    """Consecutive pairs along the principal axis (stable order for ties)."""
    centred = nodes - nodes.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    order = np.argsort(centred @ vt[0], kind="stable")
    return np.stack([order[:-1], order[1:]], axis=1)


def _is_collinear(nodes: np.ndarray) -> bool:
    centred = nodes - nodes.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    return bool(s[0] == 0.0 or s[1] <= _COLLINEAR_RTOL * s[0])


def _edges(nodes: np.ndarray) -> np.ndarray:
    """``(E, 2)`` undirected edges (either orientation, duplicates allowed)."""
    c = nodes.shape[0]
    if c == 1:
        return np.zeros((0, 2), dtype=np.intp)
    if c == 2 or _is_collinear(nodes):
        return _chain_edges(nodes)
    try:
        tri = Delaunay(nodes)
    except QhullError:
        return _chain_edges(nodes)
    s = tri.simplices
    edges = np.concatenate([s[:, [0, 1]], s[:, [1, 2]], s[:, [2, 0]]], axis=0)
    in_triangulation = np.zeros(c, dtype=bool)
    in_triangulation[s.ravel()] = True
    if not in_triangulation.all():
        kept = np.flatnonzero(in_triangulation)
        left_out = np.flatnonzero(~in_triangulation)
        d2 = np.sum((nodes[left_out, None, :] - nodes[None, kept, :]) ** 2, axis=2)
        extra = np.stack([left_out, kept[np.argmin(d2, axis=1)]], axis=1)
        edges = np.concatenate([edges, extra], axis=0)
    return edges


def _csr(edges: np.ndarray, c: int) -> tuple[np.ndarray, np.ndarray]:
    both = np.concatenate([edges, edges[:, ::-1]], axis=0).astype(np.int64)
    both = both[both[:, 0] != both[:, 1]]
    keys = np.unique(both[:, 0] * c + both[:, 1])
    rows, cols = keys // c, keys % c
    indptr = np.zeros(c + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=c), out=indptr[1:])
    return indptr, cols.astype(np.int64)
