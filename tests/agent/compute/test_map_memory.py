"""The map's memory across a flight: the limits a budget sets, and the peak the rules give."""

from __future__ import annotations

import pytest

from agent.compute.map_memory import MapLimits, map_limits, map_peak_bytes
from agent.compute.schedule import RefitSchedule
from agent.mapping.memory import exact_load_bytes, exact_refit_bytes, sparse_refit_bytes

CELLS = 128 * 128
SCHEDULE = RefitSchedule(every=10, sparse_growth=1.5)


def peak(limits: MapLimits | None, *, n0: int = 0, frames0: int = 0, sparse_above: int | None = 1500, **kw):
    args = dict(
        n0=n0,
        frames0=frames0,
        frames=500,
        per_frame=4,
        cells=CELLS,
        grid_bytes=4,
        inducing=1849,
        schedule=SCHEDULE,
        sparse_above=sparse_above,
        by_cost=False,
        limits=limits,
    )
    return map_peak_bytes(**{**args, **kw})


def test_a_larger_budget_allows_more() -> None:
    small, large = (map_limits(mb * 10**6, cells=CELLS, grid_bytes=4) for mb in (200, 500))
    assert 0 < small.max_inducing < large.max_inducing <= 2048
    assert 0 < small.max_exact_n < large.max_exact_n
    assert map_limits(0, cells=CELLS, grid_bytes=4) == MapLimits(0, 0)
    tiny = map_limits(10**6, cells=CELLS, grid_bytes=4)  # not one m x M basis beside another
    assert tiny.max_inducing < 10


@pytest.mark.parametrize("budget_mb", [150, 300, 500])
@pytest.mark.parametrize("n0", [0, 1000, 6000])
def test_the_peak_under_a_budgets_limits_keeps_to_it(budget_mb: int, n0: int) -> None:
    budget = budget_mb * 10**6
    limits = map_limits(budget, cells=CELLS, grid_bytes=4)
    p = peak(limits, n0=n0, frames0=n0 // 4)
    assert p.bytes <= budget
    free = peak(None, n0=n0, frames0=n0 // 4)
    assert p.bytes <= free.bytes


def test_the_peak_counts_the_journaled_observations() -> None:
    """A continued flight loads the earlier flights' map: exact while it is small (its load and
    its refits), sparse past ``sparse_above``, where the refit of the basis beside the old one
    is the peak."""
    first = peak(None, sparse_above=None, frames=100)
    assert first.phase == "exact refit" and first.n == 400
    assert first.bytes == exact_refit_bytes(400, CELLS, 4)
    later = peak(None, n0=800, frames0=200, sparse_above=None, frames=100)
    assert later.n == 1200 and later.bytes == max(exact_refit_bytes(1200, CELLS, 4), exact_load_bytes(800, CELLS, 4))
    sparse = peak(None, n0=4000, frames0=1000)
    assert sparse.phase == "sparse refit" and sparse.inducing == 1849
    assert sparse.bytes == sparse_refit_bytes(1849, 1849, 4000 + 2000, CELLS, 4)


def test_a_budget_moves_the_switch_to_sparse_sooner() -> None:
    limits = map_limits(300 * 10**6, cells=CELLS, grid_bytes=4)
    assert limits.max_exact_n < 1500
    capped, free = peak(limits), peak(None)
    assert free.phase == "switch to sparse" and free.n > 1500
    assert capped.inducing <= limits.max_inducing and capped.bytes < free.bytes
