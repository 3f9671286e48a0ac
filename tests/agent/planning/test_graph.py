import numpy as np
import pytest
from scipy.spatial import Delaunay

from agent.planning.graph import CandidateGraph


def _adjacency(graph: CandidateGraph) -> dict[int, set[int]]:
    return {i: set(graph.neighbours(i).tolist()) for i in range(graph.n_nodes)}


def test_square_with_centre_has_the_known_delaunay_edges():
    nodes = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 0.5]])
    adj = _adjacency(CandidateGraph.build(nodes))
    assert adj == {0: {1, 3, 4}, 1: {0, 2, 4}, 2: {1, 3, 4}, 3: {0, 2, 4}, 4: {0, 1, 2, 3}}


def test_random_points_match_scipy_neighbours_and_are_symmetric():
    rng = np.random.default_rng(4)
    nodes = rng.uniform(0, 50, (60, 2))
    graph = CandidateGraph.build(nodes)
    indptr, indices = Delaunay(nodes).vertex_neighbor_vertices
    for i in range(60):
        assert set(graph.neighbours(i)) == set(indices[indptr[i] : indptr[i + 1]])
        assert np.all(np.diff(graph.neighbours(i)) > 0)
        for j in graph.neighbours(i):
            assert i in graph.neighbours(j)
    assert graph.nearest(nodes[17] + 0.01) == 17


def test_one_and_two_nodes():
    one = CandidateGraph.build(np.array([[3.0, 4.0]]))
    assert one.n_nodes == 1 and one.neighbours(0).size == 0 and one.nearest(np.array([0.0, 0.0])) == 0
    two = CandidateGraph.build(np.array([[0.0, 0.0], [5.0, 1.0]]))
    assert _adjacency(two) == {0: {1}, 1: {0}}


def test_collinear_points_form_a_chain_along_the_line():
    t = np.array([3.0, 0.0, 4.0, 1.0, 2.0])
    nodes = np.stack([10 + 2 * t, 5 - t], axis=1)  # shuffled along a sloped line
    adj = _adjacency(CandidateGraph.build(nodes))
    assert adj == {1: {3}, 3: {1, 4}, 4: {3, 0}, 0: {4, 2}, 2: {0}}
    same = CandidateGraph.build(np.zeros((3, 2)))
    assert sum(len(v) for v in _adjacency(same).values()) == 4  # a chain of 3


def test_duplicate_point_is_joined_to_its_twin():
    nodes = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 4.0], [4.0, 4.0], [4.0, 4.0]])
    graph = CandidateGraph.build(nodes)
    assert 4 in graph.neighbours(3) and 3 in graph.neighbours(4)
    # Qhull keeps one twin; the other hangs off it alone.
    assert sorted([graph.neighbours(3).size, graph.neighbours(4).size])[0] == 1
    for i in range(3):
        assert graph.neighbours(i).size >= 2


def test_rejects_bad_inputs():
    with pytest.raises(ValueError, match="at least one node"):
        CandidateGraph.build(np.zeros((0, 2)))
    with pytest.raises(ValueError, match=r"\(C, 2\)"):
        CandidateGraph.build(np.zeros((4, 3)))
    with pytest.raises(IndexError):
        CandidateGraph.build(np.zeros((1, 2))).neighbours(1)
