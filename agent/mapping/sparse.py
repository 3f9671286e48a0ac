"""A sparse GP map for thousands of observations: inducing points on a sub-lattice of the grid.

The approximation is Titsias' variational free energy (VFE) posterior with ``m`` inducing points
``Z`` (for given hyperparameters its predictive equals the projected-process/DTC one). In the
whitened form, with ``Lu Luᵀ = K(Z, Z) + ε_u I``, ``σ_i² = σn² r_i + ε`` (``r_i`` the
observation's noise scale) and ``a_i = Lu⁻¹ k_Z(x_i)/σ_i``:

    B = I + Σ_i a_i a_iᵀ,   S = B⁻¹,   u = Σ_i a_i y_i / σ_i,   c = S u
    W = Lu⁻¹ K(Z, G)   (m × M, fixed per refit)
    mean(G) = Wᵀ c,    var(G) = σf² − Σ_rows W² + Σ_rows (B^{-½} W)²

Adding ``k`` points is a rank-k downdate of ``S`` (Woodbury; ``B`` has eigenvalues >= 1, so this
is benign): ``H = S a R⁻ᵀ`` with ``R Rᵀ = I + aᵀ S a``, ``S ← S − H Hᵀ``. It costs one pass over
``S_r`` (``S`` at the last refit, m × m) and one over ``W``: the grid update is
``mean += Wᵀ Δc``, ``var −= Σ_j (Wᵀ H_j)²``, so a step is O(m·M + m²) whatever N is. ``S`` is kept
as ``S_r − Hs Hsᵀ`` with the rows ``Hs`` appended since the refit (folded into a new ``S_r``
when there are more than m/16), so maps stay immutable and share append-only buffers like
``GPMap``. ``W`` may be stored in float32 (``grid_dtype``).

Inducing points (``lattice_inducing``) sit on every ``s``-th grid cell centre, ``s`` chosen so the
spacing is at most ``spacing_per_lengthscale · ℓ`` (default ½: Matérn 3/2 needs it; at ℓ
spacing the map is visibly smoothed), capped at ``max_points`` by widening the spacing.
"""

from __future__ import annotations

import math
import threading

import numpy as np
from scipy.linalg import blas, lapack, solve_triangular

from agent.mapping import threads
from agent.mapping.gp import (
    _SINGLE_SOLVE_COND,
    DEFAULT_JITTER,
    GRID_DTYPES,
    GPInputError,
    GPNumericalError,
    Hyperparameters,
    _points,
    _read_only,
    _trsm_rows,
    noise_scales,
    rows_times,
    whitened_grid,
)
from agent.mapping.kernel import matern32_np

__all__ = ["SparseGPMap", "lattice_inducing"]

_INDUCING_JITTER = 1e-6  # relative to σf², on the diagonal of K(Z, Z)
_GRID_CHUNK = 2048
_OBS_CHUNK = 1024  # observations whitened at once in a refit: O(m · this) memory, not O(m · n)
_MIN_CAPACITY = 64


