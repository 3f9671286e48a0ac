"""The GP posterior of the weed map, kept up to date on a fixed evaluation grid.

The model is the paper's (§"Gaussian Process"): zero mean, Matérn 3/2 kernel, training
covariance ``K = K_M32(X, X) + σn² R + ε I`` with jitter ``ε = 1e-6``, where ``R = diag(r)``
holds each observation's noise scale (1 for every frame at the paper's one altitude; a frame
from higher up is noisier, ``r > 1``, see ``agent.camera.noise``), all in normalised [0, 1]
field coordinates (``UnitFrame``). With the lower Cholesky factor ``L L^T = K``:

    z = L⁻¹ y,   A = L⁻¹ K(X, G)   (N × M, G the M grid points)
    mean(G) = A^T z,   var(G) = σf² − Σ_rows A²          (latent f, no noise)

Adding k points appends k rows to ``L``, ``z`` and ``A`` (a block Cholesky update):

    B = L⁻¹ K(X, X_new),   L₂₂ L₂₂^T = K(X_new, X_new) + σn² R_new + ε I − B^T B
    A_new = L₂₂⁻¹ (K(X_new, G) − B^T A),   z_new = L₂₂⁻¹ (y_new − B^T z)
    mean += A_new^T z_new,   var −= Σ_rows A_new²

so one point costs O(N·M) (one pass over ``A``) and never copies the N × M state: ``GPMap`` is
immutable, and the maps derived from each other share append-only buffers with spare capacity.
A map writes only rows past its own ``n``, and only when no other map has claimed them; otherwise
(or when the buffers are full) it copies its rows into new buffers of doubled capacity. Rows a
map can see are never written again, so maps may be read and extended from several threads.

If a Cholesky factor fails (not positive definite, e.g. duplicate points with a tiny noise
variance) the map is refactored with the jitter escalated tenfold until it succeeds; ``jitter``
reports the value in use. Grid variances are clipped at 0.

``L`` lives in a square buffer with spare capacity, so solves with it run blockwise on strided
views (``_forward_solve``) rather than copying its ``n × n`` block each step. ``A`` may be stored
in float32 (``grid_dtype``): a step then reads half the memory (the step's cost is one pass over
``A``), for errors of ~1e-6 in the grid mean and variance; everything else stays float64.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np
from scipy.linalg import blas, solve_triangular

from agent.mapping import threads
from agent.mapping.kernel import matern32_f32, matern32_np
from agent.mapping.priors import LOG_2PI
from agent.mapping.units import UnitFrame

__all__ = ["CrossSolve", "GPInputError", "GPMap", "GPNumericalError", "Hyperparameters", "UnitFrame"]

DEFAULT_JITTER = 1e-6
_MIN_CAPACITY = 32
_MAX_ESCALATIONS = 16
# A pivot d² of a Cholesky factor is at least σn² + ε in exact arithmetic; below half of that, or
# below 1e-11 σf² (where roundoff in d² = k(x, x) + σn² + ε − |b|² swamps it), the factor failed.
_PIVOT_FRACTION = 0.5
_PIVOT_FLOOR = 1e-11
_SOLVE_BLOCK = 256  # rows per block of the forward substitution on the strided L buffer
_GRID_CHUNK = 2048  # grid columns per chunk when A is formed from scratch
_PARALLEL_ELEMENTS = 1 << 21  # a grid pass over fewer entries stays in one thread
GRID_DTYPES = (np.float64, np.float32)
# A rebuild of a float32 grid state solves in float32 while cond(L) stays below this (errors of
# ~cond · 6e-8 relative; see ``whitened_grid``), else in float64.
_SINGLE_SOLVE_COND = 1e3


class GPInputError(ValueError):
    """Observations or query points of the wrong shape or with non-finite values."""


class GPNumericalError(RuntimeError):
    """The Cholesky factor could not be formed even after escalating the jitter."""


@dataclass(frozen=True)
class Hyperparameters:
    """GP hyperparameters in normalised-coordinate units (variances of the weed fraction)."""

    signal_var: float
    lengthscale: float
    noise_var: float

    def __post_init__(self) -> None:
        for name in ("signal_var", "lengthscale", "noise_var"):
            value = float(getattr(self, name))
            if not (np.isfinite(value) and value > 0.0):
                raise ValueError(f"expected {name} finite and > 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, value)

    @classmethod
    def prior_median(cls) -> Hyperparameters:
        """The medians of the paper's priors: σf² = 1, ℓ = 0.05, σn² = e⁻³."""
        return cls(signal_var=1.0, lengthscale=0.05, noise_var=float(np.exp(-3.0)))

    def log_array(self) -> np.ndarray:
        """``[log σf², log ℓ, log σn²]`` (3,)."""
        return np.log([self.signal_var, self.lengthscale, self.noise_var])

    @classmethod
    def from_log_array(cls, theta: np.ndarray) -> Hyperparameters:
        """Inverse of ``log_array``."""
        sf2, ell, sn2 = np.exp(np.asarray(theta, dtype=float))
        return cls(signal_var=float(sf2), lengthscale=float(ell), noise_var=float(sn2))


