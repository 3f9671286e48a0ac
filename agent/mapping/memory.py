"""The bytes a GP map holds and allocates, counted from its sizes alone (nothing is built).

``n`` observations, ``cells`` grid points (M), ``m`` inducing points, ``grid_bytes`` a value of
the large matrix (4 for float32, 8 for float64). The counts follow the buffers of ``GPMap`` and
``SparseGPMap`` (their capacities, ``L``, ``A`` / ``W``, ``S_r``, ``H``) and the temporaries of a
factorisation (the Gram matrix and its factor, the grid chunks); each was checked against
``tracemalloc``'s peak of the real operation (within a few per cent, never under it by more).

- ``exact_map_bytes``: what an exact map of ``n`` holds (``A`` is ``capacity × M``, ``L`` is
  ``capacity × capacity``; a refit leaves a capacity of ``n + n/2``).
- ``exact_refit_bytes``: the peak of a refit of that map: the old map, the new one and the
  factorisation's temporaries, alive together.
- ``exact_load_bytes``: the peak of the exact map of ``n`` observations built at once (the map
  of a journal's observations at ``--continue``): the ``n × M`` kernel in float64 beside it.
- ``sparse_map_bytes``: what a sparse map holds (``W`` is ``m × M``, ``Lu`` and ``S_r`` are
  ``m × m``).
- ``sparse_fit_bytes``: the allocations of factorising a sparse map (the new map and its
  temporaries), beside whatever map is alive (``sparse_refit_bytes`` adds a sparse one,
  ``exact_to_sparse_bytes`` an exact one).
"""

from __future__ import annotations

from collections.abc import Callable

GRID_CHUNK = 2048  # the grid columns a factorisation forms at once (gp._GRID_CHUNK, sparse._GRID_CHUNK)
_EXACT_MIN_CAPACITY = 32
_SPARSE_MIN_CAPACITY = 64
_ROW_BYTES = 40  # x (2), y, r, z: float64 a row
_FLOAT = 8


def exact_capacity(n: int) -> int:
    """The rows an exact map keeps room for after a factorisation of ``n`` observations."""
    return max(_EXACT_MIN_CAPACITY, n + max(64, n // 2))


def _sparse_capacity(n: int) -> int:
    return max(_SPARSE_MIN_CAPACITY, n + max(64, n // 2))


def _check(n: int, cells: int, grid_bytes: int, m: int = 1) -> None:
    if n < 0 or cells < 1 or m < 1 or grid_bytes not in (4, 8):
        raise ValueError(
            f"expected n >= 0, cells >= 1, m >= 1 and grid_bytes 4 or 8, got {n}, {cells}, {m}, {grid_bytes}"
        )


def exact_map_bytes(n: int, cells: int, grid_bytes: int, *, capacity: int | None = None) -> int:
    """What an exact map of ``n`` observations holds (``capacity`` rows; default: as after a
    factorisation of ``n``), its grid mean and variance included."""
    _check(n, cells, grid_bytes)
    c = exact_capacity(n) if capacity is None else max(capacity, n)
    return c * (cells * grid_bytes + c * _FLOAT + _ROW_BYTES) + 2 * cells * _FLOAT


def _chunks(rows: int, cells: int) -> int:
    """Two grid chunks of ``rows`` rows in float64 (a factorisation's kernel block and its solve)."""
    return 2 * rows * min(GRID_CHUNK, cells) * _FLOAT


def exact_refit_bytes(n: int, cells: int, grid_bytes: int) -> int:
    """The peak of refitting an exact map of ``n`` observations: the old map (as left by the
    last refit), the new one, and the factorisation's temporaries (the Gram matrix and its
    Cholesky factor, ``n × n`` each, and the grid chunks)."""
    return 2 * exact_map_bytes(n, cells, grid_bytes) + 2 * n * n * _FLOAT + _chunks(n, cells)


def exact_load_bytes(n: int, cells: int, grid_bytes: int) -> int:
    """The peak of building the exact map of ``n`` observations at once (``GPMap.add`` of all of
    them): the map (capacity ``n``), the ``n × M`` kernel and its float64 rows, and ``L``."""
    _check(n, cells, grid_bytes)
    return exact_map_bytes(n, cells, grid_bytes, capacity=n) + 2 * n * cells * _FLOAT + 2 * n * n * _FLOAT


def sparse_map_bytes(m: int, n: int, cells: int, grid_bytes: int) -> int:
    """What a sparse map of ``m`` inducing points and ``n`` observations holds: ``W``, ``Lu``,
    ``S_r``, the rows of ``H`` kept between folds, the observations and the grid state."""
    _check(n, cells, grid_bytes, m)
    h_rows = m // 16 + _SPARSE_MIN_CAPACITY
    return (
        m * cells * grid_bytes
        + 2 * m * m * _FLOAT
        + h_rows * m * _FLOAT
        + _sparse_capacity(n) * 4 * _FLOAT
        + 3 * cells * _FLOAT
    )


def sparse_fit_bytes(m: int, n: int, cells: int, grid_bytes: int) -> int:
    """What factorising a sparse map of ``m`` inducing points allocates: the new map, ``K(Z, Z)``
    and its working copy, ``B`` (then ``S_r`` in its place) and two grid chunks of ``m`` rows."""
    return sparse_map_bytes(m, n, cells, grid_bytes) + 3 * m * m * _FLOAT + _chunks(m, cells)


def sparse_refit_bytes(m_old: int, m_new: int, n: int, cells: int, grid_bytes: int) -> int:
    """The peak of refitting a sparse map of ``m_old`` inducing points onto ``m_new``: the old
    map beside the new one's factorisation."""
    return sparse_map_bytes(m_old, n, cells, grid_bytes) + sparse_fit_bytes(m_new, n, cells, grid_bytes)


def exact_to_sparse_bytes(n: int, m: int, cells: int, grid_bytes: int) -> int:
    """The peak of going sparse at a refit: the exact map of ``n`` beside the sparse map's
    factorisation."""
    return exact_map_bytes(n, cells, grid_bytes) + sparse_fit_bytes(m, n, cells, grid_bytes)


def largest(fits: Callable[[int], bool], low: int, high: int) -> int:
    """The largest integer in ``[low, high]`` for which the non-increasing ``fits`` holds
    (``low - 1`` when none does): a bisection."""
    if not fits(low):
        return low - 1
    lo, hi = low, high
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if fits(mid):
            lo = mid
        else:
            hi = mid - 1
    return lo
