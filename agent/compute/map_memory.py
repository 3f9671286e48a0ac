"""The map's memory across a flight: the limits a memory budget sets on it, and the peak it will
reach by the rules the agent applies (``agent.mapping.memory`` counts the bytes).

A budget of ``B`` bytes for the map (the mission's ``gp.max_memory_mb`` less what the rest of the
process holds, ``agent.memory_estimate``) becomes two limits on ``SparsePolicy``:

- ``max_inducing``: the most inducing points whose sparse refit (the old map beside the new one's
  factorisation) fits ``B``; the lattice is made coarser until it holds no more;
- ``max_exact_n``: the most observations whose exact map fits ``B`` at its refit and at the
  switch to a sparse map of ``max_inducing`` points; a map whose next refit (``lookahead_n``
  observations on) would pass it goes sparse now.

``map_peak_bytes`` follows a flight of those rules (with ``gp.sparse_above`` and
``gp.sparse_by_cost``): the load of a journal's observations at ``--continue``, the exact map's
refits, the switch, the sparse refits; the largest is the map's peak.
"""

from __future__ import annotations

from dataclasses import dataclass

from agent.compute.schedule import RefitSchedule
from agent.mapping.memory import (
    exact_load_bytes,
    exact_refit_bytes,
    exact_to_sparse_bytes,
    largest,
    sparse_fit_bytes,
    sparse_refit_bytes,
)

MAX_INDUCING = 2048  # the sparse map's own cap (SparsePolicy.max_inducing)
MAX_EXACT_N = 100_000  # the search bound of max_exact_n (gp.sparse_above's own bound)
ROWS_FOR = 20_000  # the observations a sparse map's rows are counted for in the limits (1 MB)


@dataclass(frozen=True)
class MapLimits:
    """What a memory budget allows the map: at most ``max_inducing`` inducing points, and an
    exact map of at most ``max_exact_n`` observations (0: sparse from the first refit)."""

    max_inducing: int
    max_exact_n: int


def map_limits(budget_bytes: int, *, cells: int, grid_bytes: int, max_inducing: int = MAX_INDUCING) -> MapLimits:
    """The limits of a map of ``cells`` grid points (``grid_bytes`` a value) within
    ``budget_bytes`` (its sparse rows counted for ``ROWS_FOR`` observations); ``max_inducing``
    0 where not even one inducing point fits."""
    if budget_bytes <= 0:
        return MapLimits(0, 0)
    m = largest(lambda k: sparse_refit_bytes(k, k, ROWS_FOR, cells, grid_bytes) <= budget_bytes, 1, max_inducing)
    m = max(m, 0)
    m_switch = max(m, 1)
    exact = largest(
        lambda n: (
            exact_refit_bytes(n, cells, grid_bytes) <= budget_bytes
            and exact_to_sparse_bytes(n, m_switch, cells, grid_bytes) <= budget_bytes
        ),
        1,
        MAX_EXACT_N,
    )
    return MapLimits(m, max(exact, 0))


@dataclass(frozen=True)
class MapPeak:
    """The map's largest allocation over a flight (``bytes``), in which ``phase`` (``load``,
    ``exact refit``, ``switch to sparse``, ``sparse refit``), at ``n`` observations, with
    ``inducing`` points in that phase (0: exact); ``sparse_from`` the observations at which the
    map is sparse in this flight (at its load or a refit; None: it stays exact)."""

    bytes: int
    phase: str
    n: int
    inducing: int
    sparse_from: int | None = None


def map_peak_bytes(
    *,
    n0: int,
    frames0: int,
    frames: int,
    per_frame: int,
    cells: int,
    grid_bytes: int,
    inducing: int,
    schedule: RefitSchedule,
    sparse_above: int | None,
    by_cost: bool,
    limits: MapLimits | None,
) -> MapPeak:
    """The peak of a flight of ``frames`` frames of ``per_frame`` observations each after
    ``n0`` observations in ``frames0`` frames (a journal's; 0: a new run), with ``inducing``
    points on the lattice the sparse map would take (capped by ``limits``), refitted every
    ``schedule.every`` frames, sparse past ``sparse_above``, by cost (``by_cost``:
    ``schedule.sparse_cheaper``) or by ``limits``."""
    m = inducing if limits is None else max(1, min(inducing, limits.max_inducing))
    lookahead = per_frame * schedule.every
    n1 = n0 + frames * per_frame

    def sparse_at(n: int, at_frames: int) -> bool:
        return (
            (sparse_above is not None and n > sparse_above)
            or (limits is not None and n + lookahead > limits.max_exact_n)
            or (by_cost and schedule.sparse_cheaper(n, max(1, at_frames), m))
        )

    peaks: list[tuple[int, str, int, int]] = []
    sparse_from = None
    if n0 > 0 and sparse_at(n0, frames0):
        sparse_from = n0
        peaks.append((sparse_fit_bytes(m, n0, cells, grid_bytes), "load", n0, m))
    elif n0 > 0:
        peaks.append((exact_load_bytes(n0, cells, grid_bytes), "load", n0, 0))
    f, n = frames0, n0
    while sparse_from is None and n < n1:  # the exact map's refits, every schedule.every frames
        f += schedule.every
        n = min(n1, n + lookahead)
        if sparse_at(n, f):
            peaks.append((exact_to_sparse_bytes(n, m, cells, grid_bytes), "switch to sparse", n, m))
            sparse_from = n
        else:
            peaks.append((exact_refit_bytes(n, cells, grid_bytes), "exact refit", n, 0))
    if sparse_from is not None:
        peaks.append((sparse_refit_bytes(m, m, n1, cells, grid_bytes), "sparse refit", n1, m))
    if not peaks:
        peaks.append((exact_refit_bytes(0, cells, grid_bytes), "exact refit", 0, 0))
    top = max(peaks, key=lambda p: p[0])
    return MapPeak(*top, sparse_from=sparse_from)