class _Buffers:
    """Append-only storage shared by a chain of maps: rows ``[0, n_used)`` are written once."""

    __slots__ = ("x", "y", "r", "z", "a", "l", "n_used", "_lock")

    def __init__(self, capacity: int, m: int, dtype: type = np.float64) -> None:
        self.x = np.zeros((capacity, 2))
        self.y = np.zeros(capacity)
        self.r = np.ones(capacity)
        self.z = np.zeros(capacity)
        self.a: np.ndarray = np.empty((capacity, m), dtype=dtype)
        self.l = np.zeros((capacity, capacity))
        self.n_used = 0
        self._lock = threading.Lock()

    @property
    def capacity(self) -> int:
        return self.y.shape[0]

    def claim(self, n: int, k: int) -> bool:
        """Reserve rows ``[n, n + k)`` for the map with ``n`` rows, if nobody wrote past ``n``."""
        with self._lock:
            if self.n_used == n and n + k <= self.capacity:
                self.n_used = n + k
                return True
            return False

    def copy_rows(self, n: int, capacity: int) -> _Buffers:
        """New buffers holding rows ``[0, n)`` of these, with ``n_used = n``."""
        new = _Buffers(capacity, self.a.shape[1], self.a.dtype.type)
        new.x[:n], new.y[:n], new.r[:n], new.z[:n] = self.x[:n], self.y[:n], self.r[:n], self.z[:n]
        new.a[:n] = self.a[:n]
        new.l[:n, :n] = self.l[:n, :n]
        new.n_used = n
        return new


def _read_only(a: np.ndarray) -> np.ndarray:
    view = a.view()
    view.setflags(write=False)
    return view


