"""One GP map interface whatever N is: the exact ``GPMap`` up to a size, ``SparseGPMap`` above.

``make_gp`` builds a ``ScalableGP``; the pipeline uses it like a ``GPMap`` (``add``, ``refit``,
``grid_mean``, ``grid_var``, ``predict``, ``covariance``, ``n``, ``X_unit``, ``y``, ``hyper``).
The representation is chosen whenever the map is rebuilt from scratch, i.e. at ``refit``: exact
for ``n <= sparse_above``, sparse (inducing points from ``lattice_inducing`` for the new
lengthscale) above, or sparse by cost: once the exact update the caller measured (``update_s``)
takes longer than ``update_budget_s``, whatever ``n``, or past ``max_exact_n`` (the most
observations whose exact map and its next refit fit a memory budget, ``lookahead_n`` being what a
refit interval adds). ``add`` never changes it, except that an exact map past ``2 · sparse_above``
points, past ``max_exact_n``, or twice the budget, switches at once, so cost and memory stay
bounded if refits stop. A map that went sparse says when and why (``ScalableGP.sparse_note``).

Refits off the loop (``rebase``): take ``snapshot = gp`` and fit hyperparameters on
``snapshot.X_unit, snapshot.y`` in a worker, then ``refitted = snapshot.refit(hyper)`` there too;
meanwhile the loop keeps adding to its own map. When the worker is done,
``rebase(refitted, current)`` adds to ``refitted`` the observations ``current`` gained since the
snapshot. Maps are immutable and their buffers append-only, so this is safe across threads.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from agent.mapping.gp import DEFAULT_JITTER, GRID_DTYPES, GPInputError, GPMap, Hyperparameters
from agent.mapping.sparse import SparseGPMap, lattice_inducing

__all__ = ["GPPosterior", "ScalableGP", "SparseNote", "SparsePolicy", "make_gp", "rebase"]


class GPPosterior(Protocol):
    """What the pipeline and the planner read from a GP map (``GPMap``, ``SparseGPMap``, ...)."""

    @property
    def n(self) -> int: ...
    @property
    def X_unit(self) -> np.ndarray: ...
    @property
    def y(self) -> np.ndarray: ...
    @property
    def noise_scale(self) -> np.ndarray: ...
    @property
    def hyper(self) -> Hyperparameters: ...
    @property
    def grid_mean(self) -> np.ndarray: ...
    @property
    def grid_var(self) -> np.ndarray: ...
    def predict(self, Q_unit: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...
    def covariance(self, Q_unit: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class SparsePolicy:
    """When and how to go sparse: past ``sparse_above`` observations (None: never by N), or once
    an exact update takes longer than ``update_budget_s`` (the caller measures it and passes it
    to ``add`` and ``refit`` as ``update_s``; None: never by cost).

    ``grid_shape (ny, nx)`` is the shape of the evaluation grid (row-major ``[iy, ix]``), needed
    to place inducing points on its lattice; ``region (ny, nx)`` bool optionally restricts them
    (e.g. to the field mask, dilated by a few lengthscales). ``grid_dtype`` is the storage type of
    the large ``N × M`` (exact) or ``m × M`` (sparse) matrix. ``max_exact_n`` (None: no bound)
    keeps a map of more than ``max_exact_n − lookahead_n`` observations sparse at a refit, and
    switches an exact map past ``max_exact_n`` at once (a memory budget: ``agent.compute.map_memory``).
    """

    sparse_above: int | None = None
    grid_shape: tuple[int, int] | None = None
    spacing_per_lengthscale: float = 0.5
    max_inducing: int = 2048
    region: np.ndarray | None = None
    grid_dtype: type = np.float32
    update_budget_s: float | None = None
    max_exact_n: int | None = None
    lookahead_n: int = 0

    def __post_init__(self) -> None:
        if self.max_exact_n is not None:
            if self.max_exact_n < 0 or self.lookahead_n < 0:
                raise ValueError(
                    f"expected max_exact_n and lookahead_n >= 0, got {self.max_exact_n!r}, {self.lookahead_n!r}"
                )
            if self.grid_shape is None:
                raise ValueError("expected grid_shape (ny, nx) with max_exact_n, got None")
        if self.update_budget_s is not None and not self.update_budget_s > 0:
            raise ValueError(f"expected update_budget_s > 0 or None, got {self.update_budget_s!r}")
        if self.sparse_above is not None:
            if int(self.sparse_above) != self.sparse_above or self.sparse_above < 1:
                raise ValueError(f"expected sparse_above an integer >= 1 or None, got {self.sparse_above!r}")
            if self.grid_shape is None:
                raise ValueError("expected grid_shape (ny, nx) with sparse_above, got None")
        if self.update_budget_s is not None and self.grid_shape is None:
            raise ValueError("expected grid_shape (ny, nx) with update_budget_s, got None")
        if self.grid_dtype not in GRID_DTYPES:
            raise ValueError(f"expected grid_dtype np.float64 or np.float32, got {self.grid_dtype!r}")
        if self.spacing_per_lengthscale <= 0 or self.max_inducing < 1:
            raise ValueError(
                f"expected spacing_per_lengthscale > 0 and max_inducing >= 1, got "
                f"{self.spacing_per_lengthscale!r}, {self.max_inducing!r}"
            )

    def wants_sparse(self, n: int, update_s: float | None = None) -> bool:
        """Whether a map of ``n`` observations whose exact update takes ``update_s`` is to be sparse."""
        return self.sparse_reason(n, update_s) is not None

    def sparse_reason(self, n: int, update_s: float | None = None) -> str | None:
        """Why a map of ``n`` observations (exact updates of ``update_s``) is to be sparse at a
        refit: ``size`` (past ``sparse_above``), ``memory`` (its exact map and the next refit's
        would pass ``max_exact_n``), ``update time`` (over the budget); None: it may be exact."""
        if self.sparse_above is not None and n > self.sparse_above:
            return "size"
        if self.over_memory(n + self.lookahead_n):
            return "memory"
        if self.over_budget(update_s):
            return "update time"
        return None

    def over_memory(self, n: int) -> bool:
        """Whether an exact map of ``n`` observations is past ``max_exact_n``."""
        return self.max_exact_n is not None and n > self.max_exact_n

    def over_budget(self, update_s: float | None, factor: float = 1.0) -> bool:
        """Whether an exact update of ``update_s`` seconds is over ``factor`` times the budget."""
        budget = self.update_budget_s
        return budget is not None and update_s is not None and update_s > factor * budget


@dataclass(frozen=True)
class SparseNote:
    """When and why a map went sparse: at ``n`` observations, for ``reason`` (``size``,
    ``memory``, ``update time``, or the caller's, e.g. ``cost``)."""

    reason: str
    n: int


class ScalableGP:
    """An immutable GP map that is exact or sparse by its size; see the module docstring."""

    __slots__ = ("_impl", "_note", "_policy")

    def __init__(self, impl: GPMap | SparseGPMap, policy: SparsePolicy, note: SparseNote | None = None) -> None:
        self._impl, self._policy = impl, policy
        self._note = note if isinstance(impl, SparseGPMap) else None

    def _went(self, impl: GPMap | SparseGPMap, reason: str | None, n: int) -> SparseNote | None:
        """The note of a map ``impl`` made from this one: this one's while it stays sparse, a
        new one (``reason`` at ``n``) where it goes sparse."""
        if not isinstance(impl, SparseGPMap):
            return None
        if self._note is not None and self.is_sparse:
            return self._note
        return SparseNote(reason or "asked", n)

    def _inducing(self, hyper: Hyperparameters) -> np.ndarray:
        """The inducing points for ``hyper``'s lengthscale on the grid's lattice."""
        p = self._policy
        assert p.grid_shape is not None  # checked by SparsePolicy
        return lattice_inducing(
            self._impl.grid_unit,
            p.grid_shape,
            hyper.lengthscale,
            spacing_per_lengthscale=p.spacing_per_lengthscale,
            max_points=p.max_inducing,
            region=p.region,
        )

    def _sparse_from(self, impl: GPMap | SparseGPMap, hyper: Hyperparameters) -> SparseGPMap:
        z = self._inducing(hyper)
        if isinstance(impl, SparseGPMap):
            return impl.refit(hyper, inducing_unit=z)
        return SparseGPMap.fit(
            impl.grid_unit,
            hyper,
            z,
            impl.X_unit,
            impl.y,
            jitter=impl.jitter,
            grid_dtype=self._policy.grid_dtype,
            noise_scale=impl.noise_scale,
        )

    # -- updates ------------------------------------------------------------------------------
    def add(
        self,
        X_unit: np.ndarray,
        y: np.ndarray,
        noise_scale: np.ndarray | None = None,
        *,
        update_s: float | None = None,
    ) -> ScalableGP:
        """The map after more observations (see ``GPMap.add``); an exact map past twice
        ``sparse_above``, or whose updates take ``update_s`` over twice the budget, goes sparse."""
        impl = self._impl.add(X_unit, y, noise_scale)
        p = self._policy
        reason = None
        if isinstance(impl, GPMap):
            if p.sparse_above is not None and impl.n > 2 * p.sparse_above:
                reason = "size"
            elif p.over_memory(impl.n):
                reason = "memory"
            elif p.over_budget(update_s, 2.0):
                reason = "update time"
            if reason is not None:
                impl = self._sparse_from(impl, impl.hyper)
        return ScalableGP(impl, p, self._went(impl, reason, impl.n))

    def inducing_count(self, hyper: Hyperparameters) -> int:
        """How many inducing points a sparse map under ``hyper`` would have (its lattice for
        ``hyper``'s lengthscale); 0 without ``grid_shape`` (no sparse map can be built)."""
        if self._policy.grid_shape is None:
            return 0
        return int(self._inducing(hyper).shape[0])

    def refit(
        self, hyper: Hyperparameters, *, update_s: float | None = None, sparse: bool = False, why: str = "cost"
    ) -> ScalableGP:
        """The map of the same observations under ``hyper``, exact or sparse by ``n`` and by
        ``update_s``, the measured seconds of an exact update (``SparsePolicy.wants_sparse``),
        or sparse because the caller asks (``sparse``, for the reason ``why``, e.g. the cheaper
        of the two by their cost model). A sparse map chosen by cost stays sparse."""
        impl, p = self._impl, self._policy
        by_cost = isinstance(impl, SparseGPMap) and p.update_budget_s is not None
        if sparse and p.grid_shape is None:
            raise ValueError("expected grid_shape (ny, nx) in the policy to refit sparse, got None")
        reason = p.sparse_reason(impl.n, update_s) or (why if sparse else None)
        if reason is not None or by_cost:
            refitted = self._sparse_from(impl, hyper)
            return ScalableGP(refitted, p, self._went(refitted, reason, impl.n))
        if isinstance(impl, GPMap):
            return ScalableGP(impl.refit(hyper), p)
        exact = GPMap.create(impl.grid_unit, hyper, jitter=impl.jitter, grid_dtype=p.grid_dtype)
        return ScalableGP(exact.add(impl.X_unit, impl.y, impl.noise_scale) if impl.n else exact, p)

    def fitted(
        self,
        X_unit: np.ndarray,
        y: np.ndarray,
        noise_scale: np.ndarray | None,
        hyper: Hyperparameters,
        *,
        sparse: bool = False,
        why: str = "cost",
    ) -> ScalableGP:
        """The map of ``X_unit (n, 2)``, ``y (n,)`` alone (in place of this one's observations)
        under ``hyper``, in the form ``refit`` gives a map of ``n`` observations by ``n``:
        exact up to ``sparse_above`` and ``max_exact_n`` (unless ``sparse``, for ``why``, as
        ``refit``'s); sparse above, factorised once from the observations (O(n·m² + m·M))
        without building the exact map of them first."""
        impl, p = self._impl, self._policy
        n = np.shape(y)[0]
        if sparse and p.grid_shape is None:
            raise ValueError("expected grid_shape (ny, nx) in the policy to fit sparse, got None")
        reason = p.sparse_reason(n) or (why if sparse else None)
        if reason is not None:
            sparse_map = SparseGPMap.fit(
                impl.grid_unit,
                hyper,
                self._inducing(hyper),
                X_unit,
                y,
                jitter=impl.jitter,
                grid_dtype=p.grid_dtype,
                noise_scale=noise_scale,
            )
            return ScalableGP(sparse_map, p, SparseNote(reason, n))
        exact = GPMap.create(impl.grid_unit, hyper, jitter=impl.jitter, grid_dtype=p.grid_dtype)
        return ScalableGP(exact.add(X_unit, y, noise_scale) if n else exact, p)

    # -- state and queries (delegated) --------------------------------------------------------
    @property
    def impl(self) -> GPMap | SparseGPMap:
        """The map underneath."""
        return self._impl

    @property
    def is_sparse(self) -> bool:
        return isinstance(self._impl, SparseGPMap)

    @property
    def policy(self) -> SparsePolicy:
        return self._policy

    def noted(self, note: SparseNote) -> ScalableGP:
        """This map, saying it went sparse as ``note`` says (a map loaded from a journal keeps
        the note of the flight where it went sparse); the same map while it is exact."""
        return ScalableGP(self._impl, self._policy, note) if self.is_sparse else self

    @property
    def sparse_note(self) -> SparseNote | None:
        """When and why the map went sparse (None while it is exact)."""
        return self._note

    def form(self) -> dict[str, Any]:
        """The map's form for a summary: exact, or sparse with its inducing points, their
        spacing in lengthscales (and the policy's, coarser where ``max_inducing`` capped the
        lattice), and when and why it went sparse."""
        impl = self._impl
        if not isinstance(impl, SparseGPMap):
            return {"form": "exact", "observations": impl.n}
        z = impl.inducing_unit
        steps = [np.diff(np.unique(z[:, k])) for k in (0, 1)]
        spacing = min((float(d.min()) for d in steps if d.size), default=None)  # None: one point
        note = self._note
        return {
            "form": "sparse",
            "observations": impl.n,
            "inducing_points": int(z.shape[0]),
            "spacing_per_lengthscale": None if spacing is None else spacing / impl.hyper.lengthscale,
            "asked_spacing_per_lengthscale": self._policy.spacing_per_lengthscale,
            "max_inducing": self._policy.max_inducing,
            "sparse_reason": None if note is None else note.reason,
            "sparse_at_observations": None if note is None else note.n,
        }

    @property
    def n(self) -> int:
        return self._impl.n

    @property
    def X_unit(self) -> np.ndarray:
        return self._impl.X_unit

    @property
    def y(self) -> np.ndarray:
        return self._impl.y

    @property
    def noise_scale(self) -> np.ndarray:
        """Each observation's noise scale (its noise variance is ``σn² · r``)."""
        return self._impl.noise_scale

    @property
    def hyper(self) -> Hyperparameters:
        return self._impl.hyper

    @property
    def jitter(self) -> float:
        return self._impl.jitter

    @property
    def grid_unit(self) -> np.ndarray:
        return self._impl.grid_unit

    @property
    def grid_mean(self) -> np.ndarray:
        return self._impl.grid_mean

    @property
    def grid_var(self) -> np.ndarray:
        return self._impl.grid_var

    def predict(self, Q_unit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self._impl.predict(Q_unit)

    def covariance(self, Q_unit: np.ndarray) -> np.ndarray:
        return self._impl.covariance(Q_unit)

    def __repr__(self) -> str:
        return f"ScalableGP({self._impl!r})"


def make_gp(
    grid_unit: np.ndarray,
    hyper: Hyperparameters,
    *,
    jitter: float = DEFAULT_JITTER,
    sparse_above: int | None = None,
    grid_shape: tuple[int, int] | None = None,
    grid_dtype: type = np.float32,
    inducing_region: np.ndarray | None = None,
    spacing_per_lengthscale: float = 0.5,
    max_inducing: int = 2048,
    update_budget_s: float | None = None,
    max_exact_n: int | None = None,
    lookahead_n: int = 0,
) -> ScalableGP:
    """The prior map on ``grid_unit (M, 2)``, exact up to ``sparse_above`` observations or
    until an exact update takes longer than ``update_budget_s`` (``SparsePolicy``).

    ``grid_shape (ny, nx)`` is required with ``sparse_above``. ``grid_dtype=np.float32`` halves
    the memory a step reads (errors ~1e-6 in the maps); pass ``np.float64`` for reference runs.
    """
    policy = SparsePolicy(
        sparse_above=sparse_above,
        grid_shape=grid_shape,
        spacing_per_lengthscale=spacing_per_lengthscale,
        max_inducing=max_inducing,
        region=inducing_region,
        grid_dtype=grid_dtype,
        update_budget_s=update_budget_s,
        max_exact_n=max_exact_n,
        lookahead_n=lookahead_n,
    )
    if grid_shape is not None and int(np.prod(grid_shape)) != np.shape(grid_unit)[0]:
        raise GPInputError(f"expected grid_shape to hold {np.shape(grid_unit)[0]} points, got {grid_shape}")
    return ScalableGP(GPMap.create(grid_unit, hyper, jitter=jitter, grid_dtype=grid_dtype), policy)


def rebase(refitted: ScalableGP, current: ScalableGP) -> ScalableGP:
    """``refitted`` (a refit of an earlier state of ``current``) plus what ``current`` added since.

    Raises ``GPInputError`` if ``refitted``'s observations are not the first ones of ``current``.
    """
    n = refitted.n
    if current.n < n or not (
        np.array_equal(current.X_unit[:n], refitted.X_unit) and np.array_equal(current.y[:n], refitted.y)
    ):
        raise GPInputError(
            f"expected the refitted map's {n} observations to be the first ones of the current map's {current.n}"
        )
    if current.n == n:
        return refitted
    return refitted.add(current.X_unit[n:], current.y[n:], current.noise_scale[n:])
