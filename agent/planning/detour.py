"""Shortest paths inside a flyable region: a field polygon in field metres less its no-fly zones.

The shortest path between two points of a polygonal region with holes is a polyline whose inner
vertices are reflex vertices of the region (corners that stick into the free space: convex
corners of a no-fly zone, concave corners of the field boundary). ``FreeSpace`` keeps those
vertices, each moved ``clearance_m`` off the boundary along its bisector into the free space,
joins every pair that sees the other (the straight segment lies in the region) and solves all
pairs' shortest paths over that visibility graph once, at construction. A query from ``a`` to
``b`` is then the straight segment when it lies in the region, and otherwise the shortest of
``a → vertex i → … → vertex j → b`` over the vertices that ``a`` and ``b`` see.

A shortest path only bends around a vertex: each leg into or out of a vertex leaves both of the
vertex's ring neighbours on one side of its line (it is tangent there). Legs that are not are
left out before their visibility is tested, in the graph and in queries; that keeps a few
tangent vertices per no-fly zone out of the dozens a circle has.

A segment counts as inside when it lies in the region grown by ``EDGE_TOL_M`` (a leg along an
edge is inside; ``Geofence`` admits a leg within a micrometre of its no-fly zones). Paths keep
their inner vertices ``clearance_m`` off the obstacles, so they are a little longer (at most
about twice the clearance per vertex) than the exact shortest path, and a gap narrower than
twice the clearance is closed.
"""

from __future__ import annotations

import numpy as np
import shapely
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.polygon import orient

EDGE_TOL_M = 1e-7  # [m] how far outside the region a segment may stray and still count as inside


class NoPathError(ValueError):
    """A point outside the flyable region, or two points that no path inside it joins."""


def polygonal(region: Polygon | MultiPolygon, what: str = "region") -> Polygon | MultiPolygon:
    """``region`` made valid, its parts oriented (exteriors counter-clockwise, holes clockwise).

    Raises ``ValueError`` unless it is a shapely Polygon or MultiPolygon of positive area."""
    if not isinstance(region, Polygon | MultiPolygon):
        raise ValueError(f"expected the {what} as a shapely Polygon or MultiPolygon, got {type(region).__name__}")
    if region.is_empty or not region.area > 0:
        raise ValueError(f"expected a {what} of positive area, got an empty one")
    if not np.all(np.isfinite(shapely.get_coordinates(region))):
        raise ValueError(f"expected the {what}'s vertices to be finite")
    geom = region if region.is_valid else shapely.make_valid(region)
    parts = [orient(p, 1.0) for p in shapely.get_parts(geom) if isinstance(p, Polygon) and p.area > 0]
    if not parts:
        raise ValueError(f"expected a {what} of positive area, got none once made valid")
    return parts[0] if len(parts) == 1 else MultiPolygon(parts)


def _rings(region: Polygon | MultiPolygon) -> list[np.ndarray]:
    """Every ring's vertices ``(k, 2)``, not closed, free space on their left."""
    out = []
    for part in shapely.get_parts(region):
        for ring in (part.exterior, *part.interiors):
            xy = np.asarray(ring.coords, dtype=float)[:-1]
            keep = np.any(np.abs(xy - np.roll(xy, 1, axis=0)) > 0, axis=1)
            if np.count_nonzero(keep) >= 3:
                out.append(xy[keep])
    return out


