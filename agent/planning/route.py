"""A route over the open tiles that finds weed soonest: the least weighted latency.

A route visits points ``r₀ … r_{n−1}`` from the vehicle at ``p``, taking a frame at each. The
vehicle reaches ``r_k`` at

    T_k = Σ_{m≤k} (e_m / v + t_frame),    e₀ = |p − r₀|,  e_m = |r_{m−1} − r_m|,

and the route's cost is its weighted latency

    C = Σ_k w_k · T_k,

``w_k`` the weed a frame at ``r_k`` is expected to find (the weed objective's tile gain). The area
under the weed-found-over-time curve is ``Σ w · (T_end − T_k)``, so the least ``C`` is the route
whose curve rises fastest: what t50/t80/t95 measure. A greedy choice (the best gain per second
now) leaves pockets of unseen ground behind that cost a trip back later; the latency counts that
trip against every gain still to come.

``improve`` is a local search from a given order (the last step's route, so a step costs a few
moves): the best of all segment reversals (2-opt) and of all moves of one point to an earlier
place, applied one at a time while one lowers ``C``. Each move's change of ``C`` is closed-form
from prefix sums along the route, so all ``O(n²)`` moves are scored at once.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np


def arrival_s(start_m: np.ndarray, points_m: np.ndarray, speed_m_s: float, frame_s: float) -> np.ndarray:
    """``(n,)`` time at which the route ``points_m`` (``(n, 2)``, in order) reaches each point,
    each earlier point's frame included."""
    pts = np.asarray(points_m, dtype=float).reshape(-1, 2)
    prev = np.vstack([np.asarray(start_m, dtype=float).reshape(1, 2), pts[:-1]])
    return _arrivals(np.hypot(*(pts - prev).T), speed_m_s, frame_s)


def _arrivals(legs_in_m: np.ndarray, speed_m_s: float, frame_s: float) -> np.ndarray:
    """The arrival times of a route whose leg into each point is ``legs_in_m``."""
    return np.cumsum(legs_in_m / speed_m_s + frame_s)


def _legs_in(legs: np.ndarray) -> np.ndarray:
    """The leg into each position of a route from its legs table (``_best_move_of``'s ``legs``):
    from the vehicle into position 0, from position ``k − 1`` into ``k``."""
    out = np.empty(legs.shape[1])
    out[0] = legs[0, 0]
    out[1:] = np.diagonal(legs[1:], -1)
    return out


def weighted_latency(
    start_m: np.ndarray, points_m: np.ndarray, weight: np.ndarray, speed_m_s: float, frame_s: float
) -> float:
    """``C = Σ w_k T_k`` of the route ``points_m`` in order (see the module docstring)."""
    return float(np.dot(np.asarray(weight, dtype=float), arrival_s(start_m, points_m, speed_m_s, frame_s)))


def nearest_first(start_m: np.ndarray, points_m: np.ndarray, order: np.ndarray) -> np.ndarray:
    """``order`` followed by every other index of ``points_m``, each next the nearest to the one
    before (from the end of ``order``, or from ``start_m``)."""
    pts = np.asarray(points_m, dtype=float).reshape(-1, 2)
    order = np.asarray(order, dtype=np.intp)
    left = np.ones(pts.shape[0], dtype=bool)
    left[order] = False
    rest = np.flatnonzero(left)
    tail = []
    at = pts[order[-1]] if order.size else np.asarray(start_m, dtype=float).reshape(2)
    while rest.size:
        k = int(np.argmin(np.sum((pts[rest] - at) ** 2, axis=1)))
        tail.append(rest[k])
        at = pts[rest[k]]
        rest = np.delete(rest, k)
    return np.concatenate([order, np.asarray(tail, dtype=np.intp)])


def _best_move(
    start: np.ndarray, pts: np.ndarray, dist: np.ndarray, w: np.ndarray, speed: float, frame_s: float
) -> tuple[float, str, int, int]:
    """The best single move of the route ``pts`` (in order; ``dist`` their pairwise distances):
    ``(ΔC, kind, i, j)`` with kind ``"reverse"`` (positions i..j reversed, i < j) or
    ``"earlier"`` (the point at i put before position j, j < i)."""
    n = pts.shape[0]
    legs = np.empty((n + 1, n))
    legs[0] = np.hypot(*(pts - start).T)
    legs[1:] = dist
    return _best_move_of(legs, w, speed, frame_s, _Scratch(n))


