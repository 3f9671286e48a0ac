import numpy as np
import pytest

from agent.camera.frame import Footprint
from agent.mapping.grid import Grid
from agent.mapping.representations.base import Partition
from agent.mapping.representations.quadtree import build_quadtree
from agent.mapping.representations.sparse_grid import build_sparse_grid
from agent.planning.coverage import CoverageMask
from agent.planning.graph import CandidateGraph
from agent.planning.ipp import PlannerSettings, PlanningError, plan_next

GRID = Grid(origin_m=(0.0, 0.0), cell_m=1.0, shape=(16, 16))
NOISE_VAR = 0.01


def _blocks() -> Partition:
    """16 leaves of 4x4 cells, centroids (2 + 4i, 2 + 4j)."""
    return build_sparse_grid(GRID, np.zeros((16, 16)), np.ones((16, 16)), cells_per_side=4)


def _matern32(a: np.ndarray, b: np.ndarray, ell_m: float) -> np.ndarray:
    r = np.sqrt(np.sum((a[:, None] - b[None]) ** 2, axis=2))
    s = np.sqrt(3.0) * r / ell_m
    return (1 + s) * np.exp(-s)


def _gp_covariance(obs_m: np.ndarray, ell_m: float = 5.0):
    kxx = _matern32(obs_m, obs_m, ell_m) + NOISE_VAR * np.eye(len(obs_m))

    def covariance(points_m: np.ndarray) -> np.ndarray:
        kxs = _matern32(obs_m, points_m, ell_m)
        return _matern32(points_m, points_m, ell_m) - kxs.T @ np.linalg.solve(kxx, kxs)

    return covariance


