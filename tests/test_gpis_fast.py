"""The fast paths of the GPIS posterior (issue 16's speed target) against plain references.

Fused, cache-blocked kernel evaluations (``gpis.sgpr.cross_covariance`` and
``kernel_mean``), the NumPy Gram product of the SGPR bound and the farthest-point
sampling of the inducing inputs, each against a naive float64 formula or the
differentiable path that training uses.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.distance import cdist

from gpmap3d.config import settings
from gpmap3d.gpis.inducing import farthest_points
from gpmap3d.gpis.sgpr import BLOCK, SPAN, cross_covariance, kernel_mean, sgpr_bound, sgpr_predict
from gpmap3d.kernels import make_kernel

F64 = torch.float64


def naive_kernel(name: str, Z: np.ndarray, X: np.ndarray, sigma_f: float, ell: float):
    """The kernel's closed form on SciPy distances, float64 (m, Q)."""
    r = cdist(Z, X)
    if name == "se":
        return sigma_f**2 * np.exp(-0.5 * (r / ell) ** 2)
    a = np.sqrt(5.0 if name == "matern52" else 3.0) * r / ell
    poly = 1 + a + a * a / 3 if name == "matern52" else 1 + a
    return sigma_f**2 * poly * np.exp(-a)


def problem(seed: int = 0, m: int = 120, q: int = SPAN + BLOCK + 37):
    """Inducing inputs and queries in the unit ball; some queries on inducing inputs."""
    rng = np.random.default_rng(seed)
    Z = rng.uniform(-1, 1, (m, 3))
    X = rng.uniform(-1, 1, (q, 3))
    X[:10] = Z[:10]  # r = 0 exactly
    X[10:20] = Z[10:20] + 1e-7  # r tiny
    return Z, X, rng.normal(size=m)


@pytest.mark.parametrize("name", ["matern52", "matern32", "se"])
def test_fused_cross_covariance_and_mean_match_the_closed_form(name):
    Z, X, w = problem()
    theta = {"sigma_f": torch.tensor(0.7, dtype=F64), "ell_m": torch.tensor(0.3, dtype=F64)}
    ref = naive_kernel(name, Z, X, 0.7, 0.3)
    kernel = make_kernel(name)
    with torch.no_grad():
        K = cross_covariance(kernel, torch.tensor(Z), torch.tensor(X), theta)
        mean = kernel_mean(kernel, torch.tensor(Z), torch.tensor(w), torch.tensor(X), theta)
    assert K.shape == ref.shape
    np.testing.assert_allclose(K.numpy(), ref, rtol=0, atol=1e-13)
    np.testing.assert_allclose(mean.numpy(), ref.T @ w, rtol=0, atol=1e-12 * np.abs(w).sum())
    # float32: within float32 rounding of the same values.
    t32 = {k: v.float() for k, v in theta.items()}
    with torch.no_grad():
        m32 = kernel_mean(
            kernel, torch.tensor(Z).float(), torch.tensor(w).float(), torch.tensor(X).float(), t32
        )
    assert np.abs(m32.numpy() - ref.T @ w).max() < 2e-6 * np.abs(w).sum()


def test_fused_paths_do_not_depend_on_the_thread_count():
    Z, X, w = problem(1, q=3 * SPAN + 5)
    theta = {"sigma_f": torch.tensor(0.5, dtype=F64), "ell_m": torch.tensor(0.4, dtype=F64)}
    kernel, args = make_kernel("matern52"), (torch.tensor(Z), torch.tensor(X))
    out = []
    old = settings.threads
    try:
        for n in (1, 2):
            settings.threads = n
            with torch.no_grad():
                out.append(
                    (
                        cross_covariance(kernel, *args, theta),
                        kernel_mean(kernel, args[0], torch.tensor(w), args[1], theta),
                    )
                )
    finally:
        settings.threads = old
    assert torch.equal(out[0][0], out[1][0]) and torch.equal(out[0][1], out[1][1])


def test_sgpr_bound_fast_path_equals_the_differentiable_one():
    """No gradients (fused kernel, NumPy Gram product) against the training path."""
    rng = np.random.default_rng(2)
    X = torch.tensor(rng.uniform(-1, 1, (700, 3)))
    y = torch.tensor(np.sin(3 * X[:, 0].numpy()) + 0.05 * rng.normal(size=700))
    noise = torch.full((700,), 0.05**2, dtype=F64)
    Z = X[::7].clone()
    kernel = make_kernel("matern52")

    def theta(grad: bool):
        return {
            "sigma_f": torch.tensor(0.8, dtype=F64, requires_grad=grad),
            "ell_m": torch.tensor(0.35, dtype=F64, requires_grad=grad),
        }

    slow_bound, slow = sgpr_bound(X, y, noise, Z, kernel, theta(True))
    with torch.no_grad():
        fast_bound, fast = sgpr_bound(X, y, noise, Z, kernel, theta(False))
    assert float(fast_bound) == pytest.approx(float(slow_bound.detach()), rel=1e-11)
    for a in ("LB", "c", "w"):
        ref = getattr(slow, a).detach()
        assert torch.allclose(getattr(fast, a), ref, rtol=1e-9, atol=1e-11 * ref.abs().max())
    slow_bound.backward(retain_graph=True)  # the differentiable path still differentiates
    # Predictions with gradients still work (no in-place squares on the graph).
    q = torch.tensor(rng.uniform(-1, 1, (50, 3)), requires_grad=True)
    _, var = sgpr_predict(slow, q)
    var.sum().backward()
    assert q.grad is not None and torch.isfinite(q.grad).all()


def naive_farthest_points(X: np.ndarray, m: int, seed: int) -> np.ndarray:
    """Farthest-point sampling on a full SciPy distance matrix (the same seeded start)."""
    D = cdist(X, X)
    idx = [int(np.random.default_rng(seed).integers(len(X)))]
    d = D[idx[0]].copy()
    for _ in range(m - 1):
        idx.append(int(np.argmax(d)))
        d = np.minimum(d, D[idx[-1]])
    return X[idx]


def test_farthest_points_match_a_distance_matrix_reference():
    X = np.random.default_rng(5).normal(size=(1500, 3)) * [1.0, 0.5, 0.2]
    np.testing.assert_array_equal(farthest_points(X, 80, seed=3), naive_farthest_points(X, 80, 3))


def test_farthest_points_break_ties_as_the_reference():
    """An integer grid: exact distances, many ties, points exactly on the search radius."""
    g = np.arange(8.0)
    X = np.stack(np.meshgrid(g, g, g[:4], indexing="ij"), -1).reshape(-1, 3)
    np.testing.assert_array_equal(farthest_points(X, 60, seed=1), naive_farthest_points(X, 60, 1))
