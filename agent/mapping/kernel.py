"""The Matérn 3/2 kernel (the paper's eq. 2), its padded Gram matrix and Cholesky factor.

    k(x, x') = σf² (1 + √3 r / ℓ) exp(−√3 r / ℓ),   r = ‖x − x'‖₂

Points are in the GP's normalised [0, 1] coordinates (see ``units.UnitFrame``). ``matern32``
(``jax.numpy``) is the reference implementation, traced inside jitted code (Gram matrices, the
MAP objective). Two numpy fast paths compute the same formula without jax:

- ``matern32_np``: the large ``N × M`` cross-covariances against the evaluation grid and the
  small incremental ones, written in cache-sized row blocks straight into a caller's buffer (no
  ``N × M`` temporaries);
- ``objective.LogDensity``: the Gram matrix and its derivatives from cached distances.

Tests check both against ``matern32`` (``tests/agent/mapping/test_references.py``).

Data of a growing size are padded to **size buckets** (half-octaves: 16, 24, 32, 48, …) so jitted
code compiles once per bucket rather than once per ``N``. Padded points are masked: their rows
and columns of the Gram matrix are those of the identity, so the Cholesky factor of the padded
matrix is ``blockdiag(L, I)`` and neither a quadratic form with zero-padded ``y`` nor the
log-determinant changes.

The jax functions compute in float64 under ``precision.float64()`` (the Cholesky factors of
near-duplicate observations need it); ``padded_cholesky`` enters it itself.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial.distance import cdist

from agent.mapping.precision import in_float64

SQRT3 = float(np.sqrt(3.0))
MIN_BUCKET = 16
_BLOCK_ELEMENTS = 1 << 18  # ≈ 2 MiB of float64 per row block in matern32_np


def matern32(x1: jax.Array, x2: jax.Array, signal_var: jax.Array, lengthscale: jax.Array) -> jax.Array:
    """Matérn 3/2 covariance ``(n, m)`` between points ``x1 (n, 2)`` and ``x2 (m, 2)`` (jax).

    The distance uses a guarded square root so gradients stay finite at ``r = 0``.
    """
    d2 = jnp.sum((x1[:, None, :] - x2[None, :, :]) ** 2, axis=-1)
    positive = d2 > 0.0
    r = jnp.where(positive, jnp.sqrt(jnp.where(positive, d2, 1.0)), 0.0)
    s = SQRT3 * r / lengthscale
    return signal_var * (1.0 + s) * jnp.exp(-s)


def matern32_np(
    x1: np.ndarray,
    x2: np.ndarray,
    signal_var: float,
    lengthscale: float,
    *,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Matérn 3/2 covariance ``(n, m)`` between ``x1 (n, 2)`` and ``x2 (m, 2)`` (numpy).

    ``out``, if given, must be a C-contiguous float64 ``(n, m)`` array; it is filled in place and
    returned. Work proceeds in row blocks of about 2 MiB so the temporaries stay in cache.
    """
    x1 = np.asarray(x1, dtype=np.float64)
    x2 = np.asarray(x2, dtype=np.float64)
    n, m = x1.shape[0], x2.shape[0]
    if out is None:
        out = np.empty((n, m))
    elif out.shape != (n, m) or out.dtype != np.float64 or not out.flags.c_contiguous:
        raise ValueError(
            f"expected out as a C-contiguous float64 array of shape {(n, m)}, "
            f"got {out.dtype} {out.shape} (c_contiguous={out.flags.c_contiguous})"
        )
    if n == 0 or m == 0:
        return out
    rows = max(1, _BLOCK_ELEMENTS // m)
    tmp = np.empty((min(rows, n), m))
    neg_c = -SQRT3 / float(lengthscale)
    for i0 in range(0, n, rows):
        block = out[i0 : i0 + rows]
        e = tmp[: block.shape[0]]
        cdist(x1[i0 : i0 + rows], x2, out=block)
        block *= neg_c  # −s
        np.exp(block, out=e)  # exp(−s)
        block -= 1.0  # −(1 + s)
        block *= e  # −(1 + s) exp(−s)
        block *= -float(signal_var)
    return out


def matern32_f32(x1: np.ndarray, x2: np.ndarray, signal_var: float, lengthscale: float) -> np.ndarray:
    """``matern32_np`` in float32, ``(n, m)``: the distances from the coordinate differences in
    float32 (errors ~1e-7 of σf²), in row blocks of about 2 MiB like ``matern32_np``; for a
    float32 solve that rounds the kernel anyway (``gp.whitened_grid``), at 3/4 of its time."""
    a = np.asarray(x1, dtype=np.float32)
    b = np.asarray(x2, dtype=np.float32)
    n, m = a.shape[0], b.shape[0]
    out = np.empty((n, m), dtype=np.float32)
    if n == 0 or m == 0:
        return out
    rows = max(1, _BLOCK_ELEMENTS // m)
    tmp = np.empty((min(rows, n), m), dtype=np.float32)
    c = np.float32(SQRT3 / float(lengthscale))
    bx, by = b[:, 0], b[:, 1]
    for i0 in range(0, n, rows):
        block = out[i0 : i0 + rows]
        e = tmp[: block.shape[0]]
        np.subtract(a[i0 : i0 + rows, :1], bx, out=block)
        block *= block
        np.subtract(a[i0 : i0 + rows, 1:], by, out=e)
        e *= e
        block += e
        np.sqrt(block, out=block)
        block *= -c  # −s
        np.exp(block, out=e)  # exp(−s)
        block -= 1.0  # −(1 + s)
        block *= e
        block *= np.float32(-float(signal_var))
    return out


def bucket_size(n: int, *, minimum: int = MIN_BUCKET) -> int:
    """The padded size for ``n`` points: the smallest ``2^k`` or ``3·2^k`` that is ``>= max(n, minimum)``.

    Half-octave buckets (16, 24, 32, 48, 64, 96, …) bound the padding overhead of an O(P³)
    factorisation at (1.5)³ ≈ 3.4× instead of 8× for powers of two, for twice the compilations.
    """
    if n < 0:
        raise ValueError(f"expected n >= 0, got {n}")
    size = max(int(n), int(minimum), 1)
    power = 1 << (size - 1).bit_length()  # smallest power of two >= size
    three_quarters = 3 * power // 4  # 3·2^(k−2): exact, since power >= 16
    return three_quarters if three_quarters >= size else power


def pad_points(x: np.ndarray, y: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Zero-pad ``x (n, 2)`` and ``y (n,)`` to ``size`` rows; returns ``(x_pad, y_pad, mask)``.

    ``mask`` is a float64 ``(size,)`` array, 1.0 for the ``n`` real points and 0.0 for padding.
    """
    n = x.shape[0]
    if size < n:
        raise ValueError(f"expected a padded size >= n = {n}, got {size}")
    x_pad = np.zeros((size, 2))
    y_pad = np.zeros(size)
    mask = np.zeros(size)
    x_pad[:n] = x
    y_pad[:n] = y
    mask[:n] = 1.0
    return x_pad, y_pad, mask


def masked_gram(
    x_pad: jax.Array,
    mask: jax.Array,
    signal_var: jax.Array,
    lengthscale: jax.Array,
    diag_var: jax.Array,
) -> jax.Array:
    """Padded training covariance ``(P, P)``: ``K_M32 + diag(diag_var)`` on real points, ``I`` on padding.

    ``diag_var`` (a scalar or ``(P,)``) is the noise variance plus jitter, ``σn² + ε`` in the
    paper's eq. 3, or ``σn²·r + ε`` with each observation's noise scale ``r``.
    """
    k = matern32(x_pad, x_pad, signal_var, lengthscale)
    both = mask[:, None] * mask[None, :]
    return k * both + jnp.diag(mask * diag_var + (1.0 - mask))


@jax.jit
def _padded_cholesky(
    x_pad: jax.Array,
    mask: jax.Array,
    signal_var: jax.Array,
    lengthscale: jax.Array,
    diag_var: jax.Array,
) -> jax.Array:
    return jnp.linalg.cholesky(masked_gram(x_pad, mask, signal_var, lengthscale, diag_var))


@in_float64
def padded_cholesky(
    x_pad: jax.Array | np.ndarray,
    mask: jax.Array | np.ndarray,
    signal_var: jax.Array | float,
    lengthscale: jax.Array | float,
    diag_var: jax.Array | np.ndarray | float,
) -> jax.Array:
    """Lower Cholesky factor ``(P, P)`` of ``masked_gram``; NaN entries if it is not positive definite.

    Computed in float64; compiled once per padded size ``P``.
    """
    return _padded_cholesky(x_pad, mask, signal_var, lengthscale, diag_var)
