"""Other precisions and devices give the float64 CPU answer within stated tolerances."""

import numpy as np
import pytest
import torch

from gpmap3d import GPMap, InputError

from .conftest import BS, HP, RES


def test_float32_close_to_float64(small_scans):
    """float32 is a speed option with a bounded error that grows with the points per GP.

    Measured on these scans (3 × 24² rays, 4 mm cells): max |Δmean| 2.2 µm, variance
    relative error 0.15% at most and 0.016% at the 99th percentile; the bounds below
    leave a 4-6× margin. On the full demo (``gpmap3d demo`` defaults: 6 × 80² rays, 2 mm
    cells, whole extended blocks) the same comparison of ``cells()`` gives max |Δmean|
    0.36 mm (0.14 mm at the 99th percentile) and a variance error of 1.8% at the 99th
    percentile (35% in the worst cell), from::

        scans = synthetic.demo_scans(n_scans=6, n_rays=(80, 80), noise_std=2e-4, seed=0)
        a, b = (GPMap(max_points_per_gp=None, dtype=d) for d in ("float64", "float32"))
        for p, o in scans:
            a.update(p, o), b.update(p, o)
        ca, cb = a.cells(), b.cells()
        np.abs(ca.mean - cb.mean).max(), np.percentile(np.abs(cb.var / ca.var - 1), 99)
    """
    a = GPMap(RES, BS, dtype="float64", hyperparameters=HP)
    b = GPMap(RES, BS, hyperparameters=HP, dtype="float32")
    for p, o in small_scans:
        a.update(p, o)
        b.update(p, o)
    ca, cb = a.cells(), b.cells()
    np.testing.assert_array_equal(ca.xyz, cb.xyz)
    rel_var = np.abs(cb.var / ca.var - 1)
    assert np.abs(ca.mean - cb.mean).max() < 1e-5  # 10 µm
    assert rel_var.max() < 0.01
    assert np.percentile(rel_var, 99) < 1e-3
    # Not equal either: the computation really ran in float32.
    assert np.abs(ca.mean - cb.mean).max() > 1e-8


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")
def test_cuda_equals_cpu(small_scans):
    for update in ("cell", "block"):
        a = GPMap(RES, BS, hyperparameters=HP, update=update)
        b = GPMap(RES, BS, hyperparameters=HP, update=update, device="cuda")
        for p, o in small_scans:
            a.update(p, o)
            b.update(p, o)
        ca, cb = a.cells(), b.cells()
        np.testing.assert_allclose(cb.mean, ca.mean, rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(cb.var, ca.var, rtol=1e-8)


@pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA is present")
def test_cuda_requested_without_device():
    with pytest.raises(InputError, match="no CUDA device"):
        GPMap(device="cuda")
