"""The cross solve ``V = L⁻¹ K(X, Q)`` kept from map to map against the covariance solved afresh."""

from __future__ import annotations

import numpy as np
import pytest

from agent.mapping.gp import GPInputError, GPMap, Hyperparameters

HYPER = Hyperparameters(signal_var=0.5, lengthscale=0.15, noise_var=0.02)


@pytest.fixture
def data():
    rng = np.random.default_rng(11)
    grid = rng.random((30, 2))
    x = rng.random((60, 2))
    y = np.sin(5 * x[:, 0]) + 0.1 * rng.standard_normal(60)
    q = rng.random((12, 2))
    return grid, x, y, q


def test_extended_cross_solve_gives_the_covariance_solved_afresh(data):
    grid, x, y, q = data
    gp = GPMap.create(grid, HYPER)
    cross = gp.cross_solve(q)
    idx = np.array([3, 0, 7, 7, 11])
    extended = 0
    for i in range(0, 60, 7):  # uneven blocks: 7 at a time, the last one 4
        gp = gp.add(x[i : i + 7], y[i : i + 7])
        extended += gp.extends(cross)  # not where the buffers grew (copied at 32 points)
        cross = gp.cross_solve(q, cross)
        assert cross.n == gp.n
        np.testing.assert_allclose(gp.covariance_of(cross, idx), gp.covariance(q[idx]), rtol=0, atol=1e-12)
    assert extended == 8
    assert gp.cross_solve(q, cross) is cross  # nothing added: nothing solved


def test_a_refit_or_a_branch_starts_afresh(data):
    grid, x, y, q = data
    base = GPMap.create(grid, HYPER).add(x[:40], y[:40])
    cross = base.cross_solve(q)
    refitted = base.refit(Hyperparameters(0.6, 0.1, 0.03))
    assert not refitted.extends(cross)
    with pytest.raises(GPInputError, match="cross solve of this map"):
        refitted.covariance_of(cross, np.arange(3))
    np.testing.assert_allclose(
        refitted.covariance_of(refitted.cross_solve(q, cross), np.arange(12)), refitted.covariance(q), atol=1e-12
    )
    trunk = base.add(x[40:50], y[40:50])  # claims the rows past 40
    branch = base.add(x[50:], y[50:])  # copies into buffers of its own
    assert trunk.extends(cross) and not branch.extends(cross)
    np.testing.assert_allclose(
        branch.covariance_of(branch.cross_solve(q, cross), np.arange(12)), branch.covariance(q), atol=1e-12
    )


def test_points_joined_from_two_solves(data):
    grid, x, y, q = data
    gp = GPMap.create(grid, HYPER).add(x, y)
    both = gp.cross_solve(q[:5]).with_points(gp.cross_solve(q[5:]))
    np.testing.assert_allclose(gp.covariance_of(both, np.arange(12)), gp.covariance(q), atol=1e-12)
    other = gp.add(x[:2] + 0.01, y[:2])
    with pytest.raises(GPInputError, match="same map"):
        both.with_points(other.cross_solve(q))
