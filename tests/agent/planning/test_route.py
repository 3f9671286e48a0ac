import numpy as np
import pytest

from agent.planning import route
from agent.planning.route import improve, nearest_first, weighted_latency

SPEED, FRAME = 2.0, 0.5


def _moves(n: int):
    for i in range(n):
        for j in range(i + 1, n):
            o = list(range(n))
            o[i : j + 1] = o[i : j + 1][::-1]
            yield o
    for q in range(n):
        for p in range(q):
            o = list(range(n))
            o.insert(p, o.pop(q))
            yield o


@pytest.mark.parametrize("seed", range(6))
def test_the_best_move_is_the_best_of_every_reversal_and_earlier_move_tried_one_by_one(seed):
    rng = np.random.default_rng(seed)
    n = 8
    pts, w, start = rng.uniform(0, 20, (n, 2)), rng.uniform(0, 1, n), rng.uniform(0, 20, 2)
    base = weighted_latency(start, pts, w, SPEED, FRAME)
    brute = min(weighted_latency(start, pts[o], w[o], SPEED, FRAME) - base for o in _moves(n))
    dist = np.hypot(*(pts[:, None] - pts[None]).transpose(2, 0, 1))
    delta, *_ = route._best_move(start, pts, dist, w, SPEED, FRAME)
    assert delta == pytest.approx(brute, abs=1e-9)


def test_improve_never_raises_the_latency_and_returns_a_permutation():
    rng = np.random.default_rng(1)
    pts, w = rng.uniform(0, 40, (40, 2)), rng.uniform(0, 1, 40)
    start = np.zeros(2)
    order = rng.permutation(40)
    better = improve(start, pts, w, order, SPEED, FRAME, max_moves=200)
    assert sorted(better.tolist()) == list(range(40))
    assert weighted_latency(start, pts[better], w[better], SPEED, FRAME) < 0.5 * weighted_latency(
        start, pts[order], w[order], SPEED, FRAME
    )


def test_on_a_uniform_strip_the_route_sweeps_it_end_to_end_without_turning_back():
    pts = np.stack([np.arange(10.0) * 4.0 + 2.0, np.full(10, 2.0)], axis=1)
    w = np.ones(10)
    order = improve(np.array([2.0, 2.0]), pts, w, np.random.default_rng(0).permutation(10), SPEED, FRAME, 200)
    assert order.tolist() == list(range(10))


def test_a_heavy_point_comes_first_when_a_short_detour_reaches_it():
    pts = np.array([[4.0, 0.0], [8.0, 0.0], [12.0, 0.0], [0.0, 4.0]])
    w = np.array([1.0, 1.0, 1.0, 50.0])
    order = improve(np.zeros(2), pts, w, np.arange(4), SPEED, FRAME, 50)
    assert order[0] == 3


def test_nearest_first_keeps_the_given_order_and_chains_the_rest_from_its_end():
    pts = np.array([[0.0, 0.0], [10.0, 0.0], [11.0, 0.0], [1.0, 0.0]])
    assert nearest_first(np.zeros(2), pts, np.array([1])).tolist() == [1, 2, 3, 0]
    assert nearest_first(np.array([0.5, 0.0]), pts, np.zeros(0, dtype=int)).tolist() == [0, 3, 1, 2]


def test_improve_refuses_an_order_that_is_not_a_permutation():
    with pytest.raises(ValueError, match="permutation"):
        improve(np.zeros(2), np.zeros((3, 2)), np.ones(3), np.array([0, 0, 1]), SPEED, FRAME)


def _improve_recomputed(start, pts_all, w_all, order, max_moves, tol=1e-9):
    """``improve`` with the distances recomputed from the points in route order at every move
    (what its table, kept in route order and permuted with each move, must equal)."""
    order = order.copy()
    for _ in range(max_moves):
        pts, w = pts_all[order], w_all[order]
        cost = abs(weighted_latency(start, pts, w, SPEED, FRAME))
        dist = np.hypot(*(pts[:, None] - pts[None]).transpose(2, 0, 1))
        delta, kind, a, b = route._best_move(start, pts, dist, w, SPEED, FRAME)
        if not delta < -tol * max(cost, 1e-12):
            break
        if kind == "reverse":
            order[a : b + 1] = order[a : b + 1][::-1].copy()
        else:
            order = np.concatenate([order[:b], [order[a]], order[b:a], order[a + 1 :]])
    return order


@pytest.mark.parametrize("seed", range(12))
def test_improve_makes_the_moves_of_distances_recomputed_at_every_move(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 200))
    pts, w = rng.uniform(0, 80, (n, 2)), rng.uniform(0, 1, n) ** 3
    if seed % 3 == 0:
        pts = np.round(pts / 4.0) * 4.0  # points on a lattice: equal legs, ties between moves
    start = pts[0].copy() if seed % 4 == 0 else rng.uniform(0, 80, 2)
    order = rng.permutation(n)
    moves = int(rng.integers(1, 60))
    expected = _improve_recomputed(start, pts, w, order, moves)
    assert np.array_equal(improve(start, pts, w, order, SPEED, FRAME, max_moves=moves), expected)
