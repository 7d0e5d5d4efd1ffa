"""Sparse variational GP regression: Titsias' (2009) collapsed bound and its posterior.

With inducing inputs Z (m, 3), ``Kmm = Lm Lmᵀ``, ``A = Lm⁻¹ Kmn Λ^{-1/2}`` (Λ the
diagonal noise variances, one per point) and ``B = I + AAᵀ = LB LBᵀ``,

    L = log N(y | 0, Qnn + Λ) − ½ tr(Λ⁻¹ (Knn − Qnn)),        Qnn = Knm Kmm⁻¹ Kmn

(Gandler 2017, Eq. 2.35, here with per-point noise so that visual and tactile points
can have their own). The optimal q(u) gives the predictive mean ``K*m Lm⁻ᵀ LB⁻ᵀ c`` with
``c = LB⁻¹ A Λ^{-1/2} y`` and variance ``k** − |Lm⁻¹ Km*|² + |LB⁻¹ Lm⁻¹ Km*|²``.

We write this on the project's kernels and Cholesky ladder rather than use GPyTorch's
``InducingPointKernel``: GPyTorch lacks the compact and thin-plate kernels, and by
default it switches silently to iterative (CG / Lanczos) solvers above 800 points,
which this project does not allow. The tests check this code against GPyTorch's SGPR
and against the exact GP (Z = X).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import torch

from ..config import settings
from ..kernels import Kernel
from ..localgp import cholesky_jitter

__all__ = ["SGPRState", "cross_covariance", "sgpr_bound", "sgpr_predict"]


@dataclasses.dataclass
class SGPRState:
    """What prediction needs: Z, chol(Kmm), chol(B), c, the kernel and its hyperparameters."""

    Z: torch.Tensor
    Lm: torch.Tensor
    LB: torch.Tensor
    c: torch.Tensor
    w: torch.Tensor
    kernel: Kernel
    theta: Mapping[str, torch.Tensor]
    jitter: float


def sgpr_bound(
    X: torch.Tensor,
    y: torch.Tensor,
    noise_var: torch.Tensor,
    Z: torch.Tensor,
    kernel: Kernel,
    theta: Mapping[str, torch.Tensor],
) -> tuple[torch.Tensor, SGPRState]:
    """The collapsed evidence lower bound (a 0-d tensor) and the posterior state.

    Parameters
    ----------
    X : (n, 3) tensor
    y : (n,) tensor
    noise_var : (n,) tensor
        Noise variance of each point.
    Z : (m, 3) tensor
        Inducing inputs.
    kernel, theta
        Kernel and hyperparameters (``noise_std`` is not read: noise comes from ``noise_var``).
    """
    n = X.shape[0]
    Kmm = kernel(Z[None], Z[None], theta)[0]  # (m, m)
    Lm, jitter = cholesky_jitter(Kmm[None], what="inducing covariance")
    Lm = Lm[0]
    Kmn = kernel(Z[None], X[None], theta)[0]  # (m, n)
    sigma = torch.sqrt(noise_var)
    A = torch.linalg.solve_triangular(Lm, Kmn, upper=False) / sigma  # (m, n)
    B = A @ A.T + torch.eye(A.shape[0], dtype=A.dtype, device=A.device)
    LB, jitter_b = cholesky_jitter(B[None], what="SGPR B matrix")
    LB = LB[0]
    yw = y / sigma
    c = torch.linalg.solve_triangular(LB, (A @ yw)[:, None], upper=False)[:, 0]
    k_diag = kernel.variance(theta).expand(n)
    trace = (k_diag / noise_var).sum() - (A * A).sum()
    bound = (
        -0.5 * n * math.log(2 * math.pi)
        - torch.log(sigma).sum()
        - torch.log(torch.diagonal(LB)).sum()
        - 0.5 * (yw * yw).sum()
        + 0.5 * (c * c).sum()
        - 0.5 * trace
    )
    # Mean weights w = Lm⁻ᵀ LB⁻ᵀ c, so that the mean is one product K*m w.
    w = torch.linalg.solve_triangular(
        Lm.T, torch.linalg.solve_triangular(LB.T, c[:, None], upper=True), upper=True
    )[:, 0]
    state = SGPRState(Z, Lm, LB, c, w, kernel, theta, float(max(jitter.max(), jitter_b.max())))
    return bound, state


def cross_covariance(
    kernel: Kernel, Z: torch.Tensor, Xq: torch.Tensor, theta: Mapping[str, torch.Tensor]
) -> torch.Tensor:
    """k(Z, Xq) (m, Q) for prediction (no gradients), distances by one matrix product.

    For the stationary kernels (Matérn, SE) of a GPIS the inputs are normalised (within a
    few units of the origin), so ``r² = |z|² + |x|² − 2 z·x`` loses at most ~1e-15 of
    them; computing ``r`` that way (a GEMM) instead of from coordinate differences
    (``torch.cdist`` without matrix products) made the mesh's mean evaluations about
    twice as fast. Other kernels use their own evaluation.
    """
    from ..kernels import Matern32, Matern52, SquaredExponential

    if not isinstance(kernel, (Matern32, Matern52, SquaredExponential)) or torch.is_grad_enabled():
        return kernel(Z[None], Xq[None], theta)[0]
    r2 = torch.addmm(
        (Z * Z).sum(1)[:, None] + (Xq * Xq).sum(1)[None, :], Z, Xq.T, beta=1.0, alpha=-2.0
    )
    r = r2.clamp_(min=0.0).sqrt_()
    return kernel.correlation_(r, theta).mul_(theta["sigma_f"] ** 2)


def sgpr_predict(
    state: SGPRState, Xq: torch.Tensor, *, variance: bool = True
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Posterior mean (Q,) and variance (Q,) of the latent function at ``Xq`` (Q, 3).

    With ``variance=False`` only the mean is computed (O(m Q) instead of O(m² Q)) and
    None is returned for the variance.
    """
    Kmq = cross_covariance(state.kernel, state.Z, Xq, state.theta)  # (m, Q)
    mean = Kmq.T @ state.w
    if not variance:
        return mean, None
    # The variance by triangular solves, not by a precomputed Kmm⁻¹ − (Kmm + KΛ⁻¹K)⁻¹:
    # that form cancels digits of k** near the data, where the variance is smallest.
    t1 = torch.linalg.solve_triangular(state.Lm, Kmq, upper=False)
    t2 = torch.linalg.solve_triangular(state.LB, t1, upper=False)
    k0 = state.kernel.variance(state.theta)
    var = (k0 - (t1 * t1).sum(0) + (t2 * t2).sum(0)).clamp(settings.variance_floor * k0, k0)
    return mean, var
