"""The sparse (VFE) GP map against a plain numpy reference and the exact GP; the exact/sparse switch."""

from __future__ import annotations

import numpy as np
import pytest

from agent.mapping import threads
from agent.mapping.gp import GPInputError, GPMap, Hyperparameters
from agent.mapping.kernel import matern32_np
from agent.mapping.scalable import ScalableGP, make_gp, rebase
from agent.mapping.sparse import SparseGPMap, lattice_inducing

JITTER = 1e-6


def grid_points(cells: int) -> np.ndarray:
    side = (np.arange(cells) + 0.5) / cells
    gx, gy = np.meshgrid(side, side)
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


def vfe_ref(x, y, z, q, h: Hyperparameters):
    """Titsias' VFE predictive written out: Σ = (Kuu + σ⁻² Kuf Kfu)⁻¹, mean and covariance at q."""
    s2 = h.noise_var + JITTER
    k = lambda a, b: matern32_np(a, b, h.signal_var, h.lengthscale)  # noqa: E731
    kuu = k(z, z) + 1e-6 * h.signal_var * np.eye(len(z))
    kuf, kqu = k(z, x), k(q, z)
    sigma = np.linalg.inv(kuu + kuf @ kuf.T / s2)
    mean = kqu @ sigma @ kuf @ y / s2
    cov = k(q, q) - kqu @ np.linalg.solve(kuu, kqu.T) + kqu @ sigma @ kqu.T
    return mean, cov


def sample_gp(h: Hyperparameters, n: int, seed: int):
    rng = np.random.default_rng(seed)
    x = rng.random((n, 2))
    k = matern32_np(x, x, h.signal_var, h.lengthscale) + h.noise_var * np.eye(n)
    return x, np.linalg.cholesky(k) @ rng.standard_normal(n)


HYPER = Hyperparameters(signal_var=0.3, lengthscale=0.15, noise_var=0.02)


@pytest.fixture(scope="module")
def small():
    grid = grid_points(12)
    z = lattice_inducing(grid, (12, 12), HYPER.lengthscale)
    x, y = sample_gp(HYPER, 60, seed=1)
    return grid, z, x, y


# -- inducing points --------------------------------------------------------------------------
def test_lattice_spacing_cap_and_region():
    grid = grid_points(64)  # cell 1/64
    z = lattice_inducing(grid, (64, 64), 0.08)  # 0.5·ℓ = 0.04 → stride 2 → 32 × 32
    assert z.shape == (1024, 2)
    spacing = np.diff(np.unique(z[:, 0]))
    np.testing.assert_allclose(spacing, 2 / 64)
    assert spacing[0] <= 0.5 * 0.08
    assert np.all(np.isin(z.round(12), grid.round(12)).all(axis=1))  # on grid centres
    capped = lattice_inducing(grid, (64, 64), 0.08, max_points=300)  # stride 4 → 256
    assert capped.shape[0] <= 300 and capped.shape[0] == 256
    region = np.zeros((64, 64), bool)
    region[:, :32] = True  # west half
    west = lattice_inducing(grid, (64, 64), 0.08, region=region)
    assert west.shape[0] == 512 and np.all(west[:, 0] < 0.5)
    with pytest.raises(GPInputError, match="grid_shape"):
        lattice_inducing(grid, (32, 64), 0.08)
    with pytest.raises(GPInputError, match="region of shape"):
        lattice_inducing(grid, (64, 64), 0.08, region=np.ones((8, 8), bool))