class _Scratch:
    """The ``(n, n)`` tables a route's moves are scored in, and their factors, allocated once per
    ``improve``."""

    def __init__(self, n: int) -> None:
        self.rev, self.early, self.tmp = np.empty((n, n)), np.empty((n, n)), np.empty((n, n))
        self.u_rev, self.v_rev = np.empty((n, 5)), np.empty((5, n))  # the factors of the two matrix products
        self.u_early, self.v_early = np.empty((n, 4)), np.empty((4, n))


def _best_move_of(
    legs: np.ndarray, w: np.ndarray, speed: float, frame_s: float, scratch: _Scratch
) -> tuple[float, str, int, int]:
    """``_best_move`` of the route whose legs are ``legs`` (``(n + 1, n)``: row 0 the distances
    from the vehicle to each point, row ``1 + i`` those from the point at position ``i``).

    Both tables are sums of a few outer products of per-position terms, so each costs about ten
    passes over an ``(n, n)`` array, written into ``scratch``."""
    n = legs.shape[1]
    inv_v = 1.0 / speed
    # pv[i, j] = |r_{i−1} − r_j| (r_{−1} the vehicle): the leg into position i from a point j
    pv, dist = legs[:-1], legs[1:]
    e = _legs_in(legs)  # e_k: the leg into position k
    s = np.cumsum(e * inv_v + frame_s)  # T_k
    s_prev = _shifted(s)
    cw = np.zeros(n + 1)
    np.cumsum(w, out=cw[1:])
    cws = np.zeros(n + 1)
    np.cumsum(w * s, out=cws[1:])
    after = cw[n] - cw[1:]  # W(k+1 .. n−1)
    e_next = np.zeros(n)  # e_{k+1} (0 past the end)
    e_next[:-1] = e[1:]
    lower = _lower_inf(n)  # +inf where a move is not one (j ≤ i, resp. q ≤ p)
    tmp = scratch.tmp

    # reverse i..j (i < j): the leg into i now comes from r_{i−1} to r_j, the leg out of the
    # segment from r_i to r_{j+1} (b), and every later arrival shifts by the change of length:
    #   ΔC = (T_{i−1} + pv/v + t_f + T_j)·W(i..j) − 2·WT(i..j) + (pv + b − e_i − e_{j+1})/v · W(j+1..)
    # with W(i..j) = cw[j+1] − cw[i], WT(i..j) = cws[j+1] − cws[i]; the terms in i or j alone
    # are outer products, summed in one matrix product.
    a_j, b_i = cw[1:], cw[:-1]
    d_rev = scratch.rev
    np.subtract.outer(-b_i * inv_v, -(a_j + after) * inv_v, out=d_rev)
    d_rev *= pv
    np.multiply(dist[:, 1:], (after[:-1] * inv_v)[None, :], out=tmp[:, :-1])  # |r_i − r_{j+1}| · W(j+1..) / v
    d_rev[:, :-1] += tmp[:, :-1]
    u, v = scratch.u_rev, scratch.v_rev
    _fill(u.T, s_prev, -b_i, -e * inv_v, 1.0, 2.0 * cws[:-1] - (s_prev + frame_s) * b_i)
    _fill(v, a_j, s, after, (frame_s + s) * a_j - 2.0 * cws[1:] - e_next * inv_v * after, 1.0)
    np.matmul(u, v, out=tmp)
    d_rev += tmp
    d_rev += lower

    # the point at position q (columns) put before position p (rows), p < q:
    #   ΔC = w_q·(T_{p−1} + pv/v + t_f − T_q) + d1·W(p..q−1) + [q < n−1]·(d1 + skip_q/v − t_f)·W(q+1..)
    # with d1 = (pv + |r_q − r_p| − e_p)/v + t_f the delay of positions p..q−1; with
    # M = W(p..q−1) + [q < n−1]·W(q+1..) = x_q − cw[p]:
    #   ΔC = (pv + |r_q − r_p|)·M/v + w_q·pv/v + (t_f − e_p/v)·M + w_q·T_{p−1} + (terms in q alone)
    skip = np.zeros(n)  # |r_{q−1} − r_{q+1}| − e_q − e_{q+1}: closing the gap q leaves
    if n > 2:
        skip[1:-1] = np.diagonal(dist, 2) - e[1:-1] - e[2:]
    tail = np.zeros(n)  # W(q+1..), 0 for the last point
    tail[:-1] = after[:-1]
    x_q = cw[:-1] + tail
    d_early = scratch.early
    np.add(pv, dist, out=d_early)
    np.subtract.outer(-cw[:-1] * inv_v, -x_q * inv_v, out=tmp)  # M / v
    d_early *= tmp
    np.multiply(pv, (w * inv_v)[None, :], out=tmp)
    d_early += tmp
    late = frame_s - e * inv_v
    u, v = scratch.u_early, scratch.v_early
    _fill(u.T, late, -late * cw[:-1], s_prev, 1.0)
    _fill(v, x_q, 1.0, w, w * (frame_s - s) + (skip * inv_v - frame_s) * tail)
    np.matmul(u, v, out=tmp)
    d_early += tmp
    d_early += lower

    k_rev = int(np.argmin(d_rev))
    k_early = int(np.argmin(d_early))
    best_rev, best_early = float(d_rev.flat[k_rev]), float(d_early.flat[k_early])
    if best_rev <= best_early:
        return best_rev, "reverse", k_rev // n, k_rev % n
    p0, q0 = divmod(k_early, n)
    return best_early, "earlier", q0, p0


