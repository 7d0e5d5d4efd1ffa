"""The L-BFGS-B minimiser shared by map training and GPIS: named torch parameters,
log-transformed positives inside bounds, gradients by autograd."""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Callable

import numpy as np
import scipy.optimize
import torch

from .exceptions import ConvergenceWarning, InputError

__all__ = ["Minimum", "minimise"]


@dataclasses.dataclass(frozen=True)
class Minimum:
    """Result of :func:`minimise`: parameters (natural units), loss after each iteration."""

    params: dict
    history: list
    success: bool
    message: str


def minimise(
    loss: Callable[[dict[str, torch.Tensor]], torch.Tensor],
    init: dict[str, float | np.ndarray],
    *,
    positive: set[str] = frozenset(),
    bounds: dict | None = None,
    maxiter: int = 100,
    dtype: torch.dtype = torch.float64,
    device: str | torch.device = "cpu",
) -> Minimum:
    """Minimise a differentiable torch loss of named parameters with scipy's L-BFGS-B.

    Parameters named in ``positive`` are optimised as logarithms (positivity by
    construction), inside ``bounds[name] = (low, high)`` in natural units (default
    init/1000 .. init*1000); the others (e.g. inducing inputs, arrays) are unbounded
    unless ``bounds`` gives them an elementwise box.
    Gradients come from autograd. A warning (:class:`ConvergenceWarning`) is raised
    if the iteration limit is reached.

    Parameters
    ----------
    loss : callable
        ``loss(params) -> 0-d tensor`` with ``params`` a dict of tensors.
    init : dict
        Starting values (floats or arrays).
    """
    bounds = dict(bounds or {})
    names = list(init)
    shapes = {k: np.shape(init[k]) for k in names}
    sizes = {k: int(np.prod(shapes[k], dtype=int)) for k in names}
    z0, box = [], []
    for k in names:
        v = np.asarray(init[k], dtype=np.float64).reshape(-1)
        if k in positive:
            if np.any(v <= 0):
                raise InputError(f"the starting value of {k!r} must be positive")
            lo, hi = bounds.get(k, (float(v.min()) / 1e3, float(v.max()) * 1e3))
            if not 0 < lo < hi:
                raise InputError(f"bounds for {k!r} must satisfy 0 < low < high, got {(lo, hi)}")
            z0.append(np.clip(np.log(v), np.log(lo), np.log(hi)))
            box += [(np.log(lo), np.log(hi))] * sizes[k]
        else:
            lo, hi = bounds.get(k, (None, None))
            z0.append(v if lo is None else np.clip(v, lo, hi))
            box += [(lo, hi)] * sizes[k]
    z0 = np.concatenate(z0)

    def unpack(zt: torch.Tensor) -> dict[str, torch.Tensor]:
        out, i = {}, 0
        for k in names:
            part = zt[i : i + sizes[k]].reshape(shapes[k])
            out[k] = torch.exp(part) if k in positive else part
            i += sizes[k]
        return out

    def objective(z: np.ndarray) -> tuple[float, np.ndarray]:
        zt = torch.tensor(z, dtype=dtype, device=device, requires_grad=True)
        value = loss(unpack(zt))
        (grad,) = torch.autograd.grad(value, zt)
        return float(value.detach()), grad.cpu().numpy().astype(np.float64)

    history = [objective(z0)[0]]

    def callback(intermediate_result) -> None:
        history.append(float(intermediate_result.fun))

    res = scipy.optimize.minimize(
        objective,
        z0,
        jac=True,
        method="L-BFGS-B",
        bounds=box,
        callback=callback,
        options={"maxiter": maxiter},
    )
    if not res.success:
        warnings.warn(
            f"optimisation did not converge: {res.message}", ConvergenceWarning, stacklevel=3
        )
    with torch.no_grad():
        params = {
            k: v.cpu().numpy() for k, v in unpack(torch.as_tensor(res.x, dtype=dtype)).items()
        }
    params = {k: (float(v) if v.shape == () else v) for k, v in params.items()}
    return Minimum(params, history, bool(res.success), str(res.message))