# -- the posterior ----------------------------------------------------------------------------
def test_incremental_sparse_posterior_matches_vfe_reference(small):
    grid, z, x, y = small
    sp = SparseGPMap.create(grid, HYPER, z, grid_dtype=np.float64)
    assert sp.n == 0
    np.testing.assert_allclose(sp.grid_mean, 0.0, atol=1e-12)
    np.testing.assert_allclose(sp.grid_var, HYPER.signal_var, rtol=1e-9)
    m = z.shape[0]
    # blocks of 1, 3 and 7 points; past m/16 rank-k rows the factor is folded into S_r
    cuts = [0, 1, 4, 11, 18, 25, 33, 40, 47, 54, 60]
    assert cuts[-1] > m // 16
    for lo, hi in zip(cuts, cuts[1:]):
        sp = sp.add(x[lo:hi], y[lo:hi])
        mean, cov = vfe_ref(x[:hi], y[:hi], z, grid, HYPER)
        np.testing.assert_allclose(sp.grid_mean, mean, atol=1e-9)
        np.testing.assert_allclose(sp.grid_var, np.diag(cov), atol=1e-9)
    q = np.random.default_rng(2).random((9, 2))
    mean, cov = vfe_ref(x, y, z, q, HYPER)
    pm, pv = sp.predict(q)
    np.testing.assert_allclose(pm, mean, atol=1e-9)
    np.testing.assert_allclose(pv, np.diag(cov), atol=1e-9)
    np.testing.assert_allclose(sp.covariance(q), cov, atol=1e-9)
    # a refit from scratch gives the same map; the state is immutable
    new = Hyperparameters(0.5, 0.1, 0.05)
    refit = sp.refit(new)
    mean_new, cov_new = vfe_ref(x, y, z, grid, new)
    np.testing.assert_allclose(refit.grid_mean, mean_new, atol=1e-9)
    np.testing.assert_allclose(refit.grid_var, np.diag(cov_new), atol=1e-9)
    np.testing.assert_allclose(sp.grid_mean, vfe_ref(x, y, z, grid, HYPER)[0], atol=1e-9)
    np.testing.assert_array_equal(refit.X_unit, x)
    with pytest.raises(ValueError):
        refit.grid_mean[0] = 1.0


def test_sparse_per_observation_noise_matches_vfe_reference(small):
    """Noise scales r: the VFE posterior with σ_i² = σn² r_i + ε, incrementally (with a fold
    past m/16 rows) and after a refit; the exact/sparse switch carries the scales along."""
    grid, z, x, y = small
    r = np.where(np.arange(60) % 2 == 0, 4.0, 1.0)

    def ref(xs, ys, rs, h=HYPER):
        s2 = h.noise_var * rs + JITTER
        k = lambda a, b: matern32_np(a, b, h.signal_var, h.lengthscale)  # noqa: E731
        kuu = k(z, z) + 1e-6 * h.signal_var * np.eye(len(z))
        kuf, kqu = k(z, xs), k(grid, z)
        sigma = np.linalg.inv(kuu + (kuf / s2) @ kuf.T)
        mean = kqu @ sigma @ kuf @ (ys / s2)
        cov = k(grid, grid) - kqu @ np.linalg.solve(kuu, kqu.T) + kqu @ sigma @ kqu.T
        return mean, np.diag(cov)

    sp = SparseGPMap.create(grid, HYPER, z, grid_dtype=np.float64)
    for lo, hi in [(0, 1), (1, 30), (30, 60)]:
        sp = sp.add(x[lo:hi], y[lo:hi], r[lo:hi])
        mean, var = ref(x[:hi], y[:hi], r[:hi])
        np.testing.assert_allclose(sp.grid_mean, mean, atol=1e-9)
        np.testing.assert_allclose(sp.grid_var, var, atol=1e-9)
    new = Hyperparameters(0.5, 0.1, 0.05)
    np.testing.assert_allclose(sp.refit(new).grid_mean, ref(x, y, r, new)[0], atol=1e-9)
    np.testing.assert_array_equal(sp.refit(new).noise_scale, r)
    gp = make_gp(grid, HYPER, sparse_above=20, grid_shape=(12, 12), grid_dtype=np.float64)
    gp = gp.add(x[:45], y[:45], r[:45])
    assert gp.is_sparse
    np.testing.assert_array_equal(gp.noise_scale, r[:45])
    np.testing.assert_allclose(gp.grid_mean, ref(x[:45], y[:45], r[:45])[0], atol=1e-6)


def test_branching_and_float32_storage(small):
    grid, z, x, y = small
    base = SparseGPMap.create(grid, HYPER, z, grid_dtype=np.float64).add(x[:20], y[:20])
    a = base.add(x[20:30], y[20:30])
    b = base.add(x[30:35], y[30:35])  # branches off base after a claimed its rows
    np.testing.assert_allclose(
        b.grid_mean,
        vfe_ref(np.vstack([x[:20], x[30:35]]), np.concatenate([y[:20], y[30:35]]), z, grid, HYPER)[0],
        atol=1e-9,
    )
    np.testing.assert_allclose(a.grid_mean, vfe_ref(x[:30], y[:30], z, grid, HYPER)[0], atol=1e-9)
    assert base.n == 20 and a.n == 30 and b.n == 25
    f32 = SparseGPMap.create(grid, HYPER, z, grid_dtype=np.float32)
    for i in range(0, 60, 6):
        f32 = f32.add(x[i : i + 6], y[i : i + 6])
    ref_mean, ref_cov = vfe_ref(x, y, z, grid, HYPER)
    assert f32.grid_dtype is np.float32
    np.testing.assert_allclose(f32.grid_mean, ref_mean, atol=1e-5)
    np.testing.assert_allclose(f32.grid_var, np.diag(ref_cov), atol=1e-5)


