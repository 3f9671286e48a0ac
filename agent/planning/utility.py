"""The terms of the paper's path utility, each batched over candidate paths.

    U(P) = I(f; y | P) − λ_cost · C_path(P) − λ_visit · v̄(P)

with ``I = ½ log det(I_d + Σ_f / σ_n²)`` over the path's waypoints, ``C_path`` the polyline
length in metres and ``v̄`` the mean coverage-mask value under the waypoints.
"""

from __future__ import annotations

import numpy as np

from agent.planning.coverage import CoverageMask


def mutual_information(cov: np.ndarray, paths: np.ndarray, noise_var: float) -> np.ndarray:
    """``(P,)`` mutual information ``½ log det(I + cov[path, path] / noise_var)`` per path, in nats.

    ``cov`` is the ``(C, C)`` posterior covariance of f at the candidates; ``paths`` is ``(P, d)``
    indices into it (the waypoints counted). ``d == 0`` gives zeros.
    """
    cov = np.asarray(cov, dtype=float)
    paths = np.asarray(paths)
    if cov.ndim != 2 or cov.shape[0] != cov.shape[1]:
        raise ValueError(f"expected a square (C, C) covariance, got shape {cov.shape}")
    if paths.ndim != 2:
        raise ValueError(f"expected paths of shape (P, d), got {paths.shape}")
    if not noise_var > 0:
        raise ValueError(f"expected noise_var > 0, got {noise_var}")
    p, d = paths.shape
    if d == 0 or p == 0:
        return np.zeros(p)
    sub = cov[paths[:, :, None], paths[:, None, :]]
    a = sub / noise_var + np.eye(d)
    sign, logdet = np.linalg.slogdet(a)
    if np.any(sign <= 0):
        raise ValueError(
            "expected a positive semi-definite covariance: I + cov/noise_var has a non-positive "
            f"determinant for {int(np.count_nonzero(sign <= 0))} of {p} paths"
        )
    return 0.5 * logdet


def path_length_m(points_m: np.ndarray) -> np.ndarray:
    """``(P,)`` polyline length in metres of each path in ``points_m`` (``(P, d, 2)``)."""
    pts = np.asarray(points_m, dtype=float)
    if pts.ndim != 3 or pts.shape[2] != 2:
        raise ValueError(f"expected points_m of shape (P, d, 2), got {pts.shape}")
    return np.sqrt(np.sum(np.diff(pts, axis=1) ** 2, axis=2)).sum(axis=1)


def revisit_fraction(coverage: CoverageMask, points_m: np.ndarray) -> np.ndarray:
    """``(P,)`` mean coverage-mask value (in [0, 1]) under the waypoints ``points_m`` (``(P, d, 2)``).

    ``d == 0`` gives zeros.
    """
    pts = np.asarray(points_m, dtype=float)
    if pts.ndim != 3 or pts.shape[2] != 2:
        raise ValueError(f"expected points_m of shape (P, d, 2), got {pts.shape}")
    if pts.shape[1] == 0:
        return np.zeros(pts.shape[0])
    return coverage.values_at(pts).mean(axis=1)
