"""The GPIS posterior at query points, from either fitted state (SGPR or exact GP)."""

from __future__ import annotations

import numpy as np
import torch

from .. import localgp
from ..localgp import LocalGPs
from .sgpr import SGPRState, sgpr_predict

__all__ = ["predict_normalised"]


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