def test_many_points_at_once_and_after_fit_within_the_rows_kept():
    """A chain keeps room for the ``H`` rows of m/16 points and a margin (they are folded into
    ``S_r`` past m/16): a first add of more points than that, and adds after it, still give the
    VFE posterior."""
    h = Hyperparameters(signal_var=0.3, lengthscale=0.1, noise_var=0.02)
    grid = grid_points(24)
    z = lattice_inducing(grid, (24, 24), h.lengthscale)
    x, y = sample_gp(h, 260, seed=4)
    empty = SparseGPMap.create(grid, h, z, grid_dtype=np.float64)
    rows_kept = empty._rows.h.shape[0]
    assert rows_kept < 200
    big = empty.add(x[:200], y[:200])  # more rows than kept: a chain of its own
    np.testing.assert_allclose(big.grid_mean, vfe_ref(x[:200], y[:200], z, grid, h)[0], atol=1e-9)
    gp = big
    for i in range(200, 260, 4):
        gp = gp.add(x[i : i + 4], y[i : i + 4])
    mean, cov = vfe_ref(x, y, z, grid, h)
    np.testing.assert_allclose(gp.grid_mean, mean, atol=1e-9)
    np.testing.assert_allclose(gp.grid_var, np.diag(cov), atol=1e-9)
    assert empty.add(x[:3], y[:3])._rows is empty._rows  # a few points: the same rows


def test_sparse_map_matches_the_exact_gp_at_moderate_n():
    """N = 400 from a known GP, 48 × 48 grid, inducing spacing ½ℓ (576 points).

    Tolerances (fractions of the prior σf and σf²): mean RMS 0.07, max 0.35; variance RMS 0.03,
    max 0.15. Measured: 0.047-0.053 / 0.24-0.30 and 0.020-0.022 / 0.11-0.12 over three seeds.
    """
    h = Hyperparameters(signal_var=0.3, lengthscale=0.08, noise_var=0.02)
    grid = grid_points(48)
    x, y = sample_gp(h, 400, seed=0)
    z = lattice_inducing(grid, (48, 48), h.lengthscale)
    assert z.shape[0] == 576
    sparse = SparseGPMap.fit(grid, h, z, x, y)
    exact = GPMap.create(grid, h).add(x, y)
    sd = np.sqrt(h.signal_var)
    dm, dv = sparse.grid_mean - exact.grid_mean, sparse.grid_var - exact.grid_var
    assert np.sqrt(np.mean(dm**2)) < 0.07 * sd and np.max(np.abs(dm)) < 0.35 * sd
    assert np.sqrt(np.mean(dv**2)) < 0.03 * h.signal_var
    assert np.max(np.abs(dv)) < 0.15 * h.signal_var


