import numpy as np
import pytest

from agent.planning.graph import CandidateGraph
from agent.planning.paths import enumerate_paths


def _dfs_paths(graph: CandidateGraph, start: int, steps: int) -> set[tuple[int, ...]]:
    out: set[tuple[int, ...]] = set()

    def walk(path: list[int]) -> None:
        if len(path) == steps + 1:
            out.add(tuple(path))
            return
        for j in graph.neighbours(path[-1]):
            if j not in path:
                walk(path + [int(j)])

    walk([start])
    return out


def _wheel() -> CandidateGraph:
    # Square with a centre (known Delaunay graph: rim cycle 0-1-2-3 plus spokes to 4).
    return CandidateGraph.build(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 0.5]]))


def test_wheel_paths_are_all_simple_paths_of_the_horizon():
    graph = _wheel()
    paths = enumerate_paths(graph, 4, 4)
    # From the hub: 4 first steps, each then walks the rim in 2 directions: 8 paths of 4 steps.
    assert paths.shape == (8, 5)
    assert {tuple(p) for p in paths} == _dfs_paths(graph, 4, 4)
    for p in paths:
        assert len(set(p)) == 5
        for a, b in zip(p[:-1], p[1:]):
            assert b in graph.neighbours(a)
    from_rim = enumerate_paths(graph, 0, 3)
    assert {tuple(p) for p in from_rim} == _dfs_paths(graph, 0, 3)
    assert from_rim.shape[0] == len(_dfs_paths(graph, 0, 3)) == 12  # 4 via each of 1, 3 and the hub


def test_random_graph_matches_depth_first_search():
    rng = np.random.default_rng(7)
    graph = CandidateGraph.build(rng.uniform(0, 30, (40, 2)))
    paths = enumerate_paths(graph, 5, 4)
    ref = _dfs_paths(graph, 5, 4)
    assert len(ref) > 100
    assert paths.shape == (len(ref), 5)
    assert {tuple(p) for p in paths} == ref


def test_shorter_paths_only_when_no_full_length_path_exists():
    chain = CandidateGraph.build(np.stack([np.arange(5.0), np.zeros(5)], axis=1))  # 0-1-2-3-4
    np.testing.assert_array_equal(enumerate_paths(chain, 0, 4), [[0, 1, 2, 3, 4]])
    middle = enumerate_paths(chain, 2, 4)
    assert {tuple(p) for p in middle} == {(2, 1, 0), (2, 3, 4)}
    # From 1, a 3-step path exists (1-2-3-4): the dead end 1-0 is not returned.
    np.testing.assert_array_equal(enumerate_paths(chain, 1, 3), [[1, 2, 3, 4]])
    np.testing.assert_array_equal(enumerate_paths(chain, 3, 0), [[3]])
    lone = CandidateGraph.build(np.array([[1.0, 1.0]]))
    np.testing.assert_array_equal(enumerate_paths(lone, 0, 4), [[0]])


def test_cap_keeps_a_deterministic_spread_subset():
    rng = np.random.default_rng(8)
    graph = CandidateGraph.build(rng.uniform(0, 30, (80, 2)))
    full = {tuple(p) for p in enumerate_paths(graph, 10, 4)}
    capped = enumerate_paths(graph, 10, 4, max_paths=50)
    assert capped.shape == (50, 5)
    assert {tuple(p) for p in capped} <= full
    np.testing.assert_array_equal(capped, enumerate_paths(graph, 10, 4, max_paths=50))
    assert set(capped[:, 1]) == set(graph.neighbours(10))  # every first step survives


def test_rejects_bad_arguments():
    graph = _wheel()
    with pytest.raises(ValueError, match="start"):
        enumerate_paths(graph, 5, 2)
    with pytest.raises(ValueError, match="horizon"):
        enumerate_paths(graph, 0, -1)
    with pytest.raises(ValueError, match="max_paths"):
        enumerate_paths(graph, 0, 2, max_paths=0)
