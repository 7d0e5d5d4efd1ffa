import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gpmap3d import InputError, kernels
from gpmap3d.kernels import Hyperparameters, make_kernel

from .reference import corr, kernel_matrix

HP = dict(sigma_f=0.3, ell_m=0.7, ell_s=1.3, noise_std=0.01)
SPECS = ["matern32", "matern52", "se", "sparse", "thinplate", "matern32*sparse", "se*sparse"]


def theta(hp=HP):
    return {k: torch.tensor(v, dtype=torch.float64) for k, v in hp.items()}


@pytest.mark.parametrize("spec", SPECS)
def test_kernel_matches_formula(spec, rng):
    A, B = rng.uniform(-1, 1, (30, 3)), rng.uniform(-1, 1, (20, 3))
    k = make_kernel(spec)
    got = k(torch.as_tensor(A), torch.as_tensor(B), theta()).numpy()
    np.testing.assert_allclose(got, kernel_matrix(spec, A, B, HP), rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("spec", SPECS)
def test_kernel_batched_equals_loop(spec, rng):
    A, B = rng.uniform(-1, 1, (4, 7, 3)), rng.uniform(-1, 1, (4, 5, 3))
    k = make_kernel(spec)
    batched = k(torch.as_tensor(A), torch.as_tensor(B), theta()).numpy()
    for i in range(4):
        np.testing.assert_allclose(
            batched[i], kernel_matrix(spec, A[i], B[i], HP), rtol=1e-12, atol=1e-15
        )


def test_sparse_kernel_exactly_zero_beyond_support():
    r = torch.linspace(1.3, 5.0, 200, dtype=torch.float64)  # r >= ell_s
    c = kernels.Sparse().correlation(r, theta())
    assert torch.all(c == 0.0)
    inside = kernels.Sparse().correlation(torch.tensor([0.0, 0.5, 1.2999]), theta())
    assert inside[0] == 1.0 and torch.all(inside > 0)


@given(st.floats(0.0, 3.0))
@settings(max_examples=50, deadline=None)
def test_sparse_kernel_scalar_property(r):
    c = float(kernels.Sparse().correlation(torch.tensor(r, dtype=torch.float64), theta()))
    assert c == pytest.approx(float(corr("sparse", np.array([r]), HP)[0]), abs=1e-14)
    assert 0.0 <= c <= 1.0
    if r >= HP["ell_s"]:
        assert c == 0.0


@pytest.mark.parametrize("spec", ["matern32", "matern52", "se", "sparse", "matern32*sparse"])
def test_kernel_positive_semidefinite(spec, rng):
    X = rng.uniform(0, 2, (150, 3))
    K = kernel_matrix(spec, X, X, HP)
    got = make_kernel(spec)(torch.as_tensor(X), torch.as_tensor(X), theta()).numpy()
    w = np.linalg.eigvalsh(got)
    assert w.min() > -1e-10 * w.max()
    np.testing.assert_allclose(got, K, rtol=1e-13, atol=1e-15)


def test_thinplate_fixed_radius_and_truncation():
    k = kernels.ThinPlate(radius=2.0)
    assert k.uses == ()
    r = torch.tensor([0.0, 1.0, 2.0, 3.0], dtype=torch.float64)
    c = k.correlation(r, theta())
    np.testing.assert_allclose(c.numpy(), corr("thinplate", r.numpy(), HP, radius=2.0))
    assert c[-1] == 0.0 and c[0] == 1.0


def test_gradients_match_finite_differences(rng):
    A = torch.as_tensor(rng.uniform(-0.5, 0.5, (6, 3)))
    k = make_kernel("matern32*sparse")

    def f(sf, lm, ls):
        return k(A, A, {"sigma_f": sf, "ell_m": lm, "ell_s": ls})

    args = tuple(torch.tensor(v, dtype=torch.float64, requires_grad=True) for v in (0.3, 0.7, 1.3))
    assert torch.autograd.gradcheck(f, args)


def test_product_and_spec_strings():
    k = kernels.Matern32() * kernels.Sparse()
    assert isinstance(k, kernels.Product)
    assert k.spec == "matern32*sparse" and make_kernel(k.spec).spec == k.spec
    assert set(k.uses) == {"ell_m", "ell_s"}
    assert make_kernel("RBF").spec == "se"
    assert make_kernel("Matern * compact").spec == "matern32*sparse"
    with pytest.raises(InputError, match="unknown kernel 'gauss'"):
        make_kernel("matern32*gauss")
    with pytest.raises(InputError):
        make_kernel("")


def test_hyperparameters_validation():
    hp = Hyperparameters.from_any({"sigma_f": 1.0})
    assert hp.ell_m == Hyperparameters().ell_m
    with pytest.raises(InputError, match="sigma_f"):
        Hyperparameters(sigma_f=-1.0)
    with pytest.raises(InputError, match="unknown hyperparameters"):
        Hyperparameters.from_any({"sigma": 1.0})
    with pytest.raises(InputError, match="noise_std"):
        Hyperparameters.from_any({"noise_std": float("nan")})


@pytest.mark.parametrize("spec", SPECS)
def test_in_place_fast_path_equals_differentiable_path(spec, rng):
    A, B = rng.uniform(-1.5, 1.5, (3, 40, 3)), rng.uniform(-1.5, 1.5, (3, 30, 3))
    k = make_kernel(spec)
    th = theta()
    with torch.no_grad():
        fast = k(torch.as_tensor(A), torch.as_tensor(B), th)
    grad_th = {n: v.clone().requires_grad_(True) for n, v in th.items()}
    slow = k(torch.as_tensor(A), torch.as_tensor(B), grad_th).detach()
    np.testing.assert_allclose(fast.numpy(), slow.numpy(), rtol=1e-13, atol=1e-15)
    assert (
        torch.all(fast[torch.cdist(torch.as_tensor(A), torch.as_tensor(B)) >= 1.3] == 0)
        or "sparse" not in spec
    )


def test_structure_keys_fused_implementations_by_exact_factor_types():
    M, S = kernels.Matern32, kernels.Sparse
    assert kernels.structure(M() * S()) == kernels.structure(S() * M())
    assert kernels.structure(M()) == (M,)
    assert kernels.structure(kernels.Product(M(), S(), S())) != kernels.structure(M() * S())
    assert set(kernels.FUSED) == {kernels.structure(make_kernel("matern32*sparse"))}


def test_hyperparameters_live_in_their_own_module():
    from gpmap3d import hyperparameters

    assert Hyperparameters is hyperparameters.Hyperparameters
    assert kernels.HYPERPARAMETER_NAMES == ("sigma_f", "ell_m", "ell_s", "noise_std")