# -- the switch -------------------------------------------------------------------------------
def test_scalable_gp_switches_at_refit_and_rebases(small):
    grid, _, x, y = small
    gp = make_gp(grid, HYPER, sparse_above=30, grid_shape=(12, 12), grid_dtype=np.float64)
    assert isinstance(gp, ScalableGP) and not gp.is_sparse
    gp = gp.add(x[:40], y[:40])
    assert not gp.is_sparse and gp.n == 40  # add keeps the representation...
    snapshot = gp
    gp = gp.add(x[40:50], y[40:50])
    refitted = snapshot.refit(HYPER)  # ...refit chooses by n
    assert refitted.is_sparse and refitted.n == 40
    z = refitted.impl.inducing_unit
    np.testing.assert_allclose(refitted.grid_mean, vfe_ref(x[:40], y[:40], z, grid, HYPER)[0], atol=1e-9)
    rebased = rebase(refitted, gp)
    assert rebased.is_sparse and rebased.n == 50
    np.testing.assert_allclose(rebased.grid_mean, vfe_ref(x[:50], y[:50], z, grid, HYPER)[0], atol=1e-9)
    np.testing.assert_array_equal(rebased.X_unit, x[:50])
    with pytest.raises(GPInputError, match="first ones"):
        rebase(gp.add(x[:1], y[:1]).refit(HYPER), snapshot)
    # past 2·sparse_above an exact map goes sparse at once; a refit below the limit goes exact
    big = make_gp(grid, HYPER, sparse_above=10, grid_shape=(12, 12)).add(x[:25], y[:25])
    assert big.is_sparse
    small_gp = make_gp(grid, HYPER, sparse_above=100, grid_shape=(12, 12)).add(x, y)
    assert not small_gp.is_sparse and not small_gp.refit(HYPER).is_sparse
    exact_again = ScalableGP(refitted.impl, make_gp(grid, HYPER).policy).refit(HYPER)
    assert not exact_again.is_sparse
    np.testing.assert_allclose(
        exact_again.grid_mean, GPMap.create(grid, HYPER).add(x[:40], y[:40]).grid_mean, atol=1e-5
    )
    with pytest.raises(ValueError, match="grid_shape"):
        make_gp(grid, HYPER, sparse_above=10)
    with pytest.raises(GPInputError, match="grid_shape"):
        make_gp(grid, HYPER, sparse_above=10, grid_shape=(10, 10))
    # asked for (the caller's cost model), a refit or a fit below sparse_above is sparse too
    asked = small_gp.refit(HYPER, sparse=True)
    assert asked.is_sparse and asked.n == small_gp.n
    assert asked.impl.inducing_unit.shape[0] == small_gp.inducing_count(HYPER) > 0
    assert small_gp.fitted(x, y, None, HYPER, sparse=True).is_sparse
    no_lattice = make_gp(grid, HYPER).add(x, y)
    assert no_lattice.inducing_count(HYPER) == 0
    with pytest.raises(ValueError, match="grid_shape"):
        no_lattice.refit(HYPER, sparse=True)


def test_scalable_gp_goes_sparse_by_the_measured_cost_of_its_updates(small):
    grid, _, x, y = small
    gp = make_gp(grid, HYPER, sparse_above=None, grid_shape=(12, 12), update_budget_s=0.01).add(x[:30], y[:30])
    assert not gp.refit(HYPER, update_s=0.009).is_sparse  # within the budget: exact, whatever n
    assert not gp.refit(HYPER).is_sparse  # nothing measured
    by_cost = gp.refit(HYPER, update_s=0.011)
    assert by_cost.is_sparse and by_cost.n == 30
    assert by_cost.refit(HYPER, update_s=0.0001).is_sparse  # its own updates are cheap: it stays sparse
    assert not gp.add(x[30:31], y[30:31], update_s=0.019).is_sparse  # add: only past twice the budget
    assert gp.add(x[30:31], y[30:31], update_s=0.021).is_sparse
    with pytest.raises(ValueError, match="update_budget_s > 0"):
        make_gp(grid, HYPER, grid_shape=(12, 12), update_budget_s=0.0)


def test_scalable_gp_keeps_within_max_exact_n_and_says_why(small):
    """``max_exact_n`` (a memory budget's): a refit whose next refit (``lookahead_n`` on) would
    pass it goes sparse, an ``add`` past it goes sparse at once, a load (``fitted``) alike; each
    says it went sparse for memory, at how many observations, and stays so."""
    grid, _, x, y = small
    gp = make_gp(grid, HYPER, sparse_above=None, grid_shape=(12, 12), max_exact_n=40, lookahead_n=10)
    assert not gp.add(x[:30], y[:30]).refit(HYPER).is_sparse  # 30 + 10 fit
    refitted = gp.add(x[:31], y[:31]).refit(HYPER)
    assert refitted.is_sparse and refitted.sparse_note is not None
    assert (refitted.sparse_note.reason, refitted.sparse_note.n) == ("memory", 31)
    assert refitted.add(x[31:], y[31:]).sparse_note == refitted.sparse_note  # carried on
    assert not gp.add(x[:40], y[:40]).is_sparse and gp.add(x[:41], y[:41]).sparse_note.reason == "memory"
    loaded = gp.fitted(x[:35], y[:35], None, HYPER)
    assert loaded.is_sparse and loaded.sparse_note is not None and loaded.sparse_note.n == 35
    form = loaded.form()
    assert form["form"] == "sparse" and form["sparse_reason"] == "memory" and form["inducing_points"] > 0
    assert gp.form() == {"form": "exact", "observations": 0}
    with pytest.raises(ValueError, match="grid_shape"):
        make_gp(grid, HYPER, max_exact_n=40)


