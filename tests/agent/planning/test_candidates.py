import numpy as np

from agent.mapping.grid import Grid
from agent.mapping.representations.base import Partition
from agent.planning.ipp import candidate_positions


def test_leaves_straddling_the_field_edge_get_an_in_field_candidate():
    grid = Grid(origin_m=(0.0, 0.0), cell_m=1.0, shape=(4, 4))
    index = np.array([[0, 0, 1, 1], [0, 0, 1, 1], [2, 2, 3, 3], [2, 2, 3, 3]])
    part = Partition.from_index_map(grid, index, np.zeros((4, 4)))
    mask = np.zeros((4, 4), dtype=bool)
    mask[:, 0] = True  # only the western column is field
    mask[0, 3] = True  # and one cell of leaf 1
    points, leaves = candidate_positions(part, mask)
    assert sorted(leaves.tolist()) == [0, 1, 2]  # leaf 3 has no field cell
    for p, leaf in zip(points, leaves):
        iy, ix = grid.cell_of(p[None])
        assert mask[iy[0], ix[0]] and index[iy[0], ix[0]] == leaf
    assert np.allclose(points[leaves.tolist().index(1)], [3.5, 0.5])


def test_a_leaf_whose_centroid_is_inside_keeps_it():
    grid = Grid(origin_m=(0.0, 0.0), cell_m=1.0, shape=(2, 2))
    part = Partition.from_index_map(grid, np.zeros((2, 2), dtype=int), np.zeros((2, 2)))
    points, leaves = candidate_positions(part, np.ones((2, 2), dtype=bool))
    assert leaves.tolist() == [0] and np.allclose(points, [[1.0, 1.0]])


def test_thinning_keeps_the_highest_priority_candidate_per_square():
    from agent.planning.ipp import thin_candidates

    points = np.array([[0.2, 0.2], [0.8, 0.9], [1.5, 0.5], [5.0, 5.0], [5.1, 5.2]])
    priority = np.array([1.0, 3.0, 2.0, 0.5, 0.7])
    keep = thin_candidates(points, priority, spacing_m=1.0)
    assert keep.tolist() == [1, 2, 4]
    # Candidates already farther apart than the spacing are all kept.
    lattice = np.stack(np.meshgrid(np.arange(5) * 3.9 + 1.95, np.arange(4) * 3.9 + 1.95), -1).reshape(-1, 2)
    assert len(thin_candidates(lattice, np.zeros(len(lattice)), 2.075)) == len(lattice)
