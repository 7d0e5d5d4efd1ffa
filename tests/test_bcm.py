"""The BCM information states behind one interface, against NumPy closed forms."""

import numpy as np
import pytest
import torch

from gpmap3d.bcm import STATES, BlockState, CellState, new_state
from gpmap3d.kernels import make_kernel

from .reference import kernel_matrix

HP = dict(sigma_f=0.1, ell_m=0.02, ell_s=0.05, noise_std=1e-3)
SPEC = "matern32*sparse"
RES = 0.005


def fuse(state, rows, increments):
    """Add every batch of ``increments`` to ``rows`` of ``state`` (as BlockMap.apply does)."""
    for blocks, a, b in increments:
        state.add(rows[blocks], a, b)


def prior_args():
    """Kernel, theta and the (8, 3) cell offsets of a 2×2×2-cell block."""
    theta = {k: torch.tensor(v, dtype=torch.float64) for k, v in HP.items()}
    r = (np.arange(2) + 0.5) * RES
    offsets = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    return make_kernel(SPEC), theta, torch.as_tensor(offsets), HP["sigma_f"] ** 2


@pytest.mark.parametrize("kind", sorted(STATES))
def test_contract_prior_round_trip_take(kind, rng):
    """Every state: new rows hold the prior; to_arrays/append_arrays and take are exact."""
    kernel, theta, offsets, k0 = prior_args()
    s = new_state(kind, kernel, theta, offsets, k0)
    assert type(s) is STATES[kind] and s.kind == kind and len(s) == 0
    s.extend(3)
    mean, var = s.mean_var(np.arange(3))
    np.testing.assert_array_equal(mean.numpy(), 0.0)
    np.testing.assert_allclose(var.numpy(), k0, rtol=1e-12)
    # Fuse something into rows 0 and 2 (two items share row 2 in the block state).
    Q = offsets.shape[0]
    if kind == "cell":
        a, b = rng.normal(size=(2, Q)), rng.uniform(1.0, 5.0, (2, Q)) / k0
        batches = [(np.array([0, 1]), torch.as_tensor(a), torch.as_tensor(b))]
    else:
        a, b = rng.normal(size=(3, Q, 4)), rng.normal(size=(3, Q))
        batches = [(np.array([0, 1, 1]), torch.as_tensor(a), torch.as_tensor(b))]
    fuse(s, np.array([0, 2]), batches)
    arrays = s.to_arrays()
    assert {k: v.shape for k, v in arrays.items()} == type(s).array_shapes(3, Q)
    back = new_state(kind, kernel, theta, offsets, k0)
    back.append_arrays(arrays)
    for k, v in back.to_arrays().items():
        np.testing.assert_array_equal(v, arrays[k])
    want = [t.numpy() for t in s.mean_var(np.arange(3))]
    # A loaded block state recomputes every posterior, even at the prior: round-off only.
    for got, ref in zip(back.mean_var(np.arange(3)), want, strict=True):
        np.testing.assert_allclose(got.numpy(), ref, rtol=1e-12, atol=1e-18)
    t = s.take(np.array([2, 0]))
    for got, ref in zip(t.mean_var(np.arange(2)), want, strict=True):
        np.testing.assert_array_equal(got.numpy(), ref[[2, 0]])
    np.testing.assert_array_equal(
        s.cell_mean_var(np.array([2, 0]), np.array([5, 1]))[0].numpy(), want[0][[2, 0], [5, 1]]
    )
    assert s.nbytes > 0 and s.refresh() == 0  # nothing left deferred after the queries
    # put() and truncate() undo a change exactly (the rollback of BlockMap.apply).
    saved = s.take(np.array([2]))
    s.extend(2)
    fuse(s, np.array([2, 3]), batches)
    s.put(np.array([2]), saved)
    s.truncate(3)
    assert len(s) == 3
    for k, v in s.to_arrays().items():
        np.testing.assert_array_equal(v, arrays[k])
    for got, ref in zip(s.mean_var(np.arange(3)), want, strict=True):
        np.testing.assert_array_equal(got.numpy(), ref)
    s.extend(1)  # a row appended after a truncation starts at the prior again
    np.testing.assert_array_equal(s.mean_var(np.array([3]))[0].numpy(), 0.0)
    np.testing.assert_allclose(s.mean_var(np.array([3]))[1].numpy(), k0, rtol=1e-12)


def test_cell_fusion_equals_eqs_21_22(rng):
    """Per-cell BCM: mean = Σ μ/σ² / λ, var = 1/λ with λ = λ0 + Σ (1/σ² − λ0)."""
    kernel, theta, offsets, k0 = prior_args()
    s = CellState.at_prior(kernel, theta, offsets, k0)
    s.extend(2)
    Q, lam0 = offsets.shape[0], 1 / k0
    mus, s2s = rng.normal(0, 0.01, (3, Q)), rng.uniform(0.1, 0.9, (3, Q)) * k0
    for mu, s2 in zip(mus, s2s, strict=True):  # three experts on block 1, one scan each
        inc = [
            (np.array([0]), torch.as_tensor(mu / s2)[None], torch.as_tensor(1 / s2 - lam0)[None])
        ]
        fuse(s, np.array([1]), inc)
    lam = lam0 + (1 / s2s - lam0).sum(0)
    mean, var = s.mean_var(np.array([1, 0]))
    np.testing.assert_allclose(mean[0].numpy(), (mus / s2s).sum(0) / lam, rtol=1e-12)
    np.testing.assert_allclose(var[0].numpy(), 1 / lam, rtol=1e-12)
    np.testing.assert_array_equal(mean[1].numpy(), 0.0)  # block 0 untouched


def test_block_fusion_equals_whitened_closed_form(rng):
    """Per-block BCM in the whitened basis: Λ̃ = I + Σ Ut Utᵀ, ξ̃ = Σ ξ_w; the posterior is
    mean = L0 Λ̃⁻¹ ξ̃, var = diag(L0 Λ̃⁻¹ L0ᵀ), and Λ = L0⁻ᵀ Λ̃ L0⁻¹ in the cell basis."""
    kernel, theta, offsets, k0 = prior_args()
    s = BlockState.at_prior(kernel, theta, offsets, k0)
    s.extend(2)
    Q = offsets.shape[0]
    Ut, xi_w = rng.normal(0, 0.5, (3, Q, 5)), rng.normal(0, 0.1, (3, Q))
    fuse(s, np.array([7, 1]), [(np.array([1, 1, 1]), torch.as_tensor(Ut), torch.as_tensor(xi_w))])
    assert s.n_stale == 1
    L0 = np.linalg.cholesky(kernel_matrix(SPEC, offsets.numpy(), offsets.numpy(), HP))
    lam_w = np.eye(Q) + sum(u @ u.T for u in Ut)
    cov = L0 @ np.linalg.solve(lam_w, L0.T)
    mean, var = s.mean_var(np.array([1]))
    np.testing.assert_allclose(mean[0].numpy(), L0 @ np.linalg.solve(lam_w, xi_w.sum(0)), 1e-10)
    np.testing.assert_allclose(var[0].numpy(), np.minimum(np.diag(cov), k0), rtol=1e-10)
    xi, lam = s.information(np.array([1]))
    L0_inv = np.linalg.inv(L0)
    np.testing.assert_allclose(lam[0].numpy(), L0_inv.T @ lam_w @ L0_inv, rtol=1e-8)
    np.testing.assert_allclose(xi[0].numpy(), L0_inv.T @ xi_w.sum(0), rtol=1e-8)
    assert s.n_stale == 0