def test_a_map_fitted_at_once_takes_the_form_a_refit_gives_it(small):
    """``fitted`` (how ``--continue`` loads the earlier flights' map): exact up to
    ``sparse_above``; sparse above it, the same posterior as the exact map of those points would
    have refitted (or switched) to, without that exact map being built."""
    grid, _, x, y = small
    r = np.linspace(1.0, 2.0, x.shape[0])
    prior = make_gp(grid, Hyperparameters.prior_median(), sparse_above=30, grid_shape=(12, 12), grid_dtype=np.float64)
    for n in (20, 45, 60):  # below sparse_above; between it and twice it; past twice it
        loaded = prior.fitted(x[:n], y[:n], r[:n], HYPER)
        via_exact = make_gp(grid, HYPER, sparse_above=30, grid_shape=(12, 12), grid_dtype=np.float64)
        via_exact = via_exact.add(x[:n], y[:n], r[:n]).refit(HYPER)
        assert loaded.is_sparse == via_exact.is_sparse == (n > 30) and loaded.n == n
        assert loaded.hyper == HYPER
        np.testing.assert_array_equal(loaded.X_unit, x[:n])
        np.testing.assert_array_equal(loaded.noise_scale, r[:n])
        np.testing.assert_allclose(loaded.grid_mean, via_exact.grid_mean, atol=1e-9)
        np.testing.assert_allclose(loaded.grid_var, via_exact.grid_var, atol=1e-9)
        if loaded.is_sparse:
            np.testing.assert_array_equal(loaded.impl.inducing_unit, via_exact.impl.inducing_unit)
    assert not prior.fitted(x[:0], y[:0], None, HYPER).is_sparse and prior.fitted(x[:0], y[:0], None, HYPER).n == 0


def test_a_float32_map_solves_in_float32_and_keeps_the_exact_maps_rmse():
    """A float32 sparse map factorises with float32 solves while its factors are well
    conditioned (``Lu``: cond ~ 44 at ½ℓ spacing; ``Lb``: ~ 25): its grid mean and variance
    stay within 1e-5 of σf and σf² of the float64 map's, and its RMSE against the field's truth
    on the whole grid within 2 % of the exact map's (N = 400, 48 × 48 grid, 576 inducing points)."""
    from agent.mapping import sparse as sparse_module

    h = Hyperparameters(signal_var=0.3, lengthscale=0.08, noise_var=0.02)
    grid = grid_points(48)
    rng = np.random.default_rng(3)
    x = rng.random((400, 2))
    pts = np.vstack([x, grid])
    k = matern32_np(pts, pts, h.signal_var, h.lengthscale) + 1e-8 * np.eye(len(pts))
    f = np.linalg.cholesky(k) @ rng.standard_normal(len(pts))
    y, truth = f[:400] + np.sqrt(h.noise_var) * rng.standard_normal(400), f[400:]
    z = lattice_inducing(grid, (48, 48), h.lengthscale)
    f32 = SparseGPMap.fit(grid, h, z, x, y, grid_dtype=np.float32)
    f64 = SparseGPMap.fit(grid, h, z, x, y, grid_dtype=np.float64)
    basis = f32._basis
    assert sparse_module._solves_single(basis.lu, np.float32)
    assert not sparse_module._solves_single(basis.lu, np.float64)
    sd = np.sqrt(h.signal_var)
    np.testing.assert_allclose(f32.grid_mean, f64.grid_mean, atol=1e-5 * sd)
    np.testing.assert_allclose(f32.grid_var, f64.grid_var, atol=1e-5 * h.signal_var)
    exact = GPMap.create(grid, h, grid_dtype=np.float64).add(x, y)

    def rmse(mean: np.ndarray) -> float:
        return float(np.sqrt(np.mean((mean - truth) ** 2)))

    assert rmse(f32.grid_mean) <= 1.02 * rmse(exact.grid_mean)


@pytest.mark.parametrize("grid_dtype", [np.float32, np.float64])
def test_a_factorisation_over_two_grid_workers_is_the_one_in_one_thread(grid_dtype):
    grid = grid_points(96)  # 9,216 cells: five chunks of the grid pass
    z = lattice_inducing(grid, (96, 96), 0.08, spacing_per_lengthscale=0.5)
    x, y = sample_gp(HYPER, 300, seed=4)
    with threads.compute_threads(1):  # BLAS in one thread in both, as in a mission
        one = SparseGPMap.fit(grid, HYPER, z, x, y, grid_dtype=grid_dtype)
    with threads.compute_threads(2):
        two = SparseGPMap.fit(grid, HYPER, z, x, y, grid_dtype=grid_dtype)
    assert np.array_equal(one.grid_mean, two.grid_mean)
    assert np.array_equal(one.grid_var, two.grid_var)
