"""The GPIS posterior at query points, from either fitted state (SGPR or exact GP)."""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from .. import localgp
from ..localgp import LocalGPs
from .sgpr import SGPRState, sgpr_predict

__all__ = ["lattice_state", "predict_normalised"]


def predict_normalised(
    state: SGPRState | LocalGPs, u: np.ndarray, *, variance: bool = True, chunk: int = 50_000
) -> tuple[np.ndarray, np.ndarray | None]:
    """Posterior mean (Q,) and variance (Q,) at normalised points ``u`` (Q, 3).

    Queries are evaluated ``chunk`` at a time (memory), in the state's dtype and on its
    device; the results are float64. With ``variance=False`` only the mean is computed
    (SGPR: O(m Q) instead of O(m² Q)) and None is returned for the variance.
    """
    ref = state.Z if isinstance(state, SGPRState) else state.X
    means, vars_ = [np.zeros(0)], [np.zeros(0)]
    with torch.no_grad():
        for i in range(0, len(u), chunk):
            q = torch.as_tensor(u[i : i + chunk], dtype=ref.dtype, device=ref.device)
            if isinstance(state, SGPRState):
                m, v = sgpr_predict(state, q, variance=variance)
            else:
                m, v = localgp.predict(state, q[None])
                m, v = m[0], v[0]
            means.append(m.cpu().numpy().astype(np.float64))
            if variance:
                vars_.append(v.cpu().numpy().astype(np.float64))
    return np.concatenate(means), (np.concatenate(vars_) if variance else None)


def lattice_state(state: SGPRState | LocalGPs) -> SGPRState | LocalGPs:
    """The state that evaluates the mesh lattice's **means**: SGPR in float32, else ``state``.

    The mean ``K*m w`` costs one kernel value per inducing input and query, and the mesh's
    lattice evaluations were most of a fit plus mesh (3,000 points, 1,000 inducing
    inputs: 4.8 of 10.7 CPU-seconds). In float32 they take half the time. Measured on the
    butter box (``tests/test_gpis_real.py`` checks it on a synthetic object): the mean
    differs from float64 by at most 4e-4 (median 3e-5) of the object radius, 1.5% of a
    default mesh cell, and the vertices move by less than 2% of a cell. With the fused,
    cache-blocked evaluation (:func:`~gpmap3d.gpis.sgpr.kernel_mean`) the float32 mean is
    closer still (butter box: at most 0.5% of a cell, against 1.1% for the unfused
    formulas); the meshes' vertices lie within 0.9-2.0% of a cell of the float64
    lattice's at the 99th percentile on four tuning objects (2.4-4.7% before). Only the
    mean is evaluated this way; variances (of the vertices and of :meth:`GPIS.predict`)
    stay in the fitted dtype, where their cancellation needs it.
    """
    from ..kernels import Matern32, Matern52, SquaredExponential

    stationary = isinstance(state, SGPRState) and isinstance(
        state.kernel, (Matern32, Matern52, SquaredExponential)
    )
    if not stationary or state.Z.dtype != torch.float64:
        return state
    f32 = torch.float32
    return dataclasses.replace(
        state,
        Z=state.Z.to(f32),
        w=state.w.to(f32),
        theta={k: (v.to(f32) if torch.is_tensor(v) else v) for k, v in state.theta.items()},
    )
