"""The compiled Cholesky and variance solve of gpmap3d.ckernel: numbers, failures, dispatch."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gpmap3d import ckernel, config, localgp
from gpmap3d.kernels import make_kernel

needs_ckernel = pytest.mark.skipif(not ckernel.available(), reason="compiled kernel not built")
DTYPES = [torch.float64, torch.float32]
#: Relative accuracy expected of each type on the well-conditioned matrices below.
TOL = {torch.float64: 1e-12, torch.float32: 2e-5}


def spd(rng, b: int, n: int, cond: float = 1e3) -> np.ndarray:
    """(b, n, n) symmetric positive definite float64 matrices with condition number ≈ cond."""
    q, _ = np.linalg.qr(rng.normal(size=(b, n, n)))
    eig = np.geomspace(1.0, 1.0 / cond, n) if n > 1 else np.ones(1)
    a = (q * eig[None, None, :]) @ np.swapaxes(q, 1, 2)
    return (a + np.swapaxes(a, 1, 2)) / 2


# --- numbers ---------------------------------------------------------------------------


@needs_ckernel
@settings(max_examples=30, deadline=None)
@given(
    b=st.integers(1, 4),
    n=st.integers(1, 140),
    dtype=st.sampled_from(DTYPES),
    seed=st.integers(0, 2**31 - 1),
)
def test_cholesky_matches_the_float64_reference(b, n, dtype, seed):
    a = spd(np.random.default_rng(seed), b, n)
    L, info = ckernel.cholesky(torch.as_tensor(a, dtype=dtype))
    assert L.dtype == dtype and L.is_contiguous() and L.shape == (b, n, n)
    assert info.tolist() == [0] * b and info.dtype == torch.int32
    assert bool((L.triu(1) == 0).all())
    want = np.linalg.cholesky(a)
    np.testing.assert_allclose(L.double().numpy(), want, rtol=0, atol=50 * TOL[dtype])


@needs_ckernel
@settings(max_examples=30, deadline=None)
@given(
    b=st.integers(1, 3),
    n=st.integers(1, 120),
    q=st.sampled_from([1, 7, 31, 32, 33, 63, 64, 65, 130, 200]),
    dtype=st.sampled_from(DTYPES),
    seed=st.integers(0, 2**31 - 1),
)
def test_lower_sumsq_matches_the_float64_reference(b, n, q, dtype, seed):
    rng = np.random.default_rng(seed)
    L = np.linalg.cholesky(spd(rng, b, n))
    k = rng.normal(size=(b, n, q))
    k_t = torch.as_tensor(k, dtype=dtype)
    got = ckernel.lower_sumsq(torch.as_tensor(L, dtype=dtype), k_t)
    assert got.dtype == dtype and got.shape == (b, q)
    want = (np.linalg.solve(L, k) ** 2).sum(1)
    np.testing.assert_allclose(got.double().numpy(), want, rtol=100 * TOL[dtype])
    assert torch.equal(k_t, torch.as_tensor(k, dtype=dtype))  # read only


@needs_ckernel
def test_lower_sumsq_ignores_the_upper_triangle_and_handles_empty_sets(rng):
    L = np.linalg.cholesky(spd(rng, 2, 5))
    k = torch.as_tensor(rng.normal(size=(2, 5, 70)))
    noisy = torch.as_tensor(L + np.triu(rng.normal(size=(5, 5)), 1))
    assert torch.equal(ckernel.lower_sumsq(noisy, k), ckernel.lower_sumsq(torch.as_tensor(L), k))
    assert ckernel.lower_sumsq(torch.as_tensor(L), k[:, :, :0]).shape == (2, 0)
    assert ckernel.lower_sumsq(torch.zeros(0, 5, 5), torch.zeros(0, 5, 3)).shape == (0, 3)


@needs_ckernel
@pytest.mark.parametrize("dtype", DTYPES)
def test_cholesky_reports_the_failed_minor_as_lapack(dtype):
    a = torch.eye(6, dtype=dtype).repeat(4, 1, 1)
    a[1, 3, 3] = -1.0  # the fourth leading minor is not positive definite
    a[2, 0, 0] = float("nan")
    a[3, 4, 5] = a[3, 5, 4] = 2.0  # indefinite 2x2 block at the end
    L, info = ckernel.cholesky(a)
    assert info.tolist() == torch.linalg.cholesky_ex(a)[1].tolist() == [0, 4, 1, 6]
    assert torch.equal(L[0], torch.eye(6, dtype=dtype))
    assert bool((L[1:] == 0).all())


# --- input checks ------------------------------------------------------------------------


A = torch.eye(3, dtype=torch.float64).repeat(2, 1, 1)
K = torch.ones(2, 3, 4, dtype=torch.float64)


@needs_ckernel
@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: ckernel.cholesky(A.mT.contiguous().mT[:, :, :2]), "square|non-contiguous"),
        (lambda: ckernel.cholesky(A[:, :, :2].contiguous()), "square matrices"),
        (lambda: ckernel.cholesky(A.half()), "dtype torch.float16"),
        (lambda: ckernel.cholesky(A[0]), r"shape \(3, 3\)"),
        (lambda: ckernel.cholesky(A.clone().requires_grad_()), "requires_grad"),
        (lambda: ckernel.lower_sumsq(A, K.float()), "`k` has dtype torch.float32"),
        (lambda: ckernel.lower_sumsq(A, K[:1].contiguous()), r"`k` has shape \(1, 3, 4\)"),
        (lambda: ckernel.lower_sumsq(A, K.mT.contiguous().mT), "non-contiguous"),
        (lambda: ckernel.lower_sumsq(A[:, :2].contiguous(), K), "`L` must hold square"),
        (lambda: ckernel.lower_sumsq(A.numpy(), K), "must be a torch tensor"),
    ],
)
def test_inputs_are_checked(call, match):
    with pytest.raises(ValueError, match=match):
        call()


# --- dispatch in gpmap3d.localgp -----------------------------------------------------------


def local_gps(rng, dtype, b=3, n=40, q=90):
    hp = dict(sigma_f=0.011, ell_m=0.0379, ell_s=0.0893, noise_std=9.68e-5)
    X = torch.as_tensor(rng.uniform(0, 0.02, (b, n, 3)), dtype=dtype)
    y = torch.as_tensor(rng.normal(0, 0.005, (b, n)), dtype=dtype)
    valid = torch.ones(b, n, dtype=torch.bool)
    valid[1, n // 2 :] = False  # padding in one GP
    Xq = torch.as_tensor(rng.uniform(-0.01, 0.03, (q, 3)), dtype=dtype)
    theta = {k: torch.tensor(v, dtype=dtype) for k, v in hp.items()}
    return X, y, valid, make_kernel("matern32*sparse"), theta, Xq


@pytest.mark.parametrize("dtype", DTYPES)
def test_predictions_agree_with_the_torch_path(rng, dtype):
    X, y, valid, kernel, theta, Xq = local_gps(rng, dtype)
    fast = localgp.predict(localgp.fit(X, y, valid, kernel, theta), Xq)
    with config.override(compiled_kernel=False):
        slow = localgp.predict(localgp.fit(X, y, valid, kernel, theta), Xq)
    # Tolerances: the mean relative to its largest value (it carries the conditioning of
    # Kn, about 1e5 here), the variance relative to the prior variance.
    mean_tol, var_tol = (1e-10, 1e-12) if dtype == torch.float64 else (3e-3, 1e-4)
    (mf, vf), (ms, vs) = ((m.double().numpy(), v.double().numpy()) for m, v in (fast, slow))
    np.testing.assert_allclose(mf, ms, rtol=0, atol=mean_tol * np.abs(ms).max())
    np.testing.assert_allclose(vf, vs, rtol=0, atol=var_tol * float(theta["sigma_f"]) ** 2)


def test_the_compiled_path_is_taken_only_where_it_applies(monkeypatch, rng):
    calls = []
    for name in ("cholesky", "lower_sumsq"):
        real = getattr(ckernel, name)
        monkeypatch.setattr(
            ckernel, name, lambda *a, _r=real, _n=name, **kw: calls.append(_n) or _r(*a, **kw)
        )
    X, y, valid, kernel, theta, Xq = local_gps(rng, torch.float64)
    localgp.predict(localgp.fit(X, y, valid, kernel, theta), Xq)
    assert calls == (["cholesky", "lower_sumsq"] if ckernel.available() else [])
    calls.clear()
    with config.override(compiled_kernel=False):
        localgp.predict(localgp.fit(X, y, valid, kernel, theta), Xq)
    big = torch.eye(localgp.COMPILED_CHOLESKY_MAX_N + 1, dtype=torch.float64)[None]
    localgp.cholesky_jitter(big)  # LAPACK is faster at this size
    localgp.cholesky_jitter(big[0, :5, :5].clone())  # not a batch
    theta_g = {k: v.clone().requires_grad_() for k, v in theta.items()}
    localgp.predict(localgp.fit(X, y, valid, kernel, theta_g), Xq).__len__()
    assert calls == []


def test_the_jitter_ladder_runs_on_the_compiled_path(rng):
    ones = torch.ones(2, 4, 4, dtype=torch.float64)  # rank one: needs jitter
    L, jitter = localgp.cholesky_jitter(ones)
    assert bool((jitter > 0).all())
    want = ones + jitter[:, None, None] * torch.eye(4, dtype=torch.float64)
    np.testing.assert_allclose((L @ L.mT).numpy(), want.numpy(), atol=1e-12)


def test_float32_variances_stay_above_round_off(rng):
    """With a noise far below float32's resolution of k0 (the bunny's trained σ_n), the
    float32 variances must not claim more certainty than float64's: at the training
    points the exact variance is about σ_n² = 1e-9 k0, below float32's resolution of k0,
    and a floor of 1e-12 k0 let float32 claim 1,000 times less."""
    hp = dict(sigma_f=0.1078, ell_m=0.05894, ell_s=0.06704, noise_std=3.35e-6)
    X = rng.uniform(0, 0.02, (4, 100, 3))
    y = 0.3 * (X[..., 0] - 0.01) + 0.2 * (X[..., 1] - 0.01) ** 2 / 0.02
    Xq = np.concatenate([X[0], X[0] + 1e-4, rng.uniform(-0.005, 0.025, (300, 3))])
    out = {}
    for dtype in DTYPES:
        theta = {k: torch.tensor(v, dtype=dtype) for k, v in hp.items()}
        t = [torch.as_tensor(a, dtype=dtype) for a in (X, y, Xq)]
        valid = torch.ones(4, 100, dtype=torch.bool)
        gps = localgp.fit(t[0], t[1], valid, make_kernel("matern32*sparse"), theta)
        out[dtype] = [v.double().numpy() for v in localgp.predict(gps, t[2])]
    (m64, v64), (m32, v32) = out[torch.float64], out[torch.float32]
    k0 = hp["sigma_f"] ** 2
    assert v32.min() >= localgp.variance_floor(torch.float32) * k0 * (1 - 1e-6)
    assert localgp.variance_floor(torch.float32) == torch.finfo(torch.float32).eps
    assert localgp.variance_floor(torch.float64) == config.settings.variance_floor
    assert (v32 / v64).min() > 0.5
    assert np.max(np.abs(m32 - m64) / np.sqrt(v32)) < 1
