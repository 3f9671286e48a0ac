import numpy as np
import pytest

from agent.camera.frame import Footprint
from agent.mapping.grid import Grid
from agent.planning.coverage import CoverageMask
from agent.planning.utility import mutual_information, path_length_m, revisit_fraction


def _matern32(a: np.ndarray, b: np.ndarray, ell: float = 0.3) -> np.ndarray:
    r = np.sqrt(np.sum((a[:, None] - b[None]) ** 2, axis=2))
    s = np.sqrt(3.0) * r / ell
    return (1 + s) * np.exp(-s)


def _posterior_cov(rng: np.random.Generator, c: int) -> np.ndarray:
    x = rng.uniform(0, 1, (c, 2))
    obs = rng.uniform(0, 1, (6, 2))
    kxx = _matern32(obs, obs) + 0.05 * np.eye(6)
    kxs = _matern32(obs, x)
    return _matern32(x, x) - kxs.T @ np.linalg.solve(kxx, kxs)


def test_mutual_information_matches_a_per_path_formula():
    rng = np.random.default_rng(0)
    cov = _posterior_cov(rng, 30)
    paths = np.stack([rng.choice(30, 4, replace=False) for _ in range(50)])
    noise_var = 0.05
    got = mutual_information(cov, paths, noise_var)
    ref = [0.5 * np.log(np.linalg.det(np.eye(4) + cov[np.ix_(p, p)] / noise_var)) for p in paths]
    np.testing.assert_allclose(got, ref, rtol=1e-10)
    # Independent waypoints: the sum of per-point information.
    diag = np.diag([0.1, 1.0, 2.0])
    np.testing.assert_allclose(mutual_information(diag, np.array([[0, 1, 2]]), 0.5), [0.5 * np.log(1.2 * 3.0 * 5.0)])
    assert mutual_information(cov, np.zeros((3, 0), dtype=int), 0.05).tolist() == [0.0, 0.0, 0.0]


def test_mutual_information_rejects_bad_inputs():
    with pytest.raises(ValueError, match="noise_var"):
        mutual_information(np.eye(2), np.array([[0, 1]]), 0.0)
    with pytest.raises(ValueError, match="square"):
        mutual_information(np.ones((2, 3)), np.array([[0, 1]]), 0.1)
    with pytest.raises(ValueError, match="semi-definite"):
        mutual_information(np.diag([-1.0, 0.0]), np.array([[0, 1]]), 0.1)


def test_path_length_is_the_polyline_length():
    pts = np.array([[[0.0, 0.0], [3.0, 4.0], [3.0, 10.0]], [[1.0, 1.0], [1.0, 1.0], [2.0, 1.0]]])
    np.testing.assert_allclose(path_length_m(pts), [11.0, 1.0])


def test_revisit_fraction_is_the_mean_mask_value_under_the_waypoints():
    grid = Grid(origin_m=(0.0, 0.0), cell_m=1.0, shape=(10, 10))
    cov = CoverageMask.empty(grid).mark(Footprint(center_x_m=2.0, center_y_m=2.0, side_m=4.0))
    pts = np.array([[[1.5, 1.5], [2.5, 2.5], [8.5, 8.5], [9.5, 0.5]], [[0.5, 0.5], [3.5, 3.5], [1.5, 2.5], [3.9, 0.1]]])
    np.testing.assert_allclose(revisit_fraction(cov, pts), [0.5, 1.0])
    assert revisit_fraction(cov, np.zeros((2, 0, 2))).tolist() == [0.0, 0.0]
