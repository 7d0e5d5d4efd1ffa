"""Other precisions and devices give the float64 CPU answer within stated tolerances."""

import numpy as np
import pytest
import torch

from gpmap3d import GPMap, InputError

from .conftest import BS, HP, RES


def test_float32_close_to_float64(small_scans):
    a = GPMap(RES, BS, hyperparameters=HP)
    b = GPMap(RES, BS, hyperparameters=HP, dtype="float32")
    for p, o in small_scans:
        a.update(p, o)
        b.update(p, o)
    ca, cb = a.cells(), b.cells()
    # float32 is a speed option with a bounded, not negligible, error at these condition numbers.
    assert np.abs(ca.mean - cb.mean).max() < 1e-3
    assert np.percentile(np.abs(cb.var / ca.var - 1), 99) < 0.05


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
