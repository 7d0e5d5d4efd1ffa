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

Without gradients (the posterior of an untrained fit, and every prediction) the Matérn
and SE kernels are evaluated fused and cache-blocked (:func:`cross_covariance`,
:func:`kernel_mean`; the mean never stores k(Z, X*)), on the worker threads of
:mod:`gpmap3d.threads`, and ``AAᵀ`` is a symmetric rank-k update. The factorisations and
triangular solves are unchanged: ``B`` is still formed from ``A`` (from
``Lm⁻¹ (Kmn Λ⁻¹ Knm) Lm⁻ᵀ`` it was 0.2 CPU-s faster on the butter box but moved the
posterior variance by 4e-6 relative), and the variance keeps its two float64 solves.
``tests/test_gpis_fast.py`` checks the fast paths against closed forms and the
differentiable path.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping

import torch

from .. import threads
from ..config import settings
from ..kernels import Kernel
from ..localgp import cholesky_jitter, lower_solve

__all__ = ["BLOCK", "SGPRState", "cross_covariance", "kernel_mean", "sgpr_bound", "sgpr_predict"]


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
    Kmn = cross_covariance(kernel, Z, X, theta)  # (m, n)
    sigma = torch.sqrt(noise_var)
    A = torch.linalg.solve_triangular(Lm, Kmn / sigma, upper=False)  # (m, n)
    AAt = _gram(A)
    B = AAt + torch.eye(A.shape[0], dtype=A.dtype, device=A.device)
    LB, jitter_b = cholesky_jitter(B[None], what="SGPR B matrix")
    LB = LB[0]
    yw = y / sigma
    c = torch.linalg.solve_triangular(LB, (A @ yw)[:, None], upper=False)[:, 0]
    k_diag = kernel.variance(theta).expand(n)
    trace = (k_diag / noise_var).sum() - torch.diagonal(AAt).sum()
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


def _gram(A: torch.Tensor) -> torch.Tensor:
    """``A Aᵀ`` (m, m) of ``A`` (m, n).

    On the CPU without gradients by NumPy, whose ``a @ a.T`` is a symmetric rank-k update
    (half the products of torch's general one; measured 0.31 against 0.43 CPU-s for
    m = 1,000, n = 9,064 on the 2-core machine); the result is the same to rounding and
    exactly symmetric.
    """
    if A.device.type != "cpu" or (torch.is_grad_enabled() and A.requires_grad):
        return A @ A.T
    a = A.detach().numpy()
    return torch.from_numpy(a @ a.T)


#: Queries per block of the fused kernel evaluations: a block of ``BLOCK × m`` values
#: (1 MB for m = 1,000 in float32) stays in the cache through its element-wise passes.
#: Measured on the 2-core machine (1,000 inducing inputs, 90,000 queries, float32, one
#: thread): 0.45 CPU-s at 256, 0.58 at 1,024, 1.85 at 16,384 (the unfused formulas in
#: 16,384-query chunks: 2.37).
BLOCK = 256

#: Queries per work item of the pool (:func:`gpmap3d.threads.ordered`): each item runs
#: its blocks on one thread with one intra-op thread (blocks this small are slower when
#: every operator forks and joins an OpenMP team, above all on a shared machine).
SPAN = 4096


def _in_spans(n: int, fn: Callable[[int, int], None]) -> None:
    """``fn(i, j)`` for the query ranges ``[i, j)`` of :data:`SPAN`, on the worker threads.

    Each range writes its own rows of the output, so the result does not depend on the
    thread count.
    """
    spans = [(i, min(i + SPAN, n)) for i in range(0, n, SPAN)]
    with threads.intra_op(1):
        for _ in threads.ordered(lambda ij: fn(*ij), spans, threads.worker_count()):
            pass


def _fused(kernel: Kernel) -> bool:
    """Whether :func:`cross_covariance` and :func:`kernel_mean` evaluate ``kernel`` by
    blocks of distances from one matrix product: the Matérn and SE kernels, without
    gradients (the kernel's own in-place :meth:`~gpmap3d.kernels.Kernel.correlation_`
    then turns each block into correlations)."""
    from ..kernels import Matern32, Matern52, SquaredExponential

    return not torch.is_grad_enabled() and type(kernel) in (Matern32, Matern52, SquaredExponential)