def _fill(rows: np.ndarray, *values: np.ndarray | float) -> None:
    """Row ``k`` of ``rows`` set to ``values[k]`` (an array or a constant)."""
    for row, value in zip(rows, values, strict=True):
        row[...] = value


def _shifted(x: np.ndarray) -> np.ndarray:
    """``x`` one place later, 0 first: ``[0, x₀, …, x_{n−2}]``."""
    out = np.empty_like(x)
    out[0] = 0.0
    out[1:] = x[:-1]
    return out


@lru_cache(maxsize=8)
def _lower_inf(n: int) -> np.ndarray:
    out = np.where(np.arange(n)[None, :] > np.arange(n)[:, None], 0.0, np.inf)
    out.flags.writeable = False
    return out


def improve(
    start_m: np.ndarray,
    points_m: np.ndarray,
    weight: np.ndarray,
    order: np.ndarray,
    speed_m_s: float,
    frame_s: float,
    max_moves: int = 32,
    tol: float = 1e-9,
) -> np.ndarray:
    """``order`` (a permutation of the indices of ``points_m``) improved by at most
    ``max_moves`` moves, each the one that lowers the weighted latency most (module docstring);
    stops when no move lowers it by more than ``tol`` times its value."""
    pts_all = np.asarray(points_m, dtype=float).reshape(-1, 2)
    w_all = np.asarray(weight, dtype=float)
    order = np.asarray(order, dtype=np.intp).copy()
    if sorted(order.tolist()) != list(range(pts_all.shape[0])):
        raise ValueError("expected order to be a permutation of the points' indices")
    if not (speed_m_s > 0 and frame_s >= 0):
        raise ValueError(f"expected speed_m_s > 0 and frame_s >= 0, got {speed_m_s}, {frame_s}")
    if order.size < 2:
        return order
    start = np.asarray(start_m, dtype=float).reshape(2)
    # the legs in route order (row 0 from the vehicle, row 1 + i from position i), kept in
    # route order as the moves permute the points: a move's rows and columns move with it
    pts = pts_all[order]
    legs = np.empty((order.size + 1, order.size))
    legs[0] = np.hypot(pts[:, 0] - start[0], pts[:, 1] - start[1])
    np.hypot(np.subtract.outer(pts[:, 0], pts[:, 0]), np.subtract.outer(pts[:, 1], pts[:, 1]), out=legs[1:])
    scratch = _Scratch(order.size)
    for _ in range(max_moves):
        w = w_all[order]
        # ``weighted_latency`` of the route, its legs read from the table
        cost = abs(float(np.dot(w, _arrivals(_legs_in(legs), speed_m_s, frame_s))))
        delta, kind, a, b = _best_move_of(legs, w, speed_m_s, frame_s, scratch)
        if not delta < -tol * max(cost, 1e-12):
            break
        if kind == "reverse":
            order[a : b + 1] = order[a : b + 1][::-1].copy()
            legs[:, a : b + 1] = legs[:, a : b + 1][:, ::-1].copy()
            legs[a + 1 : b + 2] = legs[a + 1 : b + 2][::-1].copy()
        else:  # the point at a goes before position b (b < a)
            node = order[a]
            order = np.concatenate([order[:b], [node], order[b:a], order[a + 1 :]])
            legs[:, b : a + 1] = np.roll(legs[:, b : a + 1], 1, axis=1)
            legs[b + 1 : a + 2] = np.roll(legs[b + 1 : a + 2], 1, axis=0)
    return order
