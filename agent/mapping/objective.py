"""The hyperparameter log density in closed form with LAPACK: value, gradient and Hessian.

A numpy fast path of the reference ``hyper.log_density_log_params`` — the log posterior density of
``θ = (log σf², log ℓ, log σn²)`` under the paper's model (zero mean, Matérn 3/2,
``K = K_M32 + σn² R + ε I`` with ``R = diag(r)`` the observations' noise scales (all 1 at one
altitude), LogNormal priors, plus the log-Jacobian ``Σθ``) — evaluated on
unpadded data with numpy/LAPACK instead of jax. On a 2-core CPU it is 3-5x faster than the
jitted jax version at N = 500-1000 and needs no compilation. It writes out the Matérn 3/2
kernel (reference ``kernel.matern32``) on cached distances and the prior (reference
``priors.log_prior`` plus ``Σθ``) in closed form; ``tests/agent/mapping/test_references.py``
checks value, gradient and Hessian against jax autodiff of the references.

With ``a = log σf²``, ``b = log ℓ``, ``c = log σn²``, ``s = √3 d / ℓ`` (``d`` the distance),
``Dv = σn² R + ε I`` and ``α = K⁻¹ y``, the derivatives of ``K`` are

    K_a = σf² (1 + s) e^{−s} = K − Dv,   K_b = D = σf² s² e^{−s},   K_c = σn² R,
    K_aa = K_a,  K_ab = D,  K_bb = σf² s² (s − 2) e^{−s},  K_cc = K_c,  K_ac = K_bc = 0,

and the log-likelihood ``L = −½ yᵀα − ½ log|K| − ½ N log 2π`` has

    ∂_j L = ½ αᵀK_jα − ½ tr(K⁻¹K_j)
    ∂_jk L = −αᵀK_j K⁻¹ K_k α + ½ αᵀK_jkα + ½ tr(K⁻¹K_j K⁻¹K_k) − ½ tr(K⁻¹K_jk).

The traces need ``K⁻¹`` (``dpotri``); those with the diagonal ``Dv`` or ``R`` are quadratic
forms in ``K⁻¹∘K⁻¹``. The Hessian adds one ``N³`` product ``K⁻¹D`` (in float32 from ``N = 256``
on). Each
``θ ~ Normal(μ, σ)`` prior (the LogNormal of the variable times its Jacobian) adds
``−(θ − μ)/σ²`` and ``−1/σ²``. Pairwise distances are computed once per data set.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import lapack
from scipy.spatial.distance import cdist

from agent.mapping.kernel import SQRT3
from agent.mapping.priors import LOG_2PI, PRIOR_MU, PRIOR_SIGMA

__all__ = ["LogDensity"]

# From this N on, the Hessian's one N³ product K⁻¹D runs in float32: twice as fast (14 against
# 30 ms at N = 1000), relative errors ~1e-6 in the Hessian. The value and gradient stay float64,
# so Newton's fixed point (the MAP estimate) is unchanged.
_HESSIAN_F32_ABOVE = 256


class LogDensity:
    """``log p(θ | X, y)`` (unnormalised, log-space density) of fixed data, with derivatives.

    ``X_unit (n, 2)`` in unit coordinates and ``y (n,)`` are copied; ``n = 0`` is the prior.
    ``evaluate`` returns ``-inf`` (and zero derivatives) where ``K`` is not positive definite or
    the density overflows, so optimisers and samplers back off. Counts its evaluations in
    ``n_evals``. Not thread-safe: use one instance per thread.
    """

    def __init__(
        self, X_unit: np.ndarray, y: np.ndarray, *, jitter: float, noise_scale: np.ndarray | None = None
    ) -> None:
        self.x = np.array(X_unit, dtype=np.float64).reshape(-1, 2)
        self.y = np.array(y, dtype=np.float64).reshape(-1)
        if self.y.shape != (self.x.shape[0],):
            raise ValueError(f"expected y of shape ({self.x.shape[0]},), got {np.shape(y)}")
        self.r = (
            np.ones(self.y.shape[0]) if noise_scale is None else np.array(noise_scale, dtype=np.float64).reshape(-1)
        )
        if self.r.shape != self.y.shape or not np.all(np.isfinite(self.r) & (self.r > 0)):
            raise ValueError(f"expected noise_scale of shape {self.y.shape}, finite and > 0")
        self.jitter = float(jitter)
        self.n = self.y.shape[0]
        self._r = cdist(self.x, self.x) if self.n else np.zeros((0, 0))
        self.n_evals = 0

    def prior(self, theta: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """Log prior of ``θ`` (log space), its gradient ``(3,)`` and Hessian ``(3, 3)``.

        The closed form of ``priors.log_prior(θ) + Σθ``: each ``θ_j ~ Normal(μ_j, σ_j)``.
        """
        z = (np.asarray(theta, dtype=np.float64) - PRIOR_MU) / PRIOR_SIGMA
        value = float(np.sum(-np.log(PRIOR_SIGMA) - 0.5 * LOG_2PI - 0.5 * z * z))
        return value, -z / PRIOR_SIGMA, np.diag(-1.0 / PRIOR_SIGMA**2)

    def value_and_grad(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        """``log p(θ | X, y)`` and its gradient ``(3,)``; ``(-inf, 0)`` where not finite."""
        value, grad, _ = self.evaluate(theta, hessian=False)
        return value, grad

    def evaluate(self, theta: np.ndarray, *, hessian: bool) -> tuple[float, np.ndarray, np.ndarray | None]:
        """Value, gradient ``(3,)`` and (if ``hessian``) Hessian ``(3, 3)`` of the log density."""
        self.n_evals += 1
        theta = np.asarray(theta, dtype=np.float64)
        lp, lp_grad, lp_hess = self.prior(theta)
        if self.n == 0:
            return lp, lp_grad, (lp_hess if hessian else None)
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            out = self._likelihood(theta, hessian)
        if out is None:
            return -math.inf, np.zeros(3), (np.zeros((3, 3)) if hessian else None)
        lml, grad, hess = out
        if not (math.isfinite(lml) and np.all(np.isfinite(grad)) and (hess is None or np.all(np.isfinite(hess)))):
            return -math.inf, np.zeros(3), (np.zeros((3, 3)) if hessian else None)
        return lml + lp, grad + lp_grad, (hess + lp_hess if hessian else None)

    def _likelihood(self, theta: np.ndarray, hessian: bool) -> tuple[float, np.ndarray, np.ndarray | None] | None:
        n, y, r = self.n, self.y, self.r
        sf2, ell, sn2 = np.exp(theta)
        dv = sn2 * r + self.jitter  # the diagonal Dv = σn² R + ε I
        c = SQRT3 / ell
        e = np.multiply(self._r, -c)
        np.exp(e, out=e)
        e *= sf2  # σf² e^{−s}
        s = np.multiply(self._r, c)
        k = s + 1.0
        k *= e
        k.flat[:: n + 1] += dv
        # K is symmetric, so its C-ordered buffer is also K in Fortran order: factor the
        # "upper" triangle, i.e. K = Uᵀ U with U = Lᵀ, without a copy.
        chol, info = lapack.dpotrf(k.T, lower=0, overwrite_a=1, clean=1)
        if info != 0:
            return None
        alpha, info = lapack.dpotrs(chol, y, lower=0)
        if info != 0:
            return None
        half_logdet = float(np.sum(np.log(np.diagonal(chol))))
        k_inv, info = lapack.dpotri(chol, lower=0, overwrite_c=1)  # upper triangle of K⁻¹
        if info != 0:
            return None
        k_inv_lower = k_inv.T  # C-ordered view: the lower triangle of K⁻¹, zeros above
        d = s * s
        d *= e  # D = ∂K/∂log ℓ = σf² s² e^{−s}, zero on the diagonal
        ya = float(y @ alpha)
        a2 = alpha * alpha
        aa_d, aa_r = float(dv @ a2), float(r @ a2)  # αᵀ Dv α, αᵀ R α
        k_inv_diag = np.diagonal(k_inv).copy()
        tr_d, tr_r = float(dv @ k_inv_diag), float(r @ k_inv_diag)  # tr(K⁻¹ Dv), tr(K⁻¹ R)
        d_alpha = d @ alpha
        # Σ_ij K⁻¹_ij D_ij from one triangle: D is symmetric with a zero diagonal.
        tr_inv_d = 2.0 * float(np.vdot(k_inv_lower, d))
        lml = -0.5 * ya - half_logdet - 0.5 * n * LOG_2PI
        grad = 0.5 * np.array(
            [
                (ya - aa_d) - (n - tr_d),
                float(alpha @ d_alpha) - tr_inv_d,
                sn2 * (aa_r - tr_r),
            ]
        )
        if not hessian:
            return lml, grad, None
        ki = k_inv_lower + np.tril(k_inv_lower, -1).T  # the full symmetric K⁻¹
        if n >= _HESSIAN_F32_ABOVE:  # the Hessian only steers Newton's steps: float32 GEMM
            p_b = (ki.astype(np.float32) @ d.astype(np.float32)).astype(np.float64)  # K⁻¹ K_b
        else:
            p_b = ki @ d
        sq = ki * ki  # (K⁻¹)∘(K⁻¹): tr(K⁻¹ P K⁻¹ Q) = pᵀ sq q for diagonal P, Q
        sq_dv, sq_r = sq @ dv, sq @ r
        q_b = np.einsum("ij,ij->i", p_b, ki)  # diag(K⁻¹ D K⁻¹)
        tr_pb_pb = float(np.einsum("ij,ji->", p_b, p_b))
        d2 = d * (s - 2.0)  # ∂²K/∂(log ℓ)²
        # traces tr(K⁻¹K_j K⁻¹K_k), with K⁻¹K_a = I − K⁻¹Dv and K⁻¹K_c = σn² K⁻¹R
        t = np.zeros((3, 3))
        t[0, 0] = n - 2.0 * tr_d + float(dv @ sq_dv)
        t[0, 1] = tr_inv_d - float(dv @ q_b)
        t[0, 2] = sn2 * (tr_r - float(r @ sq_dv))
        t[1, 1] = tr_pb_pb
        t[1, 2] = sn2 * float(r @ q_b)
        t[2, 2] = sn2 * sn2 * float(r @ sq_r)
        # αᵀ K_j K⁻¹ K_k α = u_jᵀ K⁻¹ u_k with u_a = y − Dv α, u_b = D α, u_c = σn² R α
        u = np.stack([y - dv * alpha, d_alpha, sn2 * r * alpha], axis=1)  # (n, 3)
        quad = u.T @ (ki @ u)
        # ½ αᵀK_jkα − ½ tr(K⁻¹K_jk), non-zero for (a,a), (a,b), (b,b), (c,c)
        second = np.zeros((3, 3))
        second[0, 0] = 0.5 * (ya - aa_d) - 0.5 * (n - tr_d)
        second[0, 1] = 0.5 * float(alpha @ d_alpha) - 0.5 * tr_inv_d
        second[1, 1] = 0.5 * float(alpha @ (d2 @ alpha)) - 0.5 * float(np.vdot(ki, d2))
        second[2, 2] = 0.5 * sn2 * aa_r - 0.5 * sn2 * tr_r
        upper = -quad + 0.5 * t + second
        hess = np.triu(upper) + np.triu(upper, 1).T
        return lml, grad, hess
