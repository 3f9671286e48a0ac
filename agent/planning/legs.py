"""A hop's leg: the open tiles a straight leg from the vehicle to a far tile passes over.

A hop to a tile beyond the route, scored by that tile's gain alone, is time spent flying over
ground without a frame. Flown tile by tile along the straight line instead, it frames every open
tile the line crosses on the way, so it gains

    G(leg) = Σ G(t)  over the open tiles t the segment crosses (the goal's included)

in ``|goal − p| / v + n · t_frame`` seconds (``n`` those tiles), and the vehicle flies to the first
of them. Re-planned from there, the same leg less its first tile scores about the same, so the
vehicle keeps to the line unless something better turns up on the way (weed found beside it, say).
On a field one battery cannot cover, long legs over unseen ground reach far ground at the pace of a
lane: nothing is given up to reach it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent.mapping import threads
from agent.mapping.grid import Grid
from agent.planning.weed_gain import Pitch, tile_counts

SAMPLES_PER_TILE = 2  # the segment is read this many times per tile side, so no tile it crosses is skipped
MAX_SAMPLES = 512  # ... and at most this many times per leg
GOALS_PER_BLOCK = 256  # legs read per block of samples (in the CPU's cache), the blocks over the grid workers


@dataclass(frozen=True, eq=False)
class Legs:
    """Per goal: ``gain`` of the open tiles its leg crosses, ``n_tiles`` how many, and ``first``
    the tile index (into the tile centres) of the first of them (−1: none)."""

    gain: np.ndarray
    n_tiles: np.ndarray
    first: np.ndarray


def along_legs(
    start_m: np.ndarray, goals_m: np.ndarray, tile_gain: np.ndarray, is_open: np.ndarray, grid: Grid, pitch_m: Pitch
) -> Legs:
    """The legs from ``start_m`` (``(2,)``) to each of ``goals_m`` (``(G, 2)``) over the tiles of
    ``pitch_m`` on ``grid``: ``tile_gain`` and ``is_open`` are per tile (``(T,)``, in the order of
    ``tile_centres``); a tile counts once per leg, however many samples fall in it.

    Each leg is read at the same ``k`` evenly spaced points ``s`` in [0, 1] (enough for the
    longest leg; the last one is the goal), the point's column and row being ``floor(a + s·b)``
    axis by axis, with ``a`` the start's position in tiles from the grid's corner and ``b`` the
    leg's extent in tiles; a point off the tiles falls in a ring of "beyond" (never open, gaining
    0) around them. Along a straight line a point's column and row never go back (the rounded
    products and sums are monotonic in ``s``), so a tile is entered where the looked-up tile
    changes, and is never entered twice. Where the start and every goal lie on the tiles (so does
    every leg) no point needs the ring, nor a floor or a clip (a truncation is the floor there)."""
    start = np.asarray(start_m, dtype=float).reshape(2)
    goals = np.asarray(goals_m, dtype=float).reshape(-1, 2)
    gain_t, open_t = np.asarray(tile_gain, dtype=float), np.asarray(is_open, dtype=bool)
    if gain_t.shape != open_t.shape:
        raise ValueError(f"expected tile_gain and is_open of one shape, got {gain_t.shape} and {open_t.shape}")
    n = goals.shape[0]
    if n == 0:
        return Legs(np.zeros(0), np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp))
    nx, ny = tile_counts(grid, pitch_m)
    pitch = np.broadcast_to(np.asarray(pitch_m, dtype=float), (2,))
    if gain_t.shape != (nx * ny,):
        raise ValueError(f"expected tile_gain and is_open of shape {(nx * ny,)} (the tiles), got {gain_t.shape}")
    origin = np.asarray(grid.origin_m, dtype=float)
    a = (start - origin) / pitch  # the start in tiles from the corner
    b = (goals - start) / pitch  # (G, 2): each leg in tiles
    goal_at = np.floor(a + b)  # the goal's own column and row, however the samples round
    on_tiles = bool(0.0 <= a[0] < nx and 0.0 <= a[1] < ny and np.all(goal_at >= 0) and np.all(goal_at < (nx, ny)))
    if on_tiles:  # the plain tiles: index row·nx + col
        width, open_flat, gain_flat = nx, open_t, np.where(open_t, gain_t, 0.0)
        goal_tile = (goal_at[:, 1] * nx + goal_at[:, 0]).astype(np.intp)
    else:  # the tiles ringed by "beyond": padded index (row + 1)·(nx + 2) + col + 1
        width = nx + 2
        open_pad = np.zeros((ny + 2, nx + 2), dtype=bool)
        open_pad[1:-1, 1:-1] = open_t.reshape(ny, nx)
        gain_pad = np.zeros((ny + 2, nx + 2))
        gain_pad[1:-1, 1:-1] = np.where(open_t, gain_t, 0.0).reshape(ny, nx)
        open_flat, gain_flat = open_pad.ravel(), gain_pad.ravel()
        c = np.clip(goal_at, -1.0, (nx, ny)) + 1.0
        goal_tile = (c[:, 1] * width + c[:, 0]).astype(np.intp)
    longest = float(np.max(np.hypot(*(goals - start).T)))
    k = int(np.clip(np.ceil(longest / float(np.min(pitch)) * SAMPLES_PER_TILE), 1, MAX_SAMPLES)) + 1
    s = np.linspace(0.0, 1.0, k)
    gain, count, first = np.empty(n), np.empty(n, dtype=np.intp), np.empty(n, dtype=np.intp)

    def axis(a_i: float, b_i: np.ndarray, n_i: int) -> np.ndarray:  # the samples' columns (or rows)
        u = np.multiply.outer(b_i, s)
        u += a_i
        if on_tiles:  # u >= 0 on the tiles: truncation is the floor
            return u.astype(np.int32)
        np.floor(u, out=u)
        np.clip(u, -1.0, float(n_i), out=u)
        u += 1.0
        return u.astype(np.int32)

    def read(g: slice) -> None:  # the legs of goals g
        idx = axis(a[1], b[g, 1], ny)
        idx *= width
        idx += axis(a[0], b[g, 0], nx)
        idx[:, -1] = goal_tile[g]
        fresh = np.empty(idx.shape, dtype=bool)
        fresh[:, 0] = True
        np.not_equal(idx[:, 1:], idx[:, :-1], out=fresh[:, 1:])  # a straight line enters a tile once
        take = np.take(open_flat, idx)
        take &= fresh
        value = np.take(gain_flat, idx)  # 0 where not open
        value *= take
        gain[g] = value.sum(axis=1)
        count[g] = take.sum(axis=1)
        at = np.argmax(take, axis=1)
        rows = np.arange(idx.shape[0])
        first[g] = np.where(take[rows, at], idx[rows, at], -1)

    threads.parallel_map(read, [slice(b0, min(n, b0 + GOALS_PER_BLOCK)) for b0 in range(0, n, GOALS_PER_BLOCK)])
    if not on_tiles:  # back from the padded index to the tile's
        row, col = np.divmod(first, width)
        first = np.where(first >= 0, (row - 1) * nx + (col - 1), -1)
    return Legs(gain=gain, n_tiles=count, first=first.astype(np.intp))
