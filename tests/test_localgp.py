import numpy as np
import pytest
import torch

from gpmap3d import NumericalError, config, localgp
from gpmap3d.kernels import make_kernel

from .reference import exact_gp, kernel_matrix, log_marginal_likelihood

HP = dict(sigma_f=0.2, ell_m=0.5, ell_s=1.5, noise_std=0.02)
SPEC = "matern32*sparse"


def theta():
    return {k: torch.tensor(v, dtype=torch.float64) for k, v in HP.items()}


def padded_batch(rng, sizes, n_query=9):
    n = max(sizes)
    X = np.zeros((len(sizes), n, 3))
    y = np.zeros((len(sizes), n))
    valid = np.zeros((len(sizes), n), dtype=bool)
    for i, s in enumerate(sizes):
        X[i, :s] = rng.uniform(-1, 1, (s, 3))
        y[i, :s] = np.sin(3 * X[i, :s, 0]) + 0.1 * rng.normal(size=s)
        valid[i, :s] = True
        # Garbage in the padding must not matter.
        X[i, s:] = 1e3 * rng.normal(size=(n - s, 3))
        y[i, s:] = 1e3
    Xq = rng.uniform(-1, 1, (n_query, 3))
    return X, y, valid, Xq


def test_padded_batch_matches_exact_gp(rng):
    sizes = [12, 7, 1, 12]
    X, y, valid, Xq = padded_batch(rng, sizes)
    kernel = make_kernel(SPEC)
    gps = localgp.fit(
        torch.as_tensor(X), torch.as_tensor(y), torch.as_tensor(valid), kernel, theta()
    )
    mean, var = localgp.predict(gps, torch.as_tensor(Xq))
    mean_f, cov = localgp.predict_covariance(gps, torch.as_tensor(Xq))
    lml = localgp.log_marginal_likelihood(gps)
    for i, s in enumerate(sizes):
        m_ref, v_ref, c_ref = exact_gp(SPEC, X[i, :s], y[i, :s], Xq, HP)
        np.testing.assert_allclose(mean[i].numpy(), m_ref, rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(var[i].numpy(), v_ref, rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(mean_f[i].numpy(), m_ref, rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(cov[i].numpy(), c_ref, rtol=1e-9, atol=1e-13)
        assert float(lml[i]) == pytest.approx(
            log_marginal_likelihood(SPEC, X[i, :s], y[i, :s], HP), rel=1e-10
        )
    assert torch.all(gps.jitter == 0)


def test_per_gp_test_points(rng):
    X, y, valid, _ = padded_batch(rng, [5, 8])
    Xq = rng.uniform(-1, 1, (2, 4, 3))
    gps = localgp.fit(
        torch.as_tensor(X), torch.as_tensor(y), torch.as_tensor(valid), make_kernel(SPEC), theta()
    )
    mean, var = localgp.predict(gps, torch.as_tensor(Xq))
    for i, s in enumerate([5, 8]):
        m_ref, v_ref, _ = exact_gp(SPEC, X[i, :s], y[i, :s], Xq[i], HP)
        np.testing.assert_allclose(mean[i].numpy(), m_ref, rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(var[i].numpy(), v_ref, rtol=1e-10, atol=1e-13)


def test_variance_clamped_to_prior_and_floor(rng):
    # Test points far beyond the compact support: posterior == prior exactly.
    X, y, valid, _ = padded_batch(rng, [6])
    gps = localgp.fit(
        torch.as_tensor(X), torch.as_tensor(y), torch.as_tensor(valid), make_kernel(SPEC), theta()
    )
    far = torch.full((3, 3), 50.0, dtype=torch.float64)
    mean, var = localgp.predict(gps, far)
    assert torch.all(mean == 0) and torch.allclose(
        var, torch.tensor(HP["sigma_f"] ** 2, dtype=torch.float64)
    )
    # A test point on a noiseless training point: variance clamps to the floor, never below.
    th = theta()
    th["noise_std"] = torch.tensor(1e-9, dtype=torch.float64)
    gps = localgp.fit(
        torch.as_tensor(X), torch.as_tensor(y), torch.as_tensor(valid), make_kernel(SPEC), th
    )
    _, var = localgp.predict(gps, torch.as_tensor(X[0, :2]))
    assert torch.all(var >= config.settings.variance_floor * HP["sigma_f"] ** 2)


def test_jitter_ladder_on_duplicate_points():
    X = torch.zeros((1, 4, 3), dtype=torch.float64)  # four identical points
    y = torch.zeros((1, 4), dtype=torch.float64)
    th = theta()
    th["noise_std"] = torch.tensor(0.0, dtype=torch.float64)
    gps = localgp.fit(X, y, torch.ones((1, 4), dtype=torch.bool), make_kernel(SPEC), th)
    assert float(gps.jitter[0]) > 0
    assert float(gps.jitter[0]) <= config.settings.jitter_max * HP["sigma_f"] ** 2 * 1.01


def test_jitter_ladder_gives_up_with_clear_error():
    A = -torch.eye(3, dtype=torch.float64)[None]
    with pytest.raises(NumericalError, match="even with relative jitter"):
        localgp.cholesky_jitter(A)


def test_whitened_information_equals_woodbury_closed_form(rng):
    X, y, valid, _ = padded_batch(rng, [10, 6])
    Xq = rng.uniform(-0.5, 0.5, (8, 3))
    kernel = make_kernel(SPEC)
    gps = localgp.fit(
        torch.as_tensor(X),
        torch.as_tensor(y),
        torch.as_tensor(valid),
        kernel,
        theta(),
        factorize=False,
    )
    L0, _ = localgp.prior_factor(kernel, theta(), torch.as_tensor(Xq))
    Ut, xi, _ = localgp.whitened_information(gps, torch.as_tensor(Xq), L0)
    Kss = kernel_matrix(SPEC, Xq, Xq, HP)
    L0n = np.linalg.cholesky(Kss)
    for i, s in enumerate([10, 6]):
        mu, _, cov = exact_gp(SPEC, X[i, :s], y[i, :s], Xq, HP)
        info = np.linalg.inv(cov) - np.linalg.inv(Kss)  # Σ⁻¹ − K**⁻¹
        vec = np.linalg.solve(cov, mu)  # Σ⁻¹ μ
        np.testing.assert_allclose(
            (Ut[i] @ Ut[i].T).numpy(), L0n.T @ info @ L0n, rtol=1e-6, atol=1e-8
        )
        np.testing.assert_allclose(xi[i].numpy(), L0n.T @ vec, rtol=1e-6, atol=1e-8)


def test_batch_plan_respects_budget():
    sizes = np.array([5, 100, 40, 100, 3, 77])
    with config.override(batch_bytes=1000):
        batches = list(localgp.batch_plan(sizes, lambda n: 10 * n))
    seen = np.concatenate(batches)
    assert sorted(seen.tolist()) == list(range(len(sizes)))
    for b in batches:
        assert len(b) * 10 * sizes[b[0]] <= 1000 or len(b) == 1
        assert sizes[b[0]] == sizes[b].max()
