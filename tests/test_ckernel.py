"""The compiled Matérn-3/2 × sparse covariance against the torch formula and the reference."""

import platform
import sys

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gpmap3d import ckernel, config
from gpmap3d.kernels import Grid, Matern32, Product, Sparse, make_kernel

from .reference import kernel_matrix

needs_ckernel = pytest.mark.skipif(not ckernel.available(), reason="compiled kernel not built")


def theta(hp):
    return {k: torch.tensor(v, dtype=torch.float64) for k, v in hp.items()}


def both(k, xa, xb, th):
    fast = k(xa, xb, th)
    with config.override(compiled_kernel=False):
        slow = k(xa, xb, th)
    return fast, slow


def test_extension_is_built_where_it_can_be():
    # A silent build failure would leave every other test here skipped.
    x86_linux = sys.platform == "linux" and platform.machine() == "x86_64"
    if not (x86_linux and torch.backends.cpu.get_cpu_capability() in ("AVX2", "AVX512")):
        pytest.skip("the extension targets x86-64 Linux with AVX2")
    assert ckernel._ckernel is not None
    assert ckernel.available()


def test_loading_it_keeps_subnormal_numbers():
    # Linking with -ffast-math would switch the process to flush-to-zero arithmetic.
    tiny = np.float64(1e-310)
    assert tiny * 1.0 != 0.0
    assert float(torch.tensor(1e-310, dtype=torch.float64) * 1.0) != 0.0


@needs_ckernel
@settings(max_examples=40, deadline=None)
@given(
    sigma_f=st.floats(1e-3, 10.0),
    ell_m=st.floats(1e-3, 10.0),
    ell_s=st.floats(1e-3, 10.0),
    scale=st.floats(1e-3, 20.0),
    seed=st.integers(0, 2**16),
)
def test_grid_and_pairs_match_torch(sigma_f, ell_m, ell_s, scale, seed):
    rng = np.random.default_rng(seed)
    hp = dict(sigma_f=sigma_f, ell_m=ell_m, ell_s=ell_s, noise_std=0.01)
    th = theta(hp)
    X = torch.as_tensor(rng.uniform(-scale, scale, (3, 17, 3)))
    axes = tuple(torch.as_tensor(np.sort(rng.uniform(-scale, scale, m))) for m in (4, 3, 5))
    k = make_kernel("matern32*sparse")
    atol = 4e-15 * sigma_f**2
    for xb in (Grid(axes), X, X[:1, :9]):
        fast, slow = both(k, X, xb, th)
        np.testing.assert_allclose(fast.numpy(), slow.numpy(), rtol=1e-12, atol=atol)
        # beyond the support both are exactly 0 (inside, a tiny ℓ_m may underflow either)
        pts = xb.points if isinstance(xb, Grid) else xb
        outside = torch.cdist(X, pts.expand(X.shape[0], -1, -1)) >= 1.0001 * ell_s
        assert not fast[outside].any() and not slow[outside].any()


@needs_ckernel
def test_matches_the_reference_formula(rng):
    hp = dict(sigma_f=0.011, ell_m=0.0379, ell_s=0.0893, noise_std=9.68e-5)
    A, B = rng.uniform(-0.1, 0.1, (40, 3)), rng.uniform(-0.1, 0.1, (25, 3))
    for spec in ("matern32*sparse", "sparse*matern32"):
        got = make_kernel(spec)(torch.as_tensor(A), torch.as_tensor(B), theta(hp)).numpy()
        want = kernel_matrix("matern32*sparse", A, B, hp)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=4e-15 * hp["sigma_f"] ** 2)


def test_fits_only_the_compiled_case():
    th = theta(dict(sigma_f=1.0, ell_m=1.0, ell_s=1.0, noise_std=0.1))
    X = torch.zeros(2, 3, 3, dtype=torch.float64)
    k = Matern32() * Sparse()
    assert ckernel.fits(k, X, X, th) == ckernel.available()
    assert not ckernel.fits(make_kernel("se*sparse"), X, X, th)
    assert not ckernel.fits(make_kernel("matern32"), X, X, th)
    assert not ckernel.fits(k, X.float(), X.float(), th)
    assert not ckernel.fits(k, X.requires_grad_(), X, th)

    class MyMatern(Matern32):
        pass

    assert not ckernel.fits(Product(MyMatern(), Sparse()), X.detach(), X.detach(), th)
    with config.override(compiled_kernel=False):
        assert not ckernel.fits(k, X.detach(), X.detach(), th)


def test_gradients_still_flow_through_torch():
    th = {k: v.requires_grad_() for k, v in theta(dict(sigma_f=1.0, ell_m=1.0, ell_s=2.0)).items()}
    X = torch.rand(5, 3, dtype=torch.float64)
    make_kernel("matern32*sparse")(X, X, th).sum().backward()
    assert th["ell_m"].grad is not None and th["ell_s"].grad is not None


def test_fits_exactly_one_of_each_factor():
    th = theta(dict(sigma_f=1.0, ell_m=1.0, ell_s=1.0, noise_std=0.1))
    X = torch.zeros(2, 3, 3, dtype=torch.float64)
    assert not ckernel.fits(Product(Matern32(), Sparse(), Sparse()), X, X, th)
    assert not ckernel.fits(Product(Matern32(), Matern32()), X, X, th)
