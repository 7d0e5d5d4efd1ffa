"""The compiled Matérn-3/2 × sparse covariance: numbers, dispatch, input checks, availability."""

import platform
import runpy
import types
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gpmap3d import ckernel, config, kernels
from gpmap3d.kernels import Grid, Matern32, Product, Sparse, make_kernel

from .reference import kernel_matrix

SETUP_PY = Path(__file__).resolve().parents[1] / "setup.py"
needs_ckernel = pytest.mark.skipif(not ckernel.available(), reason="compiled kernel not built")
HP = dict(sigma_f=0.011, ell_m=0.0379, ell_s=0.0893, noise_std=9.68e-5)


def theta(hp):
    return {k: torch.tensor(v, dtype=torch.float64) for k, v in hp.items()}


def both(k, xa, xb, th):
    fast = k(xa, xb, th)
    with config.override(compiled_kernel=False):
        slow = k(xa, xb, th)
    return fast, slow


def cpu_flags() -> set[str]:
    """The CPU's feature flags from /proc/cpuinfo (empty where there is none)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    line = next((ln for ln in text.splitlines() if ln.startswith("flags")), "")
    return set(line.partition(":")[2].split())


def setup_ext_modules(monkeypatch, system: str, machine: str) -> list:
    """The ``ext_modules`` that setup.py hands to setuptools on ``system``/``machine``."""
    calls = []
    monkeypatch.setattr("setuptools.setup", lambda **kw: calls.append(kw))
    monkeypatch.setattr(platform, "system", lambda: system)
    monkeypatch.setattr(platform, "machine", lambda: machine)
    runpy.run_path(str(SETUP_PY), run_name="__main__")
    (kw,) = calls
    return kw["ext_modules"]


# --- where it is built and where it runs ---------------------------------------------


@pytest.mark.parametrize(
    ("system", "machine", "built"),
    [
        ("Linux", "x86_64", True),
        ("Linux", "aarch64", False),
        ("Darwin", "x86_64", False),
        ("Darwin", "arm64", False),
        ("Windows", "AMD64", False),
    ],
)
def test_setup_builds_the_extension_only_on_x86_64_linux(monkeypatch, system, machine, built):
    mods = setup_ext_modules(monkeypatch, system, machine)
    assert [m.name for m in mods] == (["gpmap3d._ckernel"] if built else [])
    if built:  # AVX2/FMA are enabled inside the C file, so the module loads on any x86-64
        assert not any("avx" in a or "fma" in a for a in mods[0].extra_compile_args)


def test_extension_is_built_and_available_where_it_can_be():
    # A silent build failure would leave the compiled tests here skipped.
    if not (platform.system() == "Linux" and platform.machine() == "x86_64"):
        pytest.skip("the extension is built on x86-64 Linux only")
    assert ckernel._ckernel is not None, "setup.py did not build gpmap3d._ckernel"
    has_simd = {"avx2", "fma"} <= cpu_flags()
    assert ckernel._ckernel.cpu_supported() == has_simd
    assert ckernel.available() == has_simd
    assert kernels.covariance_backend() == ("compiled" if has_simd else "torch")


@pytest.mark.parametrize(
    "module",
    [None, types.SimpleNamespace(cpu_supported=lambda: False)],
    ids=["not built", "cpu without avx2/fma"],
)
def test_torch_runs_where_the_extension_cannot(monkeypatch, rng, module):
    def boom(*args, **kwargs):
        raise AssertionError("the compiled kernel was called")

    monkeypatch.setattr(ckernel, "_ckernel", module)
    monkeypatch.setattr(ckernel, "pair_covariance", boom)
    monkeypatch.setattr(ckernel, "grid_covariance", boom)
    assert not ckernel.available()
    assert kernels.covariance_backend() == "torch"
    A, B = rng.uniform(-0.1, 0.1, (30, 3)), rng.uniform(-0.1, 0.1, (20, 3))
    got = make_kernel("matern32*sparse")(torch.as_tensor(A), torch.as_tensor(B), theta(HP))
    want = kernel_matrix("matern32*sparse", A, B, HP)
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-12, atol=4e-15 * HP["sigma_f"] ** 2)


def test_calling_an_unbuilt_extension_raises(monkeypatch):
    monkeypatch.setattr(ckernel, "_ckernel", None)
    x = torch.zeros(1, 2, 3, dtype=torch.float64)
    with pytest.raises(RuntimeError, match="not built"):
        ckernel.pair_covariance(x, x.transpose(1, 2).contiguous(), sigma_f=1, ell_m=1, ell_s=1)


def test_the_switch_turns_it_off(monkeypatch):
    calls = []
    real = ckernel.pair_covariance
    monkeypatch.setattr(
        ckernel, "pair_covariance", lambda *a, **kw: calls.append(1) or real(*a, **kw)
    )
    X = torch.rand(2, 4, 3, dtype=torch.float64)
    k = make_kernel("matern32*sparse")
    with config.override(compiled_kernel=False):
        assert kernels.covariance_backend() == "torch"
        k(X, X, theta(HP))
    assert calls == []
    k(X, X, theta(HP))
    assert calls == ([1] if ckernel.available() else [])


def test_loading_it_keeps_subnormal_numbers():
    # Linking with -ffast-math would switch the process to flush-to-zero arithmetic.
    tiny = np.float64(1e-310)
    assert tiny * 1.0 != 0.0
    assert float(torch.tensor(1e-310, dtype=torch.float64) * 1.0) != 0.0


# --- the numbers ----------------------------------------------------------------------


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
    A, B = rng.uniform(-0.1, 0.1, (40, 3)), rng.uniform(-0.1, 0.1, (25, 3))
    for spec in ("matern32*sparse", "sparse*matern32"):
        got = make_kernel(spec)(torch.as_tensor(A), torch.as_tensor(B), theta(HP)).numpy()
        want = kernel_matrix("matern32*sparse", A, B, HP)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=4e-15 * HP["sigma_f"] ** 2)


@needs_ckernel
def test_leaf_functions_match_the_reference(rng):
    A, B = rng.uniform(-0.1, 0.1, (2, 6, 3)), rng.uniform(-0.1, 0.1, (2, 5, 3))
    params = {k: HP[k] for k in ("sigma_f", "ell_m", "ell_s")}
    bt = torch.as_tensor(B).transpose(1, 2).contiguous()
    got = ckernel.pair_covariance(torch.as_tensor(A), bt, **params).numpy()
    for b in range(2):
        want = kernel_matrix("matern32*sparse", A[b], B[b], HP)
        np.testing.assert_allclose(got[b], want, rtol=1e-12, atol=4e-15 * HP["sigma_f"] ** 2)
    axes = tuple(torch.as_tensor(np.sort(rng.uniform(-0.1, 0.1, m))) for m in (2, 3, 4))
    got = ckernel.grid_covariance(torch.as_tensor(A[0]), axes, **params).numpy()
    want = kernel_matrix("matern32*sparse", A[0], Grid(axes).points.numpy(), HP)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=4e-15 * HP["sigma_f"] ** 2)


# --- checks before pointers go to C ----------------------------------------------------

P = dict(sigma_f=1.0, ell_m=1.0, ell_s=1.0)
A0 = torch.zeros(2, 4, 3, dtype=torch.float64)
BT0 = torch.zeros(2, 3, 5, dtype=torch.float64)


@needs_ckernel
def test_float32_matches_the_float64_reference(rng):
    """The float32 code: the reference formula to float32 precision (a few ulp of the
    largest value), in both layouts."""
    A, B = rng.uniform(-0.1, 0.1, (3, 40, 3)), rng.uniform(-0.1, 0.1, (3, 30, 3))
    params = {k: HP[k] for k in ("sigma_f", "ell_m", "ell_s")}
    bt = torch.as_tensor(B, dtype=torch.float32).transpose(1, 2).contiguous()
    got = ckernel.pair_covariance(torch.as_tensor(A, dtype=torch.float32), bt, **params)
    assert got.dtype == torch.float32
    tol = 4 * np.finfo(np.float32).eps * HP["sigma_f"] ** 2
    for b in range(3):
        # The reference at the float32-rounded points: the kernel, not the rounding of x.
        a32, b32 = (np.float32(v[b]).astype(np.float64) for v in (A, B))
        want = kernel_matrix("matern32*sparse", a32, b32, HP)
        np.testing.assert_allclose(got[b].numpy(), want, rtol=1e-5, atol=tol)
    axes = tuple(
        torch.as_tensor(np.sort(rng.uniform(-0.1, 0.1, m)), dtype=torch.float32) for m in (5, 6, 7)
    )
    got = ckernel.grid_covariance(torch.as_tensor(A[0], dtype=torch.float32), axes, **params)
    grid = Grid(tuple(ax.double() for ax in axes)).points.numpy()
    want = kernel_matrix("matern32*sparse", np.float32(A[0]).astype(np.float64), grid, HP)
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-5, atol=tol)


@pytest.mark.parametrize(
    ("a", "bt", "params", "match"),
    [
        (A0.half(), BT0, P, "`a` has dtype torch.float16 .needs torch.float64 or torch.float32"),
        (A0, BT0.float(), P, "`bt` has dtype torch.float32 .needs torch.float64, as the first"),
        (A0.float(), BT0, P, "`bt` has dtype torch.float64 .needs torch.float32"),
        (A0.transpose(0, 1), BT0, P, "`a` has non-contiguous memory$"),
        (A0, torch.zeros(2, 5, 3, dtype=torch.float64).transpose(1, 2), P, "non-contiguous"),
        (A0[:, :, :2].contiguous(), BT0, P, r"`a` has shape \(2, 4, 2\) \(needs \(\?, \?, 3\)\)"),
        (A0, BT0[:1].contiguous(), P, r"`bt` has shape \(1, 3, 5\) \(needs \(2, 3, \?\)\)"),
        (A0[0], BT0, P, "needs"),
        (A0.clone().requires_grad_(), BT0, P, "requires_grad"),
        (A0.numpy(), BT0, P, "must be a torch tensor"),
        (A0, BT0, {**P, "ell_m": 0.0}, "`ell_m` must be a positive finite"),
        (A0, BT0, {**P, "ell_s": float("inf")}, "`ell_s` must be a positive finite"),
        (A0, BT0, {**P, "sigma_f": float("nan")}, "`sigma_f` must be a finite"),
    ],
)
def test_pair_covariance_checks_its_inputs(a, bt, params, match):
    with pytest.raises(ValueError, match=match):
        ckernel.pair_covariance(a, bt, **params)


@pytest.mark.parametrize(
    ("x", "axes", "match"),
    [
        (A0[0].half(), (A0[0, :, 0].contiguous(),) * 3, "`x` has dtype"),
        (A0[0].float(), (A0[0, :, 0].contiguous(),) * 3, r"`axes\[x\]` has dtype torch.float64"),
        (A0[0], (A0[0, :, 0],) * 3, r"`axes\[x\]` has non-contiguous"),
        (A0[0], (A0[0, :, 0].contiguous(),) * 2, "three axes"),
        (A0[0], (A0[0].contiguous(),) * 3, r"`axes\[x\]` has shape \(4, 3\) \(needs \(\?\)\)"),
        (A0, (A0[0, :, 0].contiguous(),) * 3, r"`x` has shape \(2, 4, 3\)"),
    ],
)
def test_grid_covariance_checks_its_inputs(x, axes, match):
    with pytest.raises(ValueError, match=match):
        ckernel.grid_covariance(x, axes, **P)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_a_cuda_tensor_is_refused():
    with pytest.raises(ValueError, match="device cuda"):
        ckernel.pair_covariance(A0.cuda(), BT0, **P)


# --- dispatch in gpmap3d.kernels -------------------------------------------------------


def test_only_the_compiled_case_is_dispatched():
    th = theta(dict(sigma_f=1.0, ell_m=1.0, ell_s=1.0, noise_std=0.1))
    X = torch.zeros(2, 3, 3, dtype=torch.float64)
    k = Matern32() * Sparse()

    def dispatched(kernel, xa=X, xb=X, th=th):
        return kernels.fused_covariance(kernel, xa, xb, th) is not None

    assert dispatched(k) == ckernel.available()
    assert dispatched(Sparse() * Matern32()) == ckernel.available()
    assert dispatched(k, X, Grid((X[0, :, 0],) * 3)) == ckernel.available()
    assert not dispatched(make_kernel("se*sparse"))
    assert not dispatched(make_kernel("matern32"))
    assert not dispatched(Product(Matern32(), Sparse(), Sparse()))
    assert not dispatched(Product(Matern32(), Matern32()))
    assert dispatched(k, X.float(), X.float(), {n: v.float() for n, v in th.items()}) == (
        ckernel.available()
    )
    assert not dispatched(k, X.float(), X.float())  # float64 hyperparameters: mixed
    assert not dispatched(k, X.half(), X.half(), {n: v.half() for n, v in th.items()})
    assert not dispatched(k, X.clone().requires_grad_())
    assert not dispatched(k, th={**th, "ell_m": 1.0})  # a float, not a tensor
    assert not dispatched(k, th={**th, "ell_s": th["ell_s"].clone().requires_grad_()})

    class MyMatern(Matern32):
        pass

    assert not dispatched(Product(MyMatern(), Sparse()))
    with config.override(compiled_kernel=False):
        assert not dispatched(k)


def test_gradients_still_flow_through_torch():
    th = {k: v.requires_grad_() for k, v in theta(dict(sigma_f=1.0, ell_m=1.0, ell_s=2.0)).items()}
    X = torch.rand(5, 3, dtype=torch.float64)
    make_kernel("matern32*sparse")(X, X, th).sum().backward()
    assert th["ell_m"].grad is not None and th["ell_s"].grad is not None


@needs_ckernel
def test_broadcast_batches_and_empty_sets(rng):
    th = theta(HP)
    k = make_kernel("matern32*sparse")
    X = torch.as_tensor(rng.uniform(-0.1, 0.1, (3, 1, 6, 3)))
    Y = torch.as_tensor(rng.uniform(-0.1, 0.1, (4, 5, 3)))
    for xa, xb in ((X, Y), (X[..., :0, :], Y), (X, Y[:, :0]), (X[:0], Y)):
        fast, slow = both(k, xa, xb, th)
        assert fast.shape == slow.shape
        np.testing.assert_allclose(fast.numpy(), slow.numpy(), rtol=1e-12, atol=1e-19)
