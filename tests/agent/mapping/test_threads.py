"""compute_threads: BLAS pinned to one thread and restored; the grid passes split over a pool and
giving the same numbers as in one thread."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from threadpoolctl import ThreadpoolController

from agent.mapping import threads
from agent.mapping.gp import GPMap, Hyperparameters, column_blocks, rows_times

HYPER = Hyperparameters(signal_var=0.2, lengthscale=0.08, noise_var=0.01)


def blas_threads() -> list[int]:
    return [lib["num_threads"] for lib in ThreadpoolController().info() if lib["user_api"] == "blas"]


def test_compute_threads_pins_blas_and_restores_it() -> None:
    before = blas_threads()
    assert threads.grid_workers() == 1
    with threads.compute_threads(2) as workers:
        assert workers == 2 == threads.grid_workers()
        assert all(n == 1 for n in blas_threads())
        with threads.compute_threads(1) as inner:  # nested: the outer setting holds
            assert inner == 2
        assert threads.grid_workers() == 2
    assert threads.grid_workers() == 1
    assert blas_threads() == before


def test_compute_threads_rejects_zero_cores() -> None:
    with pytest.raises(ValueError, match="cores >= 1"):
        with threads.compute_threads(0):
            pass


def test_parallel_map_keeps_order_and_uses_the_pool() -> None:
    names: set[str] = set()

    def work(i: int) -> int:
        names.add(threading.current_thread().name)
        return i * i

    assert threads.parallel_map(work, range(7)) == [i * i for i in range(7)]
    assert names == {threading.current_thread().name}
    with threads.compute_threads(2):
        assert threads.parallel_map(work, range(7)) == [i * i for i in range(7)]
    assert any(n.startswith("gp-grid") for n in names)


def test_parallel_map_passes_an_error_on() -> None:
    def work(i: int) -> int:
        if i == 3:
            raise RuntimeError("item 3")
        return i

    with threads.compute_threads(2), pytest.raises(RuntimeError, match="item 3"):
        threads.parallel_map(work, range(6))


def test_column_blocks_cover_the_columns_once() -> None:
    for m, parts in ((10, 3), (2, 5), (16384, 2), (1, 1)):
        blocks = column_blocks(m, parts)
        covered = np.concatenate([np.arange(m)[b] for b in blocks])
        assert np.array_equal(covered, np.arange(m))
        assert len(blocks) == min(m, parts)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_split_grid_pass_matches_one_thread(dtype) -> None:
    rng = np.random.default_rng(3)
    a = rng.standard_normal((300, 8000)).astype(dtype)  # 2.4M entries: above the split size
    v = rng.standard_normal((1, 300))
    serial = rows_times(v, a)
    with threads.compute_threads(2):
        split = rows_times(v, a)
        split8 = rows_times(rng.standard_normal((8, 300)), a)
    tol = 1e-12 if dtype == np.float64 else 1e-4
    np.testing.assert_allclose(split, serial, rtol=tol, atol=tol)
    assert split8.shape == (8, 8000)


def test_gp_under_compute_threads_matches_the_plain_one() -> None:
    rng = np.random.default_rng(4)
    side = (np.arange(96) + 0.5) / 96
    gx, gy = np.meshgrid(side, side)
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)
    x, y = rng.random((260, 2)), rng.random(260)
    plain = GPMap.create(grid, HYPER).add(x[:250], y[:250]).refit(HYPER).add(x[250:251], y[250:251])
    with threads.compute_threads(2):
        split = GPMap.create(grid, HYPER).add(x[:250], y[:250]).refit(HYPER).add(x[250:251], y[250:251])
    np.testing.assert_allclose(split.grid_mean, plain.grid_mean, atol=1e-12)
    np.testing.assert_allclose(split.grid_var, plain.grid_var, atol=1e-12)
