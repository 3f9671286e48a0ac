"""The byte counts of a GP map against what its operations allocate (``tracemalloc``'s peak)."""

from __future__ import annotations

import tracemalloc
from collections.abc import Callable

import numpy as np
import pytest

from agent.mapping import memory
from agent.mapping.gp import GPMap, Hyperparameters
from agent.mapping.sparse import SparseGPMap, lattice_inducing

SIDE = 48  # a 48 x 48 grid: M = 2,304 cells, more than one grid chunk
HYPER = Hyperparameters(1.0, 0.08, 0.05)
REFITTED = Hyperparameters(1.1, 0.07, 0.05)
SLACK = 256 * 1024  # Python's own objects around the arrays


def grid() -> np.ndarray:
    c = (np.arange(SIDE) + 0.5) / SIDE
    gx, gy = np.meshgrid(c, c)
    return np.column_stack([gx.ravel(), gy.ravel()])


def peak_of(make: Callable[[], object]) -> tuple[int, object]:
    """The bytes ``make`` allocates at its peak (beyond what was alive before), and its result."""
    tracemalloc.start()
    try:
        before, _ = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        out = make()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return peak - before, out


def within(counted: int, measured: int) -> bool:
    """A count covers what was measured and is not more than a third over it."""
    return measured <= counted + SLACK and counted <= 1.34 * measured + SLACK


@pytest.mark.parametrize("n", [150, 600])
def test_the_exact_maps_counts_cover_its_refit_and_its_load(n: int) -> None:
    rng = np.random.default_rng(n)
    x, y = rng.random((n, 2)), rng.random(n)
    g = grid()
    cells = g.shape[0]
    load, loaded = peak_of(lambda: GPMap.create(g, HYPER, grid_dtype=np.float32).add(x, y))
    assert within(memory.exact_load_bytes(n, cells, 4), load)
    assert isinstance(loaded, GPMap)
    refitted = loaded.refit(REFITTED)  # a map as a refit leaves it (capacity n + n/2)
    del loaded
    live, _ = peak_of(lambda: refitted.refit(HYPER))  # alive: the old map; made: the new one and temporaries
    counted = memory.exact_refit_bytes(n, cells, 4) - memory.exact_map_bytes(n, cells, 4)
    assert within(counted, live)


@pytest.mark.parametrize("n", [200, 2000])
def test_the_sparse_maps_counts_cover_its_fit_and_refit(n: int) -> None:
    rng = np.random.default_rng(n)
    x, y = rng.random((n, 2)), rng.random(n)
    g = grid()
    cells = g.shape[0]
    z = lattice_inducing(g, (SIDE, SIDE), HYPER.lengthscale, spacing_per_lengthscale=0.4)
    m = z.shape[0]
    fit, sparse = peak_of(lambda: SparseGPMap.fit(g, HYPER, z, x, y))
    assert within(memory.sparse_fit_bytes(m, n, cells, 4), fit)
    assert isinstance(sparse, SparseGPMap)
    refit, _ = peak_of(lambda: sparse.refit(REFITTED, inducing_unit=z))
    counted = memory.sparse_refit_bytes(m, m, n, cells, 4) - memory.sparse_map_bytes(m, n, cells, 4)
    assert within(counted, refit)


def test_counts_grow_with_the_sizes_and_refuse_bad_ones() -> None:
    assert memory.exact_map_bytes(2000, 1024, 4) > memory.exact_map_bytes(1000, 1024, 4)
    assert memory.exact_map_bytes(1000, 1024, 8) > memory.exact_map_bytes(1000, 1024, 4)
    assert memory.sparse_map_bytes(800, 5000, 1024, 4) > memory.sparse_map_bytes(400, 5000, 1024, 4)
    with pytest.raises(ValueError, match="grid_bytes 4 or 8"):
        memory.exact_map_bytes(10, 1024, 2)
    with pytest.raises(ValueError, match="n >= 0"):
        memory.sparse_map_bytes(10, -1, 1024, 4)
    assert memory.largest(lambda k: k * k <= 50, 1, 100) == 7
    assert memory.largest(lambda k: False, 1, 100) == 0