def _reflex_offsets(region: Polygon | MultiPolygon, clearance_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The region's reflex vertices moved ``clearance_m`` into the free space, ``(m, 2)``, and
    the vertices before and after each on its ring, ``(m, 2)`` each."""
    points, before, after = [], [], []
    for xy in _rings(region):
        prev_xy, next_xy = np.roll(xy, 1, axis=0), np.roll(xy, -1, axis=0)
        e_in, e_out = xy - prev_xy, next_xy - xy
        len_in = np.hypot(e_in[:, 0], e_in[:, 1])
        len_out = np.hypot(e_out[:, 0], e_out[:, 1])
        cross = e_in[:, 0] * e_out[:, 1] - e_in[:, 1] * e_out[:, 0]
        reflex = cross < -1e-12 * len_in * len_out  # a right turn with the free space on the left
        n_in = np.stack([-e_in[:, 1], e_in[:, 0]], axis=1) / len_in[:, None]
        n_out = np.stack([-e_out[:, 1], e_out[:, 0]], axis=1) / len_out[:, None]
        bisector = n_in + n_out
        norm = np.hypot(bisector[:, 0], bisector[:, 1])
        spike = norm < 1e-9  # the edges fold back: go on past the tip
        bisector[spike] = e_in[spike] / len_in[spike, None]
        norm[spike] = 1.0
        points.append((xy + clearance_m * bisector / norm[:, None])[reflex])
        before.append(prev_xy[reflex])
        after.append(next_xy[reflex])
    if not points:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2))
    offsets = np.concatenate(points, axis=0)
    # Keep only those that landed in the free space, clear of every other edge too.
    pts = shapely.points(offsets)
    ok = shapely.covers(region, pts) & (shapely.distance(region.boundary, pts) >= 0.5 * clearance_m)
    return offsets[ok], np.concatenate(before)[ok], np.concatenate(after)[ok]


def _tangent(q: np.ndarray, v: np.ndarray, before: np.ndarray, after: np.ndarray, tol_m: float) -> np.ndarray:
    """Whether the line from each ``q`` to its vertex ``v`` leaves the vertex's ring neighbours
    ``before`` and ``after`` on one side (within ``tol_m``), as every leg of a shortest path that
    bends at ``v`` does; all arrays broadcast to ``(..., 2)``."""
    d = v - q
    norm = np.hypot(d[..., 0], d[..., 1])
    s1 = d[..., 0] * (before[..., 1] - q[..., 1]) - d[..., 1] * (before[..., 0] - q[..., 0])
    s2 = d[..., 0] * (after[..., 1] - q[..., 1]) - d[..., 1] * (after[..., 0] - q[..., 0])
    t = tol_m * norm
    return ~(((s1 < -t) & (s2 > t)) | ((s1 > t) & (s2 < -t)))


class FreeSpace:
    """Shortest paths inside ``region`` (a shapely Polygon or MultiPolygon in field metres whose
    holes are the no-fly zones), their inner vertices ``clearance_m`` off the obstacles."""

    def __init__(self, region: Polygon | MultiPolygon, *, clearance_m: float = 0.01) -> None:
        if not (np.isfinite(clearance_m) and clearance_m > 0):
            raise ValueError(f"expected clearance_m > 0, got {clearance_m}")
        self.region = polygonal(region)
        self.clearance_m = float(clearance_m)
        self._inside = self.region.buffer(EDGE_TOL_M, join_style="mitre")
        shapely.prepare(self._inside)
        self.vertices_m, self._before, self._after = _reflex_offsets(self.region, self.clearance_m)
        m = self.vertices_m.shape[0]
        i, j = np.triu_indices(m, k=1)
        # Only legs tangent at both ends can lie on a shortest path.
        v, bef, aft = self.vertices_m, self._before, self._after
        tol = self.clearance_m
        keep = _tangent(v[j], v[i], bef[i], aft[i], tol) & _tangent(v[i], v[j], bef[j], aft[j], tol)
        i, j = i[keep], j[keep]
        seen = self._visible_pairs(v[i], v[j])
        i, j = i[seen], j[seen]
        d = np.hypot(*(self.vertices_m[i] - self.vertices_m[j]).T)
        graph = csr_matrix((d, (i, j)), shape=(m, m))
        # dist_m[i, j]: shortest length from vertex i to vertex j (inf: not joined); pred[i, j]: j's predecessor
        self._dist_m, self._pred = shortest_path(graph, method="D", directed=False, return_predecessors=True)

    # ---- visibility ---------------------------------------------------------------------
    def _visible_pairs(self, a_xy: np.ndarray, b_xy: np.ndarray) -> np.ndarray:
        """Whether each segment ``a_xy[k] → b_xy[k]`` lies in the region, ``(n,)`` bool."""
        a_xy = np.asarray(a_xy, dtype=float).reshape(-1, 2)
        b_xy = np.asarray(b_xy, dtype=float).reshape(-1, 2)
        if a_xy.shape[0] == 0:
            return np.zeros(0, dtype=bool)
        same = np.all(a_xy == b_xy, axis=1)
        out = np.empty(a_xy.shape[0], dtype=bool)
        if same.any():
            out[same] = shapely.covers(self._inside, shapely.points(a_xy[same]))
        if (~same).any():
            lines = shapely.linestrings(np.stack([a_xy[~same], b_xy[~same]], axis=1))
            out[~same] = shapely.covers(self._inside, lines)
        return out

    def _tangent_to(self, q: np.ndarray) -> np.ndarray:
        """``(n, m)``: whether a leg from each point ``q`` ``(n, 2)`` to each vertex is tangent there."""
        return _tangent(q[:, None, :], self.vertices_m[None], self._before[None], self._after[None], self.clearance_m)

    def contains(self, xy_m: np.ndarray) -> np.ndarray:
        """Whether each point ``(n, 2)`` (or one point ``(2,)``) lies in the region, edges included."""
        pts = np.asarray(xy_m, dtype=float)
        return np.asarray(shapely.covers(self._inside, shapely.points(pts.reshape(-1, 2)))).reshape(pts.shape[:-1])

    def visible(self, a_xy: np.ndarray, b_xy: np.ndarray) -> bool:
        """Whether the straight segment from ``a_xy`` to ``b_xy`` (field metres) lies in the region
        (a segment along an edge counts as inside)."""
        return bool(self._visible_pairs(a_xy, b_xy)[0])

    # ---- shortest paths -----------------------------------------------------------------
    def _check_point(self, xy: np.ndarray, name: str) -> np.ndarray:
        p = np.asarray(xy, dtype=float).reshape(2)
        if not (np.all(np.isfinite(p)) and self.contains(p)):
            raise NoPathError(f"{name} ({p[0]:.3f}, {p[1]:.3f}) m lies outside the flyable region")
        return p

    def _from(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Over the vertices j: the shortest length from ``a`` to j and the vertex a leaves by."""
        m = self.vertices_m.shape[0]
        if m == 0:
            return np.full(0, np.inf), np.zeros(0, dtype=int)
        sees = self._tangent_to(a[None])[0]
        sees[sees] = self._visible_pairs(np.broadcast_to(a, (int(sees.sum()), 2)), self.vertices_m[sees])
        if not sees.any():
            return np.full(m, np.inf), np.zeros(m, dtype=int)
        first = np.flatnonzero(sees)
        legs = np.hypot(*(self.vertices_m[first] - a).T)
        via = legs[:, None] + self._dist_m[first]  # (visible, m)
        k = np.argmin(via, axis=0)
        return via[k, np.arange(m)], first[k]

    def lengths_m(self, a_xy: np.ndarray, bs_xy: np.ndarray, *, unreachable: float | None = None) -> np.ndarray:
        """Shortest path lengths (metres) inside the region from ``a_xy`` to each of ``bs_xy`` ``(n, 2)``.

        A point outside the region or one no path reaches raises ``NoPathError``; with
        ``unreachable`` given (e.g. ``np.inf``), such a point's length is that value instead."""
        bs = np.asarray(bs_xy, dtype=float).reshape(-1, 2)
        n = bs.shape[0]
        try:
            a = self._check_point(a_xy, "the start")
        except NoPathError:
            if unreachable is None:
                raise
            return np.full(n, float(unreachable))
        out = np.full(n, np.inf)
        inside = np.all(np.isfinite(bs), axis=1)
        inside[inside] = self.contains(bs[inside])
        direct = np.zeros(n, dtype=bool)
        direct[inside] = self._visible_pairs(np.broadcast_to(a, (int(inside.sum()), 2)), bs[inside])
        out[direct] = np.hypot(*(bs[direct] - a).T)
        rest = np.flatnonzero(inside & ~direct)
        if rest.size:
            to_vertex, _ = self._from(a)
            tol = self.clearance_m
            reach = np.flatnonzero(np.isfinite(to_vertex))
            if reach.size:
                v = self.vertices_m[reach]
                sees = _tangent(bs[rest, None, :], v[None], self._before[reach][None], self._after[reach][None], tol)
                r, c = np.nonzero(sees)
                sees[r, c] = self._visible_pairs(bs[rest][r], v[c])
                tail = np.hypot(bs[rest, None, 0] - v[None, :, 0], bs[rest, None, 1] - v[None, :, 1])
                out[rest] = np.where(sees, to_vertex[reach][None, :] + tail, np.inf).min(axis=1)
        bad = ~np.isfinite(out)
        if bad.any():
            if unreachable is None:
                k = int(np.flatnonzero(bad)[0])
                p = bs[k]
                if not inside[k]:
                    raise NoPathError(f"point {k} ({p[0]:.3f}, {p[1]:.3f}) m lies outside the flyable region")
                raise NoPathError(
                    f"no path inside the flyable region joins ({a[0]:.3f}, {a[1]:.3f}) m and point {k} "
                    f"({p[0]:.3f}, {p[1]:.3f}) m"
                )
            out[bad] = float(unreachable)
        return out

    def length_m(self, a_xy: np.ndarray, b_xy: np.ndarray) -> float:
        """The shortest path length (metres) inside the region from ``a_xy`` to ``b_xy``."""
        return float(self.lengths_m(a_xy, np.asarray(b_xy, dtype=float).reshape(1, 2))[0])

    def path(self, a_xy: np.ndarray, b_xy: np.ndarray) -> np.ndarray:
        """The shortest polyline ``(k, 2)`` (field metres) inside the region from ``a_xy`` to
        ``b_xy``, both included; ``[a, b]`` when the straight segment lies in the region."""
        a = self._check_point(a_xy, "the start")
        b = self._check_point(b_xy, "the end")
        if self._visible_pairs(a, b)[0]:
            return np.stack([a, b])
        to_vertex, leave_by = self._from(a)
        m = self.vertices_m.shape[0]
        sees = self._tangent_to(b[None])[0] if m else np.zeros(0, dtype=bool)
        sees[sees] = self._visible_pairs(np.broadcast_to(b, (int(sees.sum()), 2)), self.vertices_m[sees])
        total = np.where(sees, to_vertex + np.hypot(*(self.vertices_m - b).T), np.inf)
        if m == 0 or not np.isfinite(total).any():
            raise NoPathError(
                f"no path inside the flyable region joins ({a[0]:.3f}, {a[1]:.3f}) m and ({b[0]:.3f}, {b[1]:.3f}) m"
            )
        j = int(np.argmin(total))
        i = int(leave_by[j])
        chain = [j]
        while chain[-1] != i:
            chain.append(int(self._pred[i, chain[-1]]))
        return np.concatenate([a[None], self.vertices_m[chain[::-1]], b[None]], axis=0)

    def route_length_m(self, xy_m: np.ndarray) -> float:
        """The length (metres) of flying the points ``(n, 2)`` in order, each leg by its shortest path."""
        pts = np.asarray(xy_m, dtype=float).reshape(-1, 2)
        return float(sum(self.length_m(pts[k], pts[k + 1]) for k in range(pts.shape[0] - 1)))
