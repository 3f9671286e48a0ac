"""The GP map against a plain numpy reference: kernel, posterior, incremental updates, edge cases."""

from __future__ import annotations

import numpy as np
import pytest

from agent.mapping.gp import GPInputError, GPMap, Hyperparameters, UnitFrame
from agent.mapping.kernel import (
    bucket_size,
    matern32,
    matern32_f32,
    matern32_np,
    pad_points,
    padded_cholesky,
)
from agent.mapping.precision import float64

HYPER = Hyperparameters(signal_var=0.8, lengthscale=0.12, noise_var=0.03)
JITTER = 1e-6


def kernel_ref(a: np.ndarray, b: np.ndarray, h: Hyperparameters) -> np.ndarray:
    """The paper's eq. 2 written out element by element."""
    out = np.empty((len(a), len(b)))
    for i, p in enumerate(a):
        for j, q in enumerate(b):
            r = np.sqrt((p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2)
            out[i, j] = h.signal_var * (1 + np.sqrt(3) * r / h.lengthscale) * np.exp(-np.sqrt(3) * r / h.lengthscale)
    return out


def posterior_ref(x, y, q, h, jitter=JITTER):
    """Mean (m,) and covariance (m, m) of f at q by np.linalg.solve on the full K."""
    if len(x) == 0:
        return np.zeros(len(q)), kernel_ref(q, q, h)
    k = kernel_ref(x, x, h) + (h.noise_var + jitter) * np.eye(len(x))
    kq = kernel_ref(x, q, h)
    return kq.T @ np.linalg.solve(k, y), kernel_ref(q, q, h) - kq.T @ np.linalg.solve(k, kq)


@pytest.fixture
def data():
    rng = np.random.default_rng(7)
    grid = rng.random((50, 2))
    x = rng.random((30, 2))
    y = np.sin(6 * x[:, 0]) * np.cos(4 * x[:, 1]) + 0.1 * rng.standard_normal(30)
    return grid, x, y


def assert_matches(gp: GPMap, x, y, h=HYPER, jitter=JITTER, atol=1e-9):
    mean, cov = posterior_ref(x, y, gp.grid_unit, h, jitter)
    np.testing.assert_allclose(gp.grid_mean, mean, atol=atol)
    np.testing.assert_allclose(gp.grid_var, np.clip(np.diag(cov), 0, None), atol=atol)


# -- kernel -----------------------------------------------------------------------------------
def test_kernels_match_the_formula():
    rng = np.random.default_rng(0)
    a, b = rng.random((7, 2)), rng.random((9, 2))
    b[0] = a[0]  # r = 0
    ref = kernel_ref(a, b, HYPER)
    np.testing.assert_allclose(matern32_np(a, b, HYPER.signal_var, HYPER.lengthscale), ref, rtol=1e-13)
    with float64():
        jx = np.asarray(matern32(a, b, HYPER.signal_var, HYPER.lengthscale))
    np.testing.assert_allclose(jx, ref, rtol=1e-13)
    assert ref[0, 0] == pytest.approx(HYPER.signal_var)


def test_float32_kernel_matches_the_formula_to_float32_rounding():
    rng = np.random.default_rng(2)
    a, b = rng.random((40, 2)), rng.random((20000, 2))  # several row blocks
    b[0] = a[0]  # r = 0
    got = matern32_f32(a, b, 1.3, 0.07)
    assert got.dtype == np.float32 and got.shape == (40, 20000)
    want = kernel_ref(a[::13], b[::997], Hyperparameters(1.3, 0.07, 1.0))
    np.testing.assert_allclose(got[::13, ::997], want, rtol=0, atol=1e-6 * 1.3)
    assert got[0, 0] == pytest.approx(1.3, rel=1e-7)
    assert matern32_f32(a[:0], b, 1.0, 0.1).shape == (0, 20000)


def test_numpy_kernel_blocks_and_out_buffer():
    rng = np.random.default_rng(1)
    a, b = rng.random((40, 2)), rng.random((20000, 2))  # several row blocks
    out = np.full((40, 20000), np.nan)
    res = matern32_np(a, b, 1.3, 0.07, out=out)
    assert res is out
    sub = kernel_ref(a[::13], b[::997], Hyperparameters(1.3, 0.07, 1.0))
    np.testing.assert_allclose(out[::13, ::997], sub, rtol=1e-13)
    with pytest.raises(ValueError, match="C-contiguous float64"):
        matern32_np(a, b, 1.0, 0.1, out=np.empty((20000, 40)).T)


def test_bucket_sizes_and_padded_cholesky():
    assert [bucket_size(n) for n in (0, 1, 16, 17, 24, 25, 33, 500, 513)] == [16, 16, 16, 24, 24, 32, 48, 512, 768]
    rng = np.random.default_rng(2)
    x, y = rng.random((5, 2)), rng.random(5)
    xp, yp, mask = pad_points(x, y, 16)
    assert mask.sum() == 5 and np.all(yp[5:] == 0)
    lp = np.asarray(padded_cholesky(xp, mask, 0.8, 0.12, 0.03))
    lref = np.linalg.cholesky(kernel_ref(x, x, HYPER) + 0.03 * np.eye(5))
    np.testing.assert_allclose(lp[:5, :5], lref, atol=1e-13)
    np.testing.assert_array_equal(lp[5:, 5:], np.eye(11))
    np.testing.assert_array_equal(lp[5:, :5], 0.0)


# -- posterior --------------------------------------------------------------------------------
def test_posterior_after_a_sequence_of_adds_matches_reference(data):
    grid, x, y = data
    gp = GPMap.create(grid, HYPER)
    for lo, hi in [(0, 1), (1, 8), (8, 9), (9, 30)]:
        gp = gp.add(x[lo:hi], y[lo:hi])
        assert gp.n == hi
        assert_matches(gp, x[:hi], y[:hi])
    np.testing.assert_array_equal(gp.X_unit, x)
    np.testing.assert_array_equal(gp.y, y)
    q = np.random.default_rng(3).random((12, 2))
    mean_ref, cov_ref = posterior_ref(x, y, q, HYPER)
    mean, var = gp.predict(q)
    np.testing.assert_allclose(mean, mean_ref, atol=1e-9)
    np.testing.assert_allclose(var, np.diag(cov_ref), atol=1e-9)
    cov = gp.covariance(q)
    np.testing.assert_allclose(cov, cov_ref, atol=1e-9)
    np.testing.assert_array_equal(cov, cov.T)
    k = kernel_ref(x, x, HYPER) + (HYPER.noise_var + JITTER) * np.eye(30)
    _, logdet = np.linalg.slogdet(k)
    lml = -0.5 * y @ np.linalg.solve(k, y) - 0.5 * logdet - 15 * np.log(2 * np.pi)
    assert gp.log_marginal_likelihood == pytest.approx(lml, rel=1e-10)


def test_refit_matches_reference_with_new_hyperparameters(data):
    grid, x, y = data
    gp = GPMap.create(grid, HYPER).add(x[:20], y[:20]).add(x[20:], y[20:])
    new = Hyperparameters(signal_var=1.4, lengthscale=0.05, noise_var=0.01)
    refit = gp.refit(new)
    assert refit.hyper == new and refit.n == 30
    assert_matches(refit, x, y, h=new)
    assert_matches(gp, x, y)  # the old map is untouched
    grown = refit.add(x[:3] + 0.01, y[:3])  # and the refit map keeps growing correctly
    assert_matches(grown, np.vstack([x, x[:3] + 0.01]), np.concatenate([y, y[:3]]), h=new)
    assert refit.refit(new) is refit  # under its own hyperparameters the factor is kept


def test_per_observation_noise_in_adds_refits_and_fallbacks(data):
    """Noise scales r give the posterior of K + σn² diag(r) + εI, through incremental adds,
    a refit, a re-factorisation and copied buffers; a noisier frame moves the map less."""
    grid, x, y = data
    r = np.where(np.arange(30) % 3 == 0, 9.0, 1.0)

    def ref(xs, ys, rs, h=HYPER):
        k = kernel_ref(xs, xs, h) + np.diag(h.noise_var * rs + JITTER)
        kq = kernel_ref(xs, grid, h)
        return kq.T @ np.linalg.solve(k, ys), np.diag(kernel_ref(grid, grid, h) - kq.T @ np.linalg.solve(k, kq))

    gp = GPMap.create(grid, HYPER)
    for lo, hi in [(0, 1), (1, 8), (8, 30)]:
        gp = gp.add(x[lo:hi], y[lo:hi], r[lo:hi])
        mean, var = ref(x[:hi], y[:hi], r[:hi])
        np.testing.assert_allclose(gp.grid_mean, mean, atol=1e-9)
        np.testing.assert_allclose(gp.grid_var, var, atol=1e-9)
    np.testing.assert_array_equal(gp.noise_scale, r)
    new = Hyperparameters(signal_var=1.4, lengthscale=0.05, noise_var=0.01)
    mean, var = ref(x, y, r, new)
    np.testing.assert_allclose(gp.refit(new).grid_mean, mean, atol=1e-9)
    np.testing.assert_allclose(gp.refit(new).grid_var, var, atol=1e-9)
    # one observation alone: a noisier frame leaves more variance where it was taken
    quiet = GPMap.create(grid, HYPER).add(x[:1], y[:1])
    noisy = GPMap.create(grid, HYPER).add(x[:1], y[:1], np.array([9.0]))
    assert np.all(noisy.grid_var >= quiet.grid_var - 1e-12) and noisy.grid_var.sum() > quiet.grid_var.sum()
    with pytest.raises(GPInputError, match="noise_scale"):
        gp.add(x[:2], y[:2], np.array([1.0, 0.0]))
    with pytest.raises(GPInputError, match="noise_scale"):
        gp.add(x[:2], y[:2], np.ones(3))


def test_capacity_growth_keeps_the_posterior(data):
    grid, x, y = data
    rng = np.random.default_rng(4)
    xs, ys = rng.random((75, 2)), rng.standard_normal(75)
    gp = GPMap.create(grid, HYPER)
    for i in range(75):  # past the initial capacity of 32, then 64
        gp = gp.add(xs[i : i + 1], ys[i : i + 1])
    assert_matches(gp, xs, ys, atol=1e-8)


def test_add_is_immutable_and_branches(data):
    grid, x, y = data
    base = GPMap.create(grid, HYPER).add(x[:10], y[:10])
    mean0, var0 = base.grid_mean.copy(), base.grid_var.copy()
    a = base.add(x[10:20], y[10:20])
    b = base.add(x[20:25], y[20:25])  # branches off base after a claimed the rows past 10
    assert base.n == 10 and a.n == 20 and b.n == 15
    np.testing.assert_array_equal(base.grid_mean, mean0)
    np.testing.assert_array_equal(base.grid_var, var0)
    np.testing.assert_array_equal(base.X_unit, x[:10])
    assert_matches(base, x[:10], y[:10])
    assert_matches(a, x[:20], y[:20])
    assert_matches(b, np.vstack([x[:10], x[20:25]]), np.concatenate([y[:10], y[20:25]]))
    assert_matches(a.add(x[25:], y[25:]), np.vstack([x[:20], x[25:]]), np.concatenate([y[:20], y[25:]]))
    for arr in (base.grid_mean, base.grid_var, base.X_unit, base.y):
        with pytest.raises(ValueError):
            arr[0] = 1.0


# -- edge cases -------------------------------------------------------------------------------
def test_no_observations_is_the_prior(data):
    grid, _, _ = data
    gp = GPMap.create(grid, HYPER)
    assert gp.n == 0 and gp.X_unit.shape == (0, 2) and gp.y.shape == (0,)
    np.testing.assert_array_equal(gp.grid_mean, 0.0)
    np.testing.assert_array_equal(gp.grid_var, HYPER.signal_var)
    mean, var = gp.predict(grid[:4])
    np.testing.assert_array_equal(mean, 0.0)
    np.testing.assert_array_equal(var, HYPER.signal_var)
    np.testing.assert_allclose(gp.covariance(grid[:4]), kernel_ref(grid[:4], grid[:4], HYPER))
    assert gp.refit(HYPER).n == 0 and gp.log_marginal_likelihood == 0.0
    assert gp.add(np.zeros((0, 2)), np.zeros(0)) is gp


def test_one_observation(data):
    grid, x, y = data
    gp = GPMap.create(grid, HYPER).add(x[:1], y[:1])
    assert_matches(gp, x[:1], y[:1])
    _, var = gp.predict(x[:1])
    s2, n2 = HYPER.signal_var, HYPER.noise_var + JITTER
    assert var[0] == pytest.approx(s2 * n2 / (s2 + n2), rel=1e-10)


def test_duplicate_locations(data):
    grid, x, y = data
    xd = np.repeat(x[:3], 5, axis=0)
    yd = np.repeat(y[:3], 5) + np.tile(np.linspace(-0.1, 0.1, 5), 3)
    gp = GPMap.create(grid, HYPER)
    for i in range(0, 15, 2):
        gp = gp.add(xd[i : i + 2], yd[i : i + 2])
    assert np.all(np.isfinite(gp.grid_mean)) and np.all(gp.grid_var >= 0)
    assert_matches(gp, xd, yd, atol=1e-8)
    assert gp.jitter == JITTER  # the noise keeps K positive definite: no escalation


def test_jitter_escalates_when_the_factor_fails(data):
    grid, x, y = data
    tiny = Hyperparameters(signal_var=1.0, lengthscale=0.1, noise_var=1e-14)
    gp = GPMap.create(grid, tiny, jitter=0.0).add(x[:4], y[:4])
    assert gp.jitter == 0.0
    gp = gp.add(x[:4], y[:4] + 0.2)  # exact duplicates with (almost) no noise: singular K
    assert gp.jitter > 0.0 and gp.n == 8
    assert np.all(np.isfinite(gp.grid_mean)) and np.all(gp.grid_var >= 0)
    x8, y8 = np.vstack([x[:4], x[:4]]), np.concatenate([y[:4], y[:4] + 0.2])
    assert_matches(gp, x8, y8, h=tiny, jitter=gp.jitter, atol=1e-6)
    # duplicates average: the mean at a duplicated point is near the mean of its two values
    mean, _ = gp.predict(x[:4])
    np.testing.assert_allclose(mean, y[:4] + 0.1, atol=1e-3)
    assert gp.refit(tiny).jitter > 0.0  # a refit from scratch escalates the same way


def test_all_zero_observations(data):
    grid, x, _ = data
    gp = GPMap.create(grid, HYPER).add(x, np.zeros(30)).refit(Hyperparameters(1e-3, 0.05, 1e-3))
    np.testing.assert_array_equal(gp.grid_mean, 0.0)
    assert np.all(np.isfinite(gp.grid_var)) and np.all(gp.grid_var >= 0)
    assert np.all(gp.grid_var <= 1e-3)


def test_bad_inputs_raise_typed_errors(data):
    grid, x, y = data
    gp = GPMap.create(grid, HYPER)
    with pytest.raises(GPInputError, match=r"shape \(n, 2\), got \(3,\)"):
        gp.add(np.zeros(3), np.zeros(3))
    with pytest.raises(GPInputError, match=r"y of shape \(2,\)"):
        gp.add(x[:2], y[:3])
    with pytest.raises(GPInputError, match="non-finite"):
        gp.add(x[:2], np.array([0.1, np.nan]))
    with pytest.raises(GPInputError, match="non-finite"):
        gp.predict(np.array([[np.inf, 0.0]]))
    with pytest.raises(GPInputError, match="at least one grid point"):
        GPMap.create(np.zeros((0, 2)), HYPER)
    with pytest.raises(ValueError, match="lengthscale finite and > 0"):
        Hyperparameters(1.0, 0.0, 0.1)


def test_hyperparameters_and_unit_frame():
    h = Hyperparameters.prior_median()
    assert (h.signal_var, h.lengthscale, h.noise_var) == (1.0, 0.05, pytest.approx(np.exp(-3)))
    back = Hyperparameters.from_log_array(h.log_array())
    assert (back.signal_var, back.lengthscale, back.noise_var) == pytest.approx((1.0, 0.05, np.exp(-3)))
    frame = UnitFrame.for_extent(80.0, 30.0, origin_m=(10.0, -5.0))
    assert frame.scale_m == 80.0
    pts = np.array([[10.0, -5.0], [90.0, 25.0], [50.0, 10.0]])
    np.testing.assert_allclose(frame.to_unit(pts), [[0, 0], [1, 0.375], [0.5, 0.1875]])
    np.testing.assert_allclose(frame.to_m(frame.to_unit(pts)), pts)
    assert frame.length_to_m(0.05) == pytest.approx(4.0)
    with pytest.raises(ValueError, match="extent > 0"):
        UnitFrame.for_extent(0.0, 10.0)
