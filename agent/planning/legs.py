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

from agent.mapping.grid import Grid
from agent.planning.weed_gain import Pitch, tile_index

SAMPLES_PER_TILE = 2  # the segment is read this many times per tile side, so no tile it crosses is skipped
MAX_SAMPLES = 512  # ... and at most this many times per leg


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
    ``tile_centres``); a tile counts once per leg, however many samples fall in it."""
    start = np.asarray(start_m, dtype=float).reshape(2)
    goals = np.asarray(goals_m, dtype=float).reshape(-1, 2)
    gain_t, open_t = np.asarray(tile_gain, dtype=float), np.asarray(is_open, dtype=bool)
    if gain_t.shape != open_t.shape:
        raise ValueError(f"expected tile_gain and is_open of one shape, got {gain_t.shape} and {open_t.shape}")
    n = goals.shape[0]
    if n == 0:
        return Legs(np.zeros(0), np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp))
    side = float(np.min(np.broadcast_to(np.asarray(pitch_m, dtype=float), (2,))))
    longest = float(np.max(np.hypot(*(goals - start).T)))
    k = int(np.clip(np.ceil(longest / side * SAMPLES_PER_TILE), 1, MAX_SAMPLES)) + 1
    s = np.linspace(0.0, 1.0, k)
    points = start + s[None, :, None] * (goals - start)[:, None, :]  # (G, k, 2)
    idx = tile_index(points, grid, pitch_m)
    idx[:, -1] = tile_index(goals, grid, pitch_m)  # the goal's own tile, whatever the rounding
    fresh = np.ones(idx.shape, dtype=bool)
    fresh[:, 1:] = idx[:, 1:] != idx[:, :-1]  # a straight line enters a tile once
    safe = np.where(idx >= 0, idx, 0)
    take = fresh & (idx >= 0) & open_t[safe]
    gain = np.where(take, gain_t[safe], 0.0).sum(axis=1)
    count = take.sum(axis=1)
    at = np.argmax(take, axis=1)
    first = np.where(take[np.arange(n), at], idx[np.arange(n), at], -1)
    return Legs(gain=gain, n_tiles=count.astype(np.intp), first=first.astype(np.intp))