class _Norms:
    """Inducing inputs and queries with their squared norms, for block distances."""

    def __init__(self, Z: torch.Tensor, Xq: torch.Tensor) -> None:
        self.Z, self.X = Z, Xq  # (m, 3), (Q, 3)
        self.zz = (Z * Z).sum(1)  # (m,)
        self.xx = (Xq * Xq).sum(1)  # (Q,)

    def r(self, i: int, j: int, out: torch.Tensor | None = None) -> torch.Tensor:
        """Distances (j − i, m) of queries ``i:j``: ``|x|² + |z|² − 2 x·z`` by one matrix
        product, clamped at 0, square-rooted in place."""
        base = self.xx[i:j, None] + self.zz[None, :]
        r2 = torch.addmm(base, self.X[i:j], self.Z.T, beta=1.0, alpha=-2.0, out=out)
        return r2.clamp_(min=0.0).sqrt_()


def cross_covariance(
    kernel: Kernel, Z: torch.Tensor, Xq: torch.Tensor, theta: Mapping[str, torch.Tensor]
) -> torch.Tensor:
    """k(Z, Xq) (m, Q) for prediction, as the transpose of a contiguous (Q, m) tensor.

    For the stationary kernels (Matérn, SE) of a GPIS without gradients, distances come
    from one matrix product, ``r² = |z|² + |x|² − 2 z·x``: the inputs are normalised
    (within a few units of the origin), so this loses at most ~1e-15 of them, and the
    kernels are smooth at ``r = 0`` (an error ``δ`` in ``r²`` changes the correlation by
    about ``δ``, not ``√δ``). The values are formed :data:`BLOCK` queries at a time, in
    the cache, by the kernel's own in-place ``correlation_``. Other kernels, or with
    gradients, use their own evaluation.
    """
    if not _fused(kernel):
        return kernel(Z[None], Xq[None], theta)[0]
    sc = _Norms(Z, Xq)
    out = torch.empty(len(Xq), len(Z), dtype=Z.dtype, device=Z.device)  # (Q, m)
    k0 = kernel.variance(theta)

    def rows(i: int, j: int) -> None:
        for a in range(i, j, BLOCK):
            b = min(a + BLOCK, j)
            kernel.correlation_(sc.r(a, b, out=out[a:b]), theta).mul_(k0)

    _in_spans(len(Xq), rows)
    return out.T


def kernel_mean(
    kernel: Kernel,
    Z: torch.Tensor,
    w: torch.Tensor,
    Xq: torch.Tensor,
    theta: Mapping[str, torch.Tensor],
) -> torch.Tensor:
    """``k(Xq, Z) @ w`` (Q,) without storing k(Xq, Z): the posterior mean's one product.

    Stationary kernels without gradients evaluate :data:`BLOCK` queries at a time (the
    block stays in the cache; σ_f² is folded into ``w``), as :func:`cross_covariance`.
    """
    if not _fused(kernel):
        return cross_covariance(kernel, Z, Xq, theta).T @ w
    sc = _Norms(Z, Xq)
    ws = w * kernel.variance(theta)
    mean = torch.empty(len(Xq), dtype=Z.dtype, device=Z.device)

    def rows(i: int, j: int) -> None:
        buf = torch.empty(min(BLOCK, j - i), len(Z), dtype=Z.dtype, device=Z.device)
        for a in range(i, j, BLOCK):
            b = min(a + BLOCK, j)
            block = kernel.correlation_(sc.r(a, b, out=buf[: b - a]), theta)
            torch.mv(block, ws, out=mean[a:b])

    _in_spans(len(Xq), rows)
    return mean


def _sum_of_squares(t: torch.Tensor) -> torch.Tensor:
    """``(t * t).sum(0)``, squaring ``t`` in place when no gradient needs it (no temporary)."""
    return (t * t if t.requires_grad else t.square_()).sum(0)


def sgpr_predict(
    state: SGPRState, Xq: torch.Tensor, *, variance: bool = True
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Posterior mean (Q,) and variance (Q,) of the latent function at ``Xq`` (Q, 3).

    With ``variance=False`` only the mean is computed (O(m Q) instead of O(m² Q)) and
    None is returned for the variance.
    """
    if not variance:
        return kernel_mean(state.kernel, state.Z, state.w, Xq, state.theta), None
    Kmq = cross_covariance(state.kernel, state.Z, Xq, state.theta)  # (m, Q)
    mean = Kmq.T @ state.w
    # The variance by triangular solves, not by a precomputed Kmm⁻¹ − (Kmm + KΛ⁻¹K)⁻¹:
    # that form cancels digits of k** near the data, where the variance is smallest.
    t1 = lower_solve(state.Lm, Kmq)
    t2 = lower_solve(state.LB, t1)
    k0 = state.kernel.variance(state.theta)
    var = (k0 - _sum_of_squares(t1) + _sum_of_squares(t2)).clamp(settings.variance_floor * k0, k0)
    return mean, var