def _reference_best(position, nodes, start, horizon, covariance, coverage, settings):
    """Brute force: every simple path by depth-first search, each scored with a direct formula."""
    graph = CandidateGraph.build(nodes)
    paths = []

    def walk(path):
        if len(path) == horizon + 1:
            paths.append(path)
            return
        for j in graph.neighbours(path[-1]):
            if j not in path:
                walk(path + [int(j)])

    walk([start])
    best = -np.inf
    for path in paths:
        pts = nodes[path[1:]]
        info = 0.5 * np.log(np.linalg.det(np.eye(len(pts)) + covariance(pts) / NOISE_VAR))
        flown = np.vstack([position, pts])
        length = sum(np.linalg.norm(flown[i + 1] - flown[i]) for i in range(len(flown) - 1))
        seen = np.mean([coverage.seen[int(p[1] // 1.0), int(p[0] // 1.0)] for p in pts])
        best = max(best, info - settings.lambda_cost * length - settings.lambda_visit * seen)
    return best, len(paths)


def test_goes_for_the_high_variance_node_two_hops_away_not_the_covered_neighbour():
    part = _blocks()
    mask = np.ones((16, 16), dtype=bool)
    coverage = CoverageMask.empty(GRID)
    for x, y in ((2.0, 2.0), (6.0, 2.0)):  # the UAV's own leaf and its east neighbour are seen
        coverage = coverage.mark(Footprint(center_x_m=x, center_y_m=y, side_m=4.0))
    hot = np.array([10.0, 2.0])

    def covariance(points_m):
        var = np.where(np.all(np.isclose(points_m, hot), axis=1), 1.0, 0.01)
        return np.diag(var)

    position = np.array([2.0, 2.0])
    plan = plan_next(position, part, mask, covariance, NOISE_VAR, coverage)
    assert plan.n_candidates == 16
    np.testing.assert_array_equal(plan.path_m[0], position)
    assert plan.path_m.shape == (5, 2)
    assert not np.allclose(plan.waypoint_m, [6.0, 2.0])  # the covered node next door is avoided
    assert np.any(np.all(np.isclose(plan.path_m[1:], hot), axis=1))  # the path reaches the hot node
    assert plan.revisit == 0.0
    # The information term is the known sum: one high-variance and three low-variance waypoints.
    assert plan.information == pytest.approx(0.5 * np.log(1 + 1.0 / NOISE_VAR) + 1.5 * np.log(2.0))
    ref, n_ref = _reference_best(position, part.centroids_m, 0, 4, covariance, coverage, PlannerSettings())
    assert plan.utility == pytest.approx(ref)
    assert plan.n_paths == n_ref


def test_matches_brute_force_under_a_gp_posterior():
    part = _blocks()
    mask = np.ones((16, 16), dtype=bool)
    obs = np.array([[2.0, 2.0], [6.0, 2.0], [6.0, 6.0], [3.0, 9.0]])
    coverage = CoverageMask.empty(GRID)
    for x, y in obs:
        coverage = coverage.mark(Footprint(center_x_m=x, center_y_m=y, side_m=4.0))
    covariance = _gp_covariance(obs)
    position = np.array([5.0, 7.0])  # inside the leaf centred at (6, 6)
    settings = PlannerSettings(horizon=3)
    plan = plan_next(position, part, mask, covariance, NOISE_VAR, coverage, settings)
    start = int(np.flatnonzero(np.all(part.centroids_m == [6.0, 6.0], axis=1))[0])
    ref, n_ref = _reference_best(position, part.centroids_m, start, 3, covariance, coverage, settings)
    assert plan.utility == pytest.approx(ref, rel=1e-9)
    assert plan.n_paths == n_ref
    pts = plan.path_m[1:]
    info = 0.5 * np.log(np.linalg.det(np.eye(3) + covariance(pts) / NOISE_VAR))
    assert plan.information == pytest.approx(info)
    assert plan.cost_m == pytest.approx(np.sum(np.linalg.norm(np.diff(plan.path_m, axis=0), axis=1)))
    assert plan.utility == pytest.approx(plan.information - 0.15 * plan.cost_m - 400.0 * plan.revisit)
    assert not np.allclose(plan.waypoint_m, [6.0, 6.0])


def test_uav_in_a_leaf_without_candidate_starts_from_its_own_position():
    part = _blocks()
    mask = np.ones((16, 16), dtype=bool)
    mask[0:4, 0:4] = False  # the south-west leaf is outside the field: its centroid is dropped
    calls = []

    def covariance(points_m):
        calls.append(points_m.copy())
        return _gp_covariance(np.array([[14.0, 14.0]]))(points_m)

    position = np.array([1.0, 1.0])
    plan = plan_next(position, part, mask, covariance, NOISE_VAR, CoverageMask.empty(GRID))
    assert plan.n_candidates == 15
    assert len(calls) == 1
    centroids = part.centroids_m[1:]  # leaf 0 is the dropped one
    for p in calls[0]:
        assert np.any(np.all(np.isclose(centroids, p), axis=1))
    assert not np.allclose(plan.waypoint_m, position)
    assert np.any(np.all(np.isclose(centroids, plan.waypoint_m), axis=1))
    np.testing.assert_array_equal(plan.path_m[0], position)


def test_fallback_candidate_when_no_centroid_is_in_the_field():
    part = build_quadtree(GRID, np.zeros((16, 16)), np.ones((16, 16)))  # one leaf, centroid (8, 8)
    assert part.n_leaves == 1
    mask = np.zeros((16, 16), dtype=bool)
    mask[0:2, :] = True  # a strip along the south edge
    position = np.array([2.0, 0.5])
    cov = _gp_covariance(np.array([[0.5, 0.5]]))
    plan = plan_next(position, part, mask, cov, NOISE_VAR, CoverageMask.empty(GRID))
    assert plan.n_candidates == 1
    np.testing.assert_allclose(plan.waypoint_m, [7.5, 0.5])  # the in-field cell nearest (8, 1)
    np.testing.assert_array_equal(plan.path_m, [position, [7.5, 0.5]])


def test_errors():
    part = _blocks()
    cov = _gp_covariance(np.array([[1.0, 1.0]]))
    with pytest.raises(PlanningError, match="no candidate"):
        plan_next(np.zeros(2), part, np.zeros((16, 16), bool), cov, NOISE_VAR, CoverageMask.empty(GRID))
    with pytest.raises(ValueError, match="field_mask of shape"):
        plan_next(np.zeros(2), part, np.ones((8, 8), bool), cov, NOISE_VAR, CoverageMask.empty(GRID))
    with pytest.raises(ValueError, match="covariance"):
        plan_next(np.zeros(2), part, np.ones((16, 16), bool), lambda p: np.eye(2), NOISE_VAR, CoverageMask.empty(GRID))
    with pytest.raises(ValueError, match="horizon"):
        PlannerSettings(horizon=0)


def test_the_last_plans_candidates_are_reused_while_they_hold(monkeypatch):
    """With the last plan's ``candidates`` the plan is the one made from scratch; the graph is
    the same object while the nodes are, and the candidates are computed again once the
    partition's leaves change."""
    import agent.planning.ipp as ipp

    rng = np.random.default_rng(3)
    mask = np.ones((16, 16), dtype=bool)
    covariance = _gp_covariance(rng.uniform(0, 16, (6, 2)))
    coverage = CoverageMask.empty(GRID)
    mean, var = rng.random((16, 16)), rng.random((16, 16))
    part = build_quadtree(GRID, mean, var)
    fresh = plan_next(np.array([3.0, 3.0]), part, mask, covariance, NOISE_VAR, coverage)
    assert fresh.candidates is not None
    monkeypatch.setattr(ipp, "candidate_positions", lambda *a: pytest.fail("candidates computed again"))
    # the same leaves (a new partition object, new means): nothing of the partition is recomputed
    again = build_quadtree(GRID, mean, var)
    reused = plan_next(np.array([3.0, 3.0]), again, mask, covariance, NOISE_VAR, coverage, last=fresh.candidates)
    assert reused.candidates is not None and reused.candidates.graph is fresh.candidates.graph
    np.testing.assert_array_equal(reused.path_m, fresh.path_m)
    assert reused.utility == fresh.utility
    monkeypatch.undo()
    # other leaves: computed from them, as without ``last``
    other = _blocks()
    moved = plan_next(np.array([3.0, 3.0]), other, mask, covariance, NOISE_VAR, coverage, last=fresh.candidates)
    want = plan_next(np.array([3.0, 3.0]), other, mask, covariance, NOISE_VAR, coverage)
    assert moved.candidates is not None and moved.candidates.graph is not fresh.candidates.graph
    np.testing.assert_array_equal(moved.path_m, want.path_m)
    assert moved.n_candidates == want.n_candidates == 16