def _points(name: str, x: np.ndarray) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise GPInputError(f"expected {name} of shape (n, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int((~np.isfinite(arr)).sum())
        raise GPInputError(f"expected finite {name}, found {bad} non-finite values")
    return np.ascontiguousarray(arr)


def _trsm_rows(l_lower: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Overwrite the C-contiguous ``b (n, m)`` with ``L⁻¹ b`` (``L`` C-contiguous lower, (n, n)),
    in ``b``'s precision (float64 or float32; ``L`` of the same dtype)."""
    if b.size == 0:
        return b
    trsm = blas.strsm if b.dtype == np.float32 else blas.dtrsm
    # b^T is Fortran-ordered (m, n): solve X · L^T = b^T in place, X = (L⁻¹ b)^T.
    out = trsm(1.0, l_lower.T, b.T, side=1, lower=0, trans_a=0, overwrite_b=1)
    if not np.shares_memory(out, b):
        b[...] = out.T
    return b


def _forward_solve(l_buf: np.ndarray, n: int, b: np.ndarray) -> np.ndarray:
    """Overwrite ``b (n, k)`` with ``L⁻¹ b``, ``L = l_buf[:n, :n]`` lower, by row blocks.

    The off-diagonal blocks are used as strided views (BLAS takes the leading dimension), so
    nothing of size ``n × n`` is copied.
    """
    for j0 in range(0, n, _SOLVE_BLOCK):
        j1 = min(n, j0 + _SOLVE_BLOCK)
        if j0:
            b[j0:j1] -= l_buf[j0:j1, :j0] @ b[:j0]
        b[j0:j1] = solve_triangular(l_buf[j0:j1, j0:j1], b[j0:j1], lower=True, check_finite=False)
    return b


def flush_tiny(x: np.ndarray) -> np.ndarray:
    """Zero, in place, the entries of ``x`` below √(smallest normal) of its dtype; returns ``x``.

    A product of two such entries would be subnormal, and subnormal arithmetic makes the grid
    pass 1.5-3x slower on x86 (measured with float32: far-away kernel values are ~1e-20). The
    values dropped (< 1.1e-19 in float32, < 1.5e-154 in float64) change nothing measurable.
    """
    limit = math.sqrt(float(np.finfo(x.dtype).tiny))
    x[np.abs(x) < limit] = 0.0
    return x


def _rows_times_block(v: np.ndarray, a: np.ndarray, out: np.ndarray, cols: slice) -> None:
    if v.shape[0] <= 3:
        for r, row in enumerate(v):
            out[r, cols] = row @ a[:, cols]
    else:
        out[:, cols] = v @ a[:, cols]


def column_blocks(m: int, parts: int) -> list[slice]:
    """``parts`` contiguous slices covering ``range(m)`` (fewer if ``m < parts``)."""
    edges = np.linspace(0, m, max(1, parts) + 1).astype(int)
    return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b > a]


def rows_times(v: np.ndarray, a: np.ndarray) -> np.ndarray:
    """``v @ a`` for a few rows ``v (k, n)`` and a large ``a (n, M)``, as float64 ``(k, M)``.

    ``v`` is cast to ``a``'s dtype and its tiny entries flushed (``flush_tiny``; ``a`` is stored
    flushed). For k <= 3 one matrix-vector product per row: OpenBLAS's GEMM with so few rows is
    slower than that many passes over ``a`` (measured: 2 rows 1.4x, 8 rows 0.6x the time).
    Under ``threads.compute_threads`` a large ``a`` is cut into column blocks, one per worker
    (measured at n = 1000, M = 16384, float32 on 2 cores: 3.7 ms in one thread, 2.4 ms in two
    blocks).
    """
    v = flush_tiny(np.array(v, dtype=a.dtype, order="C"))
    k, m = v.shape[0], a.shape[1]
    out = np.empty((k, m), dtype=a.dtype)
    parts = threads.grid_workers() if a.size >= _PARALLEL_ELEMENTS else 1
    threads.parallel_map(lambda cols: _rows_times_block(v, a, out, cols), column_blocks(m, parts))
    return out.astype(np.float64, copy=False)


def whitened_grid(
    l_lower: np.ndarray,
    x: np.ndarray,
    grid: np.ndarray,
    signal_var: float,
    lengthscale: float,
    out: np.ndarray,
    z: np.ndarray | None = None,
    *,
    single: bool = False,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Fill ``out (n, M)`` with ``L⁻¹ K(x, grid)`` (flushed, in ``out``'s dtype), ``_GRID_CHUNK``
    grid columns at a time, the chunks spread over ``threads.grid_workers()``.

    Returns ``Σ_rows (L⁻¹K)²`` per column ``(M,)`` and, with ``z (n,)``, ``(L⁻¹K)ᵀ z`` ``(M,)``
    (else None): the variance reduction and the mean of a posterior whose factor is ``L``, summed
    in the precision of the solve. ``l_lower`` is C-contiguous lower ``(n, n)``. ``single``: the triangular
    solve runs in float32 (the kernel too, ``kernel.matern32_f32``), half the time of the
    float64 solve; for a well-conditioned ``L`` (a noise variance that is not tiny against σf²)
    the mean and variance move by ~1e-4 of their scale (``tests/agent/mapping/test_rebuild.py``).
    """
    m = grid.shape[0]
    sumsq = np.empty(m)
    proj = None if z is None else np.empty(m)
    l_solve = l_lower.astype(np.float32) if single else l_lower

    z_solve = None if z is None else z.astype(l_solve.dtype)

    def columns(cols: slice) -> None:
        if single:
            a = matern32_f32(x, grid[cols], signal_var, lengthscale)
        else:
            a = matern32_np(x, grid[cols], signal_var, lengthscale)
        _trsm_rows(l_solve, a)
        flush_tiny(a)
        out[:, cols] = a
        sumsq[cols] = np.einsum("ij,ij->j", a, a)
        if proj is not None and z_solve is not None:
            proj[cols] = a.T @ z_solve

    threads.parallel_map(columns, [slice(c0, min(m, c0 + _GRID_CHUNK)) for c0 in range(0, m, _GRID_CHUNK)])
    return sumsq, proj


def _pivots_ok(l_factor: np.ndarray, diag_var: float, signal_var: float) -> bool:
    d = np.diagonal(l_factor)
    least = max(_PIVOT_FRACTION * diag_var, _PIVOT_FLOOR * signal_var)
    return bool(np.all(np.isfinite(l_factor)) and np.all(d * d >= least))


def _condition_bound(n: int, signal_var: float, least_diag_var: float, most_diag_var: float) -> float:
    """An upper bound on the condition number of ``L`` (``L Lᵀ = K``): ``K``'s eigenvalues lie
    in ``[least, n·σf² + most]`` for diagonal noise plus jitter between ``least`` and ``most``,
    and ``cond(L) = √cond(K)``."""
    return math.sqrt((n * signal_var + most_diag_var) / least_diag_var)


def _escalate(jitter: float, signal_var: float) -> float:
    return max(10.0 * jitter, 1e-10 * signal_var)


def noise_scales(r: np.ndarray | None, k: int) -> np.ndarray:
    """``(k,)`` float64 noise scales: ones for None, else ``r`` checked finite and > 0."""
    if r is None:
        return np.ones(k)
    rv = np.asarray(r, dtype=np.float64).reshape(-1)
    if rv.shape != (k,):
        raise GPInputError(f"expected noise_scale of shape ({k},) to match the points, got {np.shape(r)}")
    if not np.all(np.isfinite(rv) & (rv > 0)):
        raise GPInputError("expected every noise_scale finite and > 0")
    return rv


@dataclass(frozen=True, eq=False)
class CrossSolve:
    """``V = L⁻¹ K(X, Q)`` ``(n, q)``: a map's first ``n`` observations solved against the points
    ``Q_unit (q, 2)``, what the posterior covariance at any of them is made of
    (``GPMap.covariance_of``). ``chain`` is the buffers it was solved against: a later map of
    the same chain (``add``) extends it by the rows of its new observations in O(k·n·q)
    (``GPMap.cross_solve``) instead of solving all ``n`` rows again in O(n²·q)."""

    q_unit: np.ndarray
    v: np.ndarray
    n: int
    chain: object
    hyper: Hyperparameters

    def with_points(self, other: CrossSolve) -> CrossSolve:
        """These points and ``other``'s (solved against the same map), as one."""
        if other.chain is not self.chain or other.n != self.n or other.hyper != self.hyper:
            raise GPInputError("expected two cross solves of the same map")
        q = np.concatenate([self.q_unit, other.q_unit])
        return CrossSolve(q, np.concatenate([self.v, other.v], axis=1), self.n, self.chain, self.hyper)


class GPMap:
    """Immutable GP posterior that also keeps the posterior mean/variance on M grid points.

    Build one with ``GPMap.create``; ``add`` and ``refit`` return new maps and leave this one valid.
    """

    __slots__ = ("_grid", "_hyper", "_jitter", "_base_jitter", "_buf", "_n", "_mean", "_var")

    def __init__(
        self,
        grid: np.ndarray,
        hyper: Hyperparameters,
        jitter: float,
        base_jitter: float,
        buf: _Buffers,
        n: int,
        mean: np.ndarray,
        var: np.ndarray,
    ) -> None:
        self._grid, self._hyper, self._jitter, self._base_jitter = grid, hyper, jitter, base_jitter
        self._buf, self._n = buf, n
        self._mean, self._var = _read_only(mean), _read_only(var)

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def create(
        cls,
        grid_unit: np.ndarray,
        hyper: Hyperparameters,
        *,
        jitter: float = DEFAULT_JITTER,
        grid_dtype: type = np.float64,
    ) -> GPMap:
        """The prior (no data) on grid points ``grid_unit (M, 2)``: mean 0, variance σf².

        ``grid_dtype`` (``np.float64`` or ``np.float32``) is the storage type of ``A (N, M)``.
        """
        grid = _read_only(_points("grid_unit", grid_unit).copy())
        if grid.shape[0] == 0:
            raise GPInputError("expected at least one grid point, got grid_unit of shape (0, 2)")
        if not (np.isfinite(jitter) and jitter >= 0.0):
            raise ValueError(f"expected jitter finite and >= 0, got {jitter!r}")
        if grid_dtype not in GRID_DTYPES:
            raise ValueError(f"expected grid_dtype np.float64 or np.float32, got {grid_dtype!r}")
        m = grid.shape[0]
        return cls(
            grid,
            hyper,
            float(jitter),
            float(jitter),
            _Buffers(_MIN_CAPACITY, m, grid_dtype),
            0,
            np.zeros(m),
            np.full(m, hyper.signal_var),
        )

    @classmethod
    def _factorised(
        cls,
        grid: np.ndarray,
        x: np.ndarray,
        y: np.ndarray,
        r: np.ndarray,
        hyper: Hyperparameters,
        base_jitter: float,
        jitter: float,
        dtype: type,
    ) -> GPMap:
        """A full factorisation of ``(x, y)`` with noise scales ``r``, escalating the jitter from
        ``jitter`` if needed."""
        n, m = x.shape[0], grid.shape[0]
        sf2, ell, sn2 = hyper.signal_var, hyper.lengthscale, hyper.noise_var
        capacity = max(_MIN_CAPACITY, n + max(64, n // 2))
        buf = _Buffers(capacity, m, dtype)
        if n == 0:
            return cls(grid, hyper, jitter, base_jitter, buf, 0, np.zeros(m), np.full(m, sf2))
        gram = matern32_np(x, x, sf2, ell)
        diag = np.diag_indices(n)
        kernel_diag = gram[diag].copy()
        least_noise = sn2 * float(np.min(r))
        for _ in range(_MAX_ESCALATIONS):
            gram[diag] = kernel_diag + sn2 * r + jitter
            try:  # LAPACK on the n × n Gram matrix (the padded jax factor cost 5x as much at n = 1100)
                lc = np.linalg.cholesky(gram)
                if _pivots_ok(lc, least_noise + jitter, sf2):
                    break
            except np.linalg.LinAlgError:
                pass
            jitter = _escalate(jitter, sf2)
        else:
            raise GPNumericalError(
                f"Cholesky of K failed for n = {n} points even with jitter {jitter:.3g} "
                f"(signal_var {sf2:.3g}, noise_var {sn2:.3g})"
            )
        lc = np.ascontiguousarray(lc)
        buf.l[:n, :n] = lc
        buf.x[:n], buf.y[:n], buf.r[:n] = x, y, r
        z = solve_triangular(lc, y, lower=True, check_finite=False)
        buf.z[:n] = z
        buf.n_used = n
        cond = _condition_bound(n, sf2, least_noise + jitter, sn2 * float(np.max(r)) + jitter)
        single = dtype is np.float32 and cond <= _SINGLE_SOLVE_COND
        sumsq, mean = whitened_grid(lc, x, grid, sf2, ell, buf.a[:n], z, single=single)
        assert mean is not None  # asked for with z
        return cls(grid, hyper, jitter, base_jitter, buf, n, mean, np.maximum(sf2 - sumsq, 0.0))

    # -- state --------------------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of observations."""
        return self._n

    @property
    def X_unit(self) -> np.ndarray:
        """Observation locations ``(n, 2)`` in unit coordinates (read-only)."""
        return _read_only(self._buf.x[: self._n])

    @property
    def y(self) -> np.ndarray:
        """Observed values ``(n,)`` (read-only)."""
        return _read_only(self._buf.y[: self._n])

    @property
    def noise_scale(self) -> np.ndarray:
        """Each observation's noise scale ``(n,)``: its noise variance is ``σn² · r`` (read-only)."""
        return _read_only(self._buf.r[: self._n])

    @property
    def hyper(self) -> Hyperparameters:
        return self._hyper

    @property
    def jitter(self) -> float:
        """The jitter ε in use (the requested one unless a Cholesky failure escalated it)."""
        return self._jitter

    @property
    def grid_unit(self) -> np.ndarray:
        """The evaluation grid ``(M, 2)`` in unit coordinates (read-only)."""
        return self._grid

    @property
    def grid_mean(self) -> np.ndarray:
        """Posterior mean of the latent f on the grid, ``(M,)`` (read-only)."""
        return self._mean

    @property
    def grid_var(self) -> np.ndarray:
        """Posterior variance of the latent f on the grid (no noise), ``(M,)``, >= 0 (read-only)."""
        return self._var

    @property
    def log_marginal_likelihood(self) -> float:
        """``log p(y | X, θ)`` of the observations under the current factor (0.0 for n = 0).

        A fast path of the reference ``hyper.masked_log_marginal_likelihood`` (at this map's
        ``jitter``) from the factor already held.
        """
        n = self._n
        if n == 0:
            return 0.0
        z = self._buf.z[:n]
        logdet_half = float(np.sum(np.log(np.diagonal(self._buf.l)[:n])))
        return float(-0.5 * z @ z - logdet_half - 0.5 * n * LOG_2PI)

    def __repr__(self) -> str:
        return f"GPMap(n={self._n}, m={self._grid.shape[0]}, hyper={self._hyper}, jitter={self._jitter:.3g})"

    @property
    def grid_dtype(self) -> type:
        """Storage type of ``A`` (``np.float64`` or ``np.float32``)."""
        return self._buf.a.dtype.type

    # -- updates ------------------------------------------------------------------------------
    def add(self, X_unit: np.ndarray, y: np.ndarray, noise_scale: np.ndarray | None = None) -> GPMap:
        """The posterior after ``k`` more observations ``X_unit (k, 2)``, ``y (k,)``, of noise
        variance ``σn² · noise_scale`` (``(k,)``, default 1)."""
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
        n, buf, hyp = self._n, self._buf, self._hyper
        sf2, ell = hyp.signal_var, hyp.lengthscale
        dv = hyp.noise_var * r_new + self._jitter
        x_old, a_old, z_old = buf.x[:n], buf.a[:n], buf.z[:n]

        b = matern32_np(x_old, x_new, sf2, ell)  # (n, k) → L⁻¹ K(X, X_new)
        _forward_solve(buf.l, n, b)
        s = matern32_np(x_new, x_new, sf2, ell) - b.T @ b
        s[np.diag_indices(k)] += dv
        try:
            l22 = np.linalg.cholesky(s)
            ok = _pivots_ok(l22, float(np.min(dv)), sf2)
        except np.linalg.LinAlgError:
            ok = False
        if not ok:
            x_all = np.concatenate([x_old, x_new])
            y_all = np.concatenate([buf.y[:n], y_new])
            r_all = np.concatenate([buf.r[:n], r_new])
            return GPMap._factorised(
                self._grid, x_all, y_all, r_all, hyp, self._base_jitter, _escalate(self._jitter, sf2), self.grid_dtype
            )

        a_new = matern32_np(x_new, self._grid, sf2, ell)  # (k, M)
        if n > 0:
            a_new -= rows_times(b.T, a_old)
        l22c = np.ascontiguousarray(l22)
        _trsm_rows(l22c, a_new)
        z_new = solve_triangular(l22c, y_new - b.T @ z_old, lower=True, check_finite=False)
        mean = self._mean + a_new.T @ z_new
        var = np.maximum(self._var - np.einsum("ij,ij->j", a_new, a_new), 0.0)

        if buf.claim(n, k):
            target = buf
        else:
            capacity = max(2 * buf.capacity, n + k, _MIN_CAPACITY)
            if buf.n_used > n and n + k <= buf.capacity:
                capacity = buf.capacity  # branching off an older map: same size suffices
            target = buf.copy_rows(n, capacity)
            target.n_used = n + k
        target.x[n : n + k], target.y[n : n + k], target.z[n : n + k] = x_new, y_new, z_new
        target.r[n : n + k] = r_new
        target.a[n : n + k] = a_new
        flush_tiny(target.a[n : n + k])
        target.l[n : n + k, :n] = b.T
        target.l[n : n + k, n : n + k] = l22c
        return GPMap(self._grid, hyp, self._jitter, self._base_jitter, target, n + k, mean, var)

    def refit(self, hyper: Hyperparameters) -> GPMap:
        """The posterior of the same observations under ``hyper``: a full refactor (base jitter),
        or this map itself where ``hyper`` is its own and its factor has the base jitter."""
        if hyper == self._hyper and self._jitter == self._base_jitter:
            return self
        n = self._n
        return GPMap._factorised(
            self._grid,
            self._buf.x[:n].copy(),
            self._buf.y[:n].copy(),
            self._buf.r[:n].copy(),
            hyper,
            self._base_jitter,
            self._base_jitter,
            self.grid_dtype,
        )

    def predict_refit(self, hyper: Hyperparameters, Q_unit: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """What ``refit(hyper).predict(Q_unit)`` gives, without the grid: O(n³ + n²·q) for the
        factor under ``hyper`` and the points, not O(n²·M) for the whole grid. None when that
        factor needs more than the base jitter (``refit`` would escalate it)."""
        q = _points("Q_unit", Q_unit)
        n = self._n
        sf2, ell, sn2 = hyper.signal_var, hyper.lengthscale, hyper.noise_var
        if n == 0:
            return np.zeros(q.shape[0]), np.full(q.shape[0], sf2)
        x, y, r = self._buf.x[:n], self._buf.y[:n], self._buf.r[:n]
        gram = matern32_np(x, x, sf2, ell)
        gram[np.diag_indices(n)] += sn2 * r + self._base_jitter
        try:
            lc = np.linalg.cholesky(gram)
        except np.linalg.LinAlgError:
            return None
        if not _pivots_ok(lc, sn2 * float(np.min(r)) + self._base_jitter, sf2):
            return None
        z = solve_triangular(lc, y, lower=True, check_finite=False)
        v = solve_triangular(lc, matern32_np(x, q, sf2, ell), lower=True, check_finite=False)
        return v.T @ z, np.maximum(sf2 - np.einsum("ij,ij->j", v, v), 0.0)

    # -- queries ------------------------------------------------------------------------------
    def _solve_cross(self, q: np.ndarray) -> np.ndarray:
        """``V = L⁻¹ K(X, Q)`` (n, m)."""
        n = self._n
        v = matern32_np(self._buf.x[:n], q, self._hyper.signal_var, self._hyper.lengthscale)
        return _forward_solve(self._buf.l, n, v)

    def extends(self, cross: CrossSolve) -> bool:
        """Whether ``cross`` was solved against this map or an earlier one of its chain."""
        return cross.chain is self._buf and cross.n <= self._n and cross.hyper == self._hyper

    def cross_solve(self, Q_unit: np.ndarray, last: CrossSolve | None = None) -> CrossSolve:
        """``V = L⁻¹ K(X, Q)`` of this map at ``Q_unit (q, 2)``; from ``last`` (the same points,
        ``extends(last)``) only the rows of the observations added since are solved:
        ``V₂ = L₂₂⁻¹ (K(X₂, Q) − L₂₁ V₁)``, the block forward substitution."""
        q = _points("Q_unit", Q_unit)
        n, buf = self._n, self._buf
        if last is None or not self.extends(last) or not np.array_equal(last.q_unit, q):
            return CrossSolve(q, self._solve_cross(q), n, buf, self._hyper)
        n0 = last.n
        if n0 == n:
            return last
        rows = matern32_np(buf.x[n0:n], q, self._hyper.signal_var, self._hyper.lengthscale)
        if n0:
            rows -= buf.l[n0:n, :n0] @ last.v
        l22 = np.ascontiguousarray(buf.l[n0:n, n0:n])
        rows = solve_triangular(l22, rows, lower=True, check_finite=False)
        return CrossSolve(q, np.concatenate([last.v, rows]), n, buf, self._hyper)

    def covariance_of(self, cross: CrossSolve, idx: np.ndarray) -> np.ndarray:
        """``covariance(cross.q_unit[idx])`` from ``cross`` (solved against this very map)."""
        if cross.chain is not self._buf or cross.n != self._n or cross.hyper != self._hyper:
            raise GPInputError(f"expected a cross solve of this map (n = {self._n}), got one of n = {cross.n}")
        q = cross.q_unit[idx]
        cov = matern32_np(q, q, self._hyper.signal_var, self._hyper.lengthscale)
        if self._n > 0:
            v = cross.v[:, idx]
            cov -= v.T @ v
            cov = 0.5 * (cov + cov.T)
        d = np.diag_indices(q.shape[0])
        cov[d] = np.maximum(cov[d], 0.0)
        return cov

    def predict(self, Q_unit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and variance (>= 0) of the latent f at ``Q_unit (m, 2)``: two ``(m,)``."""
        q = _points("Q_unit", Q_unit)
        sf2 = self._hyper.signal_var
        if self._n == 0:
            return np.zeros(q.shape[0]), np.full(q.shape[0], sf2)
        v = self._solve_cross(q)
        mean = v.T @ self._buf.z[: self._n]
        var = np.maximum(sf2 - np.einsum("ij,ij->j", v, v), 0.0)
        return mean, var

    def covariance(self, Q_unit: np.ndarray) -> np.ndarray:
        """Posterior covariance ``(m, m)`` of the latent f at ``Q_unit (m, 2)`` (symmetric, diag >= 0)."""
        q = _points("Q_unit", Q_unit)
        cov = matern32_np(q, q, self._hyper.signal_var, self._hyper.lengthscale)
        if self._n > 0:
            v = self._solve_cross(q)
            cov -= v.T @ v
            cov = 0.5 * (cov + cov.T)
        d = np.diag_indices(q.shape[0])
        cov[d] = np.maximum(cov[d], 0.0)
        return cov
