"""How the map's compute uses the cores: BLAS in one thread, the big grid passes split by us.

The costly passes of a mission are memory-bound (one pass over the N × M grid state per
observation) or split into independent column chunks (a refit's rebuild of that state).
OpenBLAS's own threading gains nothing on the first and oversubscribes the cores as soon as two
threads call BLAS at once (a background refit beside the loop, NUTS's potential beside the
grid pass): measured on 2 cores, 5-25x slower. So a mission runs under ``compute_threads``:
BLAS limited to one thread, and ``parallel_map`` spreading the grid passes over a small pool
of ``grid_workers()`` threads (numpy releases the GIL inside BLAS). Hyperparameter fits run
in one BLAS thread too: on these 2 cores OpenBLAS's two threads made a MAP fit at N = 1000
slower, not faster (0.90 s against 0.60 s).

Outside ``compute_threads`` nothing changes: ``grid_workers()`` is 1 and BLAS keeps its own
threads, so library users get plain numpy behaviour.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

from threadpoolctl import ThreadpoolController

T = TypeVar("T")
R = TypeVar("R")

_lock = threading.Lock()
_workers = 1
_depth = 0
_pool: ThreadPoolExecutor | None = None
_controller: ThreadpoolController | None = None


def grid_workers() -> int:
    """Threads the grid passes may use now (1 outside ``compute_threads``)."""
    return _workers


def _get_pool(workers: int) -> ThreadPoolExecutor:
    global _pool
    if _pool is None or _pool._max_workers < workers - 1:  # noqa: SLF001 (its documented size)
        _pool = ThreadPoolExecutor(max_workers=max(1, workers - 1), thread_name_prefix="gp-grid")
    return _pool


@contextlib.contextmanager
def compute_threads(cores: int | None = None) -> Iterator[int]:
    """BLAS in one thread and the grid passes over ``cores`` threads (default: the CPUs, at
    most 2 — more brings nothing on a memory-bound pass) while the block runs; yields that
    number. Nested uses keep the outer setting."""
    global _workers, _depth, _controller
    if cores is not None and cores < 1:
        raise ValueError(f"expected cores >= 1, got {cores}")
    n = cores if cores is not None else max(1, min(2, os.cpu_count() or 1))
    with _lock:
        _depth += 1
        outer = _depth > 1
        if not outer:
            if _controller is None:
                _controller = ThreadpoolController()
            limiter = _controller.limit(limits=1, user_api="blas")
            _workers = n
            if n > 1:
                _get_pool(n)
    try:
        yield _workers
    finally:
        with _lock:
            _depth -= 1
            if not outer:
                _workers = 1
                limiter.restore_original_limits()


def parallel_map(fn: Callable[[T], R], items: Sequence[T] | Iterable[T]) -> list[R]:
    """``[fn(i) for i in items]``, spread over ``grid_workers()`` threads (this one included)."""
    items = list(items)
    workers = _workers
    if workers <= 1 or len(items) <= 1:
        return [fn(i) for i in items]
    pool = _get_pool(workers)
    # Round-robin: this thread takes every workers-th item, the pool the others.
    futures = {i: pool.submit(fn, item) for i, item in enumerate(items) if i % workers}
    mine = {i: fn(item) for i, item in enumerate(items) if i % workers == 0}
    return [mine[i] if i in mine else futures[i].result() for i in range(len(items))]