def lattice_inducing(
    grid_unit: np.ndarray,
    grid_shape: tuple[int, int],
    lengthscale: float,
    *,
    spacing_per_lengthscale: float = 0.5,
    max_points: int = 2048,
    region: np.ndarray | None = None,
) -> np.ndarray:
    """Inducing points ``(m, 2)``: every ``s``-th centre of the ``(ny, nx)`` grid ``grid_unit``.

    ``grid_unit (ny·nx, 2)`` row-major over ``[iy, ix]`` with square cells. ``s`` is the largest
    stride whose spacing is <= ``spacing_per_lengthscale · lengthscale``, raised until at most
    ``max_points`` remain. ``region`` (``(ny, nx)`` bool), if given, keeps only lattice points in
    it (e.g. the field mask, dilated by a few lengthscales).
    """
    ny, nx = grid_shape
    g = np.asarray(grid_unit, dtype=np.float64)
    if g.shape != (ny * nx, 2):
        raise GPInputError(f"expected grid_unit of shape ({ny * nx}, 2) for grid_shape {grid_shape}, got {g.shape}")
    if region is not None and np.shape(region) != (ny, nx):
        raise GPInputError(f"expected region of shape {(ny, nx)}, got {np.shape(region)}")
    if not (lengthscale > 0 and spacing_per_lengthscale > 0 and max_points >= 1):
        raise ValueError(
            f"expected lengthscale, spacing_per_lengthscale > 0 and max_points "
            f">= 1, got {lengthscale}, {spacing_per_lengthscale}, {max_points}"
        )
    g = g.reshape(ny, nx, 2)
    cell = float(np.hypot(*(g[0, 1] - g[0, 0]))) if nx > 1 else float(np.hypot(*(g[1, 0] - g[0, 0])))
    stride = max(1, int(math.floor(spacing_per_lengthscale * lengthscale / cell)))
    keep = np.ones((ny, nx), bool) if region is None else np.asarray(region, bool)
    while True:
        rows = np.arange(stride // 2, ny, stride)
        cols = np.arange(stride // 2, nx, stride)
        sel = np.zeros((ny, nx), bool)
        sel[np.ix_(rows, cols)] = True
        sel &= keep
        if sel.sum() <= max_points or stride >= max(ny, nx):
            break
        stride += 1
    z = g[sel]
    if z.shape[0] == 0:  # an empty region: one point at the grid centre keeps the maths valid
        z = g.reshape(-1, 2).mean(axis=0, keepdims=True)
    return z


def _solves_single(l_lower: np.ndarray, dtype: type) -> bool:
    """Whether a float32 grid state may solve against the lower factor ``l_lower`` in float32:
    while its condition number (LAPACK's estimate, O(m²)) stays below ``_SINGLE_SOLVE_COND``
    (errors of ~cond · 6e-8 relative). ``L Lᵀ = K(Z, Z) + ε`` at a spacing of ℓ/4 to ℓ/2 has
    cond(L) ~ 10 to 50, and ``B = I + A Aᵀ`` about the same."""
    if dtype is not np.float32:
        return False
    rcond, info = lapack.dtrcon(l_lower, norm="1", uplo="L")
    return info == 0 and rcond > 0 and 1.0 / rcond <= _SINGLE_SOLVE_COND


def _h_rows(m: int, needed: int = 0) -> int:
    """Rows of ``H`` a chain keeps room for: the low-rank rows are folded into ``S_r`` past
    ``m // 16`` (see ``SparseGPMap.add``), so ``m // 16`` and a margin, or ``needed`` if more
    (a first add of many points at once)."""
    return max(m // 16 + _MIN_CAPACITY, needed)


class _Rows:
    """Append-only storage of a chain of sparse maps: points, and ``H`` rows since the refit."""

    __slots__ = ("x", "y", "r", "h", "n0", "n_used", "_lock")

    def __init__(self, capacity: int, m: int, n0: int, h_rows: int | None = None) -> None:
        self.x = np.zeros((capacity, 2))
        self.y = np.zeros(capacity)
        self.r = np.ones(capacity)
        # row i − n0 holds H of point i >= n0: at most _h_rows(m) of them before a fold
        self.h = np.zeros((max(1, _h_rows(m) if h_rows is None else h_rows), m))
        self.n0 = n0
        self.n_used = 0
        self._lock = threading.Lock()

    def claim(self, n: int, k: int) -> bool:
        with self._lock:
            if self.n_used == n and n + k <= self.x.shape[0] and n - self.n0 + k <= self.h.shape[0]:
                self.n_used = n + k
                return True
            return False

    def copy_rows(self, n: int, capacity: int, h_rows: int) -> _Rows:
        new = _Rows(capacity, self.h.shape[1], self.n0, max(h_rows, n - self.n0))
        new.x[:n], new.y[:n], new.r[:n] = self.x[:n], self.y[:n], self.r[:n]
        new.h[: n - self.n0] = self.h[: n - self.n0]
        new.n_used = n
        return new


class _Basis:
    """What a refit fixes: inducing points, ``Lu``, ``W`` and the residual prior variance."""

    __slots__ = ("grid", "z", "hyper", "lu", "w", "resid", "jitter")

    def __init__(self, grid: np.ndarray, z: np.ndarray, hyper: Hyperparameters, jitter: float, dtype: type) -> None:
        sf2, ell = hyper.signal_var, hyper.lengthscale
        m, big_m = z.shape[0], grid.shape[0]
        kuu = matern32_np(z, z, sf2, ell)
        eps = _INDUCING_JITTER * sf2
        for _ in range(12):
            k = kuu.copy()
            k[np.diag_indices(m)] += eps
            lu, info = lapack.dpotrf(k.T, lower=1, clean=1, overwrite_a=1)  # symmetric: k.T is k, in Fortran order
            if info == 0 and np.all(np.diagonal(lu) > 0):
                break
            eps *= 10.0
        else:
            raise GPNumericalError(f"Cholesky of K(Z, Z) failed for m = {m} inducing points")
        self.grid, self.z, self.hyper = grid, z, hyper
        self.lu = np.ascontiguousarray(lu)
        self.jitter = jitter
        self.w: np.ndarray = np.empty((m, big_m), dtype=dtype)
        single = _solves_single(self.lu, dtype)
        sumsq, _ = whitened_grid(self.lu, z, grid, sf2, ell, self.w, single=single)
        self.resid = np.maximum(sf2 - sumsq, 0.0)

    def sigma(self, r: np.ndarray) -> np.ndarray:
        """Each observation's noise std ``sqrt(σn²·r + ε)`` for noise scales ``r (k,)``."""
        return np.sqrt(self.hyper.noise_var * r + self.jitter)

    def whiten(self, x: np.ndarray, sigma: np.ndarray) -> np.ndarray:
        """``a = Lu⁻¹ K(Z, x) / σ`` (m, k), column j divided by ``sigma[j]``."""
        a = matern32_np(self.z, x, self.hyper.signal_var, self.hyper.lengthscale)
        if a.shape[1] == 1:  # a triangular matrix-vector solve: 3x faster than dtrsm here
            # lu.T is Lᵀ in Fortran order: solve (Lᵀ)ᵀ v = L v = k
            return blas.dtrsv(self.lu.T, a[:, 0], lower=0, trans=1)[:, None] / sigma
        return _trsm_rows(self.lu, a) / sigma


class SparseGPMap:
    """Immutable VFE posterior on M grid points with ``m`` inducing points; ``GPMap``'s interface.

    Build one with ``SparseGPMap.create``; ``add`` and ``refit`` return new maps.
    """

    __slots__ = ("_basis", "_jitter", "_rows", "_n", "_s_r", "_u", "_c", "_mean", "_var", "_dtype")

    def __init__(
        self,
        basis: _Basis,
        jitter: float,
        rows: _Rows,
        n: int,
        s_r: np.ndarray,
        u: np.ndarray,
        c: np.ndarray,
        mean: np.ndarray,
        var: np.ndarray,
        dtype: type,
    ) -> None:
        self._basis, self._jitter, self._rows, self._n = basis, jitter, rows, n
        self._s_r, self._u, self._c = s_r, u, c
        self._mean, self._var, self._dtype = _read_only(mean), _read_only(var), dtype

    @classmethod
    def create(
        cls,
        grid_unit: np.ndarray,
        hyper: Hyperparameters,
        inducing_unit: np.ndarray,
        *,
        jitter: float = DEFAULT_JITTER,
        grid_dtype: type = np.float32,
    ) -> SparseGPMap:
        """The prior on ``grid_unit (M, 2)`` with inducing points ``inducing_unit (m, 2)``."""
        return cls.fit(
            grid_unit, hyper, inducing_unit, np.zeros((0, 2)), np.zeros(0), jitter=jitter, grid_dtype=grid_dtype
        )

    @classmethod
    def fit(
        cls,
        grid_unit: np.ndarray,
        hyper: Hyperparameters,
        inducing_unit: np.ndarray,
        X_unit: np.ndarray,
        y: np.ndarray,
        *,
        jitter: float = DEFAULT_JITTER,
        grid_dtype: type = np.float32,
        noise_scale: np.ndarray | None = None,
    ) -> SparseGPMap:
        """The posterior of observations ``X_unit (n, 2)``, ``y (n,)`` (noise variances
        ``σn² · noise_scale``, default 1), factorised from scratch."""
        grid = _read_only(_points("grid_unit", grid_unit).copy())
        if grid.shape[0] == 0:
            raise GPInputError("expected at least one grid point, got grid_unit of shape (0, 2)")
        if not (np.isfinite(jitter) and jitter >= 0.0):
            raise ValueError(f"expected jitter finite and >= 0, got {jitter!r}")
        if grid_dtype not in GRID_DTYPES:
            raise ValueError(f"expected grid_dtype np.float64 or np.float32, got {grid_dtype!r}")
        x = _points("X_unit", X_unit).copy()
        yv = np.asarray(y, dtype=np.float64).reshape(-1).copy()
        if yv.shape != (x.shape[0],) or not np.all(np.isfinite(yv)):
            raise GPInputError(f"expected finite y of shape ({x.shape[0]},), got {np.shape(y)}")
        r = noise_scales(noise_scale, x.shape[0]).copy()
        return cls._factorised(
            grid, _points("inducing_unit", inducing_unit).copy(), x, yv, r, hyper, float(jitter), grid_dtype
        )

    @classmethod
    def _factorised(
        cls,
        grid: np.ndarray,
        z: np.ndarray,
        x: np.ndarray,
        y: np.ndarray,
        r: np.ndarray,
        hyper: Hyperparameters,
        jitter: float,
        dtype: type,
    ) -> SparseGPMap:
        if z.shape[0] == 0:
            raise GPInputError("expected at least one inducing point, got shape (0, 2)")
        basis = _Basis(grid, z, hyper, jitter, dtype)
        n, m = x.shape[0], z.shape[0]
        rows = _Rows(max(_MIN_CAPACITY, n + max(64, n // 2)), m, n)
        rows.x[:n], rows.y[:n], rows.r[:n], rows.n_used = x, y, r, n
        lb = None
        if n == 0:
            s_r, u = np.eye(m), np.zeros(m)
        else:
            # B = I + A Aᵀ and u = A (y/σ), summed over blocks of observations: the whitened
            # A (m, n) and its kernel's temporaries are never held for all n at once.
            b, u = np.zeros((m, m)), np.zeros(m)
            for i0 in range(0, n, _OBS_CHUNK):
                i1 = min(n, i0 + _OBS_CHUNK)
                sigma = basis.sigma(r[i0:i1])
                a = basis.whiten(x[i0:i1], sigma)  # (m, k)
                b += a @ a.T
                u += a @ (y[i0:i1] / sigma)
            b[np.diag_indices(m)] += 1.0  # eigenvalues >= 1, always factorisable
            lb, info = lapack.dpotrf(b.T, lower=1, clean=1, overwrite_a=1)  # in B's place (symmetric)
            del b
            s_r, info_inv = lapack.dpotri(lb, lower=1)  # the lower half; the upper is lb's zeros
            if info != 0 or info_inv != 0:
                raise GPNumericalError(f"factorising I + A Aᵀ failed (m = {m}, n = {n})")
            s_r += np.tril(s_r, -1).T
        c = s_r @ u
        mean, var = np.empty(grid.shape[0]), np.empty(grid.shape[0])
        # Σ_rows (Lb⁻¹ W)², O(m²·M): in float32 for a float32 W while Lb is well conditioned
        # (B's eigenvalues are >= 1), 1.8x faster than in float64 (m = 1849, M = 16,384).
        lb_solve = lb
        if lb is not None and _solves_single(lb, dtype):
            lb_solve = lb.astype(np.float32)

        def grid_columns(cols: slice) -> None:  # the posterior on these grid cells
            w = np.asarray(basis.w[:, cols], dtype=np.float64)
            mean[cols] = w.T @ c
            if lb_solve is None:
                var[cols] = basis.resid[cols] + np.einsum("ij,ij->j", w, w)
            else:
                w_solve = w if lb_solve.dtype == np.float64 else basis.w[:, cols]
                v = solve_triangular(lb_solve, w_solve, lower=True, check_finite=False)
                var[cols] = basis.resid[cols] + np.einsum("ij,ij->j", v, v, dtype=np.float64)

        big_m = grid.shape[0]  # the chunks over the grid workers, as the basis's
        threads.parallel_map(
            grid_columns, [slice(c0, min(big_m, c0 + _GRID_CHUNK)) for c0 in range(0, big_m, _GRID_CHUNK)]
        )
        return cls(basis, jitter, rows, n, s_r, u, c, mean, np.maximum(var, 0.0), dtype)

    # -- state --------------------------------------------------------------------------------
    @property
    def n(self) -> int:
        return self._n

    @property
    def X_unit(self) -> np.ndarray:
        return _read_only(self._rows.x[: self._n])

    @property
    def y(self) -> np.ndarray:
        return _read_only(self._rows.y[: self._n])

    @property
    def noise_scale(self) -> np.ndarray:
        return _read_only(self._rows.r[: self._n])

    @property
    def hyper(self) -> Hyperparameters:
        return self._basis.hyper

    @property
    def jitter(self) -> float:
        return self._jitter

    @property
    def grid_unit(self) -> np.ndarray:
        return self._basis.grid

    @property
    def inducing_unit(self) -> np.ndarray:
        """The inducing points ``(m, 2)`` (read-only)."""
        return _read_only(self._basis.z)

    @property
    def grid_mean(self) -> np.ndarray:
        return self._mean

    @property
    def grid_var(self) -> np.ndarray:
        return self._var

    @property
    def grid_dtype(self) -> type:
        return self._dtype

    def __repr__(self) -> str:
        return (
            f"SparseGPMap(n={self._n}, m={self._basis.z.shape[0]}, M={self._basis.grid.shape[0]}, hyper={self.hyper})"
        )

    def _hs(self) -> np.ndarray:
        """The rows ``H`` appended since ``S_r`` (t, m)."""
        rows = self._rows
        return rows.h[: self._n - rows.n0]

    def _s_times(self, v: np.ndarray) -> np.ndarray:
        """``S v`` for ``v (m, j)``, with ``S = S_r − Hsᵀ Hs``."""
        hs = self._hs()
        out = self._s_r @ v
        if hs.shape[0]:
            out -= hs.T @ (hs @ v)
        return out

    # -- updates ------------------------------------------------------------------------------
    def add(self, X_unit: np.ndarray, y: np.ndarray, noise_scale: np.ndarray | None = None) -> SparseGPMap:
        """The posterior after ``k`` more observations ``X_unit (k, 2)``, ``y (k,)`` of noise
        variance ``σn² · noise_scale`` (default 1)."""
        x_new = _points("X_unit", X_unit)
        y_new = np.asarray(y, dtype=np.float64).reshape(-1)
        k = x_new.shape[0]
        if y_new.shape != (k,):
            raise GPInputError(f"expected y of shape ({k},) to match X_unit, got {np.shape(y)}")
        if not np.all(np.isfinite(y_new)):
            bad = int((~np.isfinite(y_new)).sum())
            raise GPInputError(f"expected finite y, found {bad} non-finite values")
        r_new = noise_scales(noise_scale, k)
        if k == 0:
            return self
        basis, n, rows = self._basis, self._n, self._rows
        m = basis.z.shape[0]
        if n > rows.n0 and n - rows.n0 + k > m // 16:  # fold the low-rank rows into S_r first
            return self._folded().add(x_new, y_new, r_new)
        sigma = basis.sigma(r_new)
        a = basis.whiten(x_new, sigma)  # (m, k)
        g = self._s_times(a)  # S a, one pass over S_r
        c_mat = a.T @ g
        c_mat[np.diag_indices(k)] += 1.0
        r = np.linalg.cholesky(0.5 * (c_mat + c_mat.T))  # R Rᵀ = I + aᵀ S a
        h = solve_triangular(r, g.T, lower=True, check_finite=False)  # (k, m): S a = hᵀ Rᵀ
        u_new = self._u + a @ (y_new / sigma)
        # c' = S' u' = c + S a y/σ − hᵀ h u' = c + hᵀ γ, so the mean moves along the same rows
        gamma = r.T @ (y_new / sigma) - h @ u_new
        c_new = self._c + h.T @ gamma
        hw = rows_times(h, basis.w)  # (k, M)
        mean = self._mean + gamma @ hw
        var = np.maximum(self._var - np.einsum("ij,ij->j", hw, hw), 0.0)
        target = rows
        if not rows.claim(n, k):
            target = rows.copy_rows(n, max(2 * rows.x.shape[0], n + k), _h_rows(m, n - rows.n0 + k))
            target.n_used = n + k
        target.x[n : n + k], target.y[n : n + k], target.r[n : n + k] = x_new, y_new, r_new
        target.h[n - target.n0 : n - target.n0 + k] = h
        return SparseGPMap(basis, self._jitter, target, n + k, self._s_r, u_new, c_new, mean, var, self._dtype)

    def _folded(self) -> SparseGPMap:
        """The same posterior with ``S`` stored as a new ``S_r`` (no low-rank rows)."""
        n, hs = self._n, self._hs()
        s_r = self._s_r - hs.T @ hs
        rows = _Rows(max(_MIN_CAPACITY, n + max(64, n // 2)), self._basis.z.shape[0], n)
        rows.x[:n], rows.y[:n], rows.r[:n], rows.n_used = self._rows.x[:n], self._rows.y[:n], self._rows.r[:n], n
        return SparseGPMap(
            self._basis, self._jitter, rows, n, s_r, self._u, self._c, self._mean, self._var, self._dtype
        )

    def refit(self, hyper: Hyperparameters, *, inducing_unit: np.ndarray | None = None) -> SparseGPMap:
        """The posterior of the same observations under ``hyper`` (and new inducing points)."""
        z = self._basis.z if inducing_unit is None else _points("inducing_unit", inducing_unit)
        n = self._n
        return SparseGPMap._factorised(
            self._basis.grid,
            z.copy(),
            self._rows.x[:n].copy(),
            self._rows.y[:n].copy(),
            self._rows.r[:n].copy(),
            hyper,
            self._jitter,
            self._dtype,
        )

    # -- queries ------------------------------------------------------------------------------
    def _whitened_query(self, q: np.ndarray) -> np.ndarray:
        b = self._basis
        return _trsm_rows(b.lu, matern32_np(b.z, q, b.hyper.signal_var, b.hyper.lengthscale))

    def predict(self, Q_unit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and variance (>= 0) of the latent f at ``Q_unit (q, 2)``: two ``(q,)``."""
        q = _points("Q_unit", Q_unit)
        w = self._whitened_query(q)
        sf2 = self.hyper.signal_var
        var = sf2 - np.einsum("ij,ij->j", w, w) + np.einsum("ij,ij->j", w, self._s_times(w))
        return w.T @ self._c, np.maximum(var, 0.0)

    def covariance(self, Q_unit: np.ndarray) -> np.ndarray:
        """Posterior covariance ``(q, q)`` of the latent f at ``Q_unit (q, 2)``."""
        q = _points("Q_unit", Q_unit)
        b = self._basis
        w = self._whitened_query(q)
        cov = matern32_np(q, q, b.hyper.signal_var, b.hyper.lengthscale) - w.T @ w
        cov += w.T @ self._s_times(w)
        cov = 0.5 * (cov + cov.T)
        d = np.diag_indices(q.shape[0])
        cov[d] = np.maximum(cov[d], 0.0)
        return cov
