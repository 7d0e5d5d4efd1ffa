"""Batched exact local GPs: one engine for mapping, training and object surfaces.

A batch holds B independent GPs with up to n training points each. Smaller GPs are
padded with identity rows, zero cross-covariance and zero targets, which changes
nothing in the result (the padded rows are an independent unit-variance block).

Notation (Rasmussen & Williams 2006, Alg. 2.1; Kim & Kim 2014, Eqs. 6-9):
``X (B, n, 3)`` inputs, ``y (B, n)`` targets, ``Xq (Q, 3)`` or ``(B, Q, 3)`` test
inputs, ``Kn = K + σ_n² I``, ``L = chol(Kn)``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Mapping

import numpy as np
import torch

from . import ckernel
from .config import settings
from .exceptions import NumericalError
from .kernels import Grid, Kernel, covariance_backend, has_fused

__all__ = [
    "LocalGPs",
    "batch_plan",
    "cholesky_jitter",
    "fit",
    "log_marginal_likelihood",
    "lower_solve",
    "predict",
    "predict_bytes",
    "predict_covariance",
    "prior_factor",
    "variance_floor",
    "whitened_information",
]


#: Largest matrix order for which the compiled Cholesky is used: above it LAPACK's
#: blocked ``potrf`` is faster (microbenchmark, 9 matrices, one thread: the compiled one
#: 2x faster at n = 100, 2x slower at n = 300).
COMPILED_CHOLESKY_MAX_N = 128


def _compiled_for(dtype: torch.dtype, device: torch.device | str) -> bool:
    """Whether :mod:`gpmap3d.ckernel`'s linear algebra is built, switched on
    (``settings.compiled_kernel``) and computes in ``dtype`` on ``device``."""
    # the compiled covariance's switch and availability (one mechanism for both)
    on = covariance_backend() == "compiled"
    return on and torch.device(device).type == "cpu" and dtype in ckernel.DTYPES


def _compiled(*tensors: torch.Tensor) -> bool:
    """Whether :mod:`gpmap3d.ckernel`'s linear algebra applies to these tensors: built
    and switched on, and they are float64 or float32 CPU tensors of one dtype that no
    gradient needs."""
    dtype = tensors[0].dtype
    return _compiled_for(dtype, tensors[0].device) and all(
        t.device.type == "cpu" and t.dtype == dtype and not t.requires_grad for t in tensors
    )


def predict_bytes(
    n: int, q: int, kernel: Kernel, dtype: torch.dtype, device: torch.device | str
) -> int:
    """Memory of :func:`fit` and :func:`predict` for one GP of ``n`` points at ``q`` test
    points without gradients, in bytes (for :func:`batch_plan`).

    With the compiled kernel and linear algebra the cross-covariance is held once; on
    the torch path also ``L⁻¹ K*`` and the kernel's temporaries.
    """
    item = torch.finfo(dtype).bits // 8
    if _compiled_for(dtype, device) and has_fused(kernel, dtype, device):
        return item * (2 * n * n + n * q + 6 * q)
    return item * (3 * n * n + 4 * n * q + 4 * q)


def _factor(A: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``torch.linalg.cholesky_ex(A)``, by the compiled Cholesky where it is faster."""
    if A.dim() == 3 and A.shape[-1] <= COMPILED_CHOLESKY_MAX_N and _compiled(A):
        return ckernel.cholesky(A.contiguous())
    return torch.linalg.cholesky_ex(A)


def cholesky_jitter(
    A: torch.Tensor, what: str = "local GP covariance"
) -> tuple[torch.Tensor, torch.Tensor]:
    """Cholesky factors of a batch of SPD matrices, with a jitter ladder.

    Each matrix is first factorised as is. Those that fail get ``d * jitter_start``
    added to the diagonal (``d`` its mean diagonal), then ten times more, up to
    ``d * jitter_max`` (see :mod:`gpmap3d.config`).

    Parameters
    ----------
    A : (..., n, n) tensor
    what : str
        What the matrices are, for the error message.

    Returns
    -------
    L : (..., n, n) tensor
        Lower-triangular factors of ``A + jitter I``.
    jitter : (...) tensor
        The absolute jitter added to each matrix (0 where none was needed).

    Raises
    ------
    NumericalError
        If a matrix fails even with the largest jitter.
    """
    L, info = _factor(A)
    jitter = torch.zeros(A.shape[:-2], dtype=A.dtype, device=A.device)
    if not bool((info > 0).any()):
        return L, jitter
    scale = (
        torch.diagonal(A.detach(), dim1=-2, dim2=-1)
        .mean(-1)
        .abs()
        .clamp_min(torch.finfo(A.dtype).tiny)
    )
    eye = torch.eye(A.shape[-1], dtype=A.dtype, device=A.device)
    rel = settings.jitter_start
    failed = info > 0
    while rel <= settings.jitter_max * (1 + 1e-9):
        jitter = torch.where(failed, scale * rel, jitter)
        L, info = _factor(A + jitter[..., None, None] * eye)
        failed = info > 0
        if not bool(failed.any()):
            return L, jitter
        rel *= settings.jitter_factor
    raise NumericalError(
        f"Cholesky factorisation of {int(failed.sum())} {what} matrices failed even with "
        f"relative jitter {settings.jitter_max:g}. Try a larger `noise_std`, fewer "
        "duplicate points, or a larger `gpmap3d.config.settings.jitter_max`."
    )


@dataclasses.dataclass
class LocalGPs:
    """A fitted batch of padded exact GPs.

    Attributes
    ----------
    X : (B, n, 3) tensor
    y : (B, n) tensor
        Targets, 0 on padding.
    valid : (B, n) bool tensor
    Kn : (B, n, n) tensor
        ``K + σ_n² I`` with identity on padding.
    L : (B, n, n) tensor or None
        ``chol(Kn)``; None when only :func:`whitened_information` is needed.
    alpha : (B, n) tensor or None
        ``Kn⁻¹ y``.
    jitter : (B,) tensor
        Jitter added to ``Kn`` before factorising.
    """

    X: torch.Tensor
    y: torch.Tensor
    valid: torch.Tensor
    kernel: Kernel
    theta: Mapping[str, torch.Tensor]
    Kn: torch.Tensor
    L: torch.Tensor | None
    alpha: torch.Tensor | None
    jitter: torch.Tensor

    @property
    def n_valid(self) -> torch.Tensor:
        """(B,) number of real (non-padding) points per GP."""
        return self.valid.sum(-1)


def fit(
    X: torch.Tensor,
    y: torch.Tensor,
    valid: torch.Tensor,
    kernel: Kernel,
    theta: Mapping[str, torch.Tensor],
    *,
    factorize: bool = True,
) -> LocalGPs:
    """Build and factorise the padded covariance matrices of a batch of GPs.

    Parameters
    ----------
    X : (B, n, 3) tensor
        Inputs; values on padding are ignored.
    y : (B, n) tensor
        Targets; values on padding are ignored.
    valid : (B, n) bool tensor
        Which entries are real points.
    kernel, theta
        Covariance function and its hyperparameters (``noise_std`` included).
    factorize : bool
        Compute ``L`` and ``alpha`` (Alg. 2.1, lines 2-3).
    """
    vm = valid.to(X.dtype)
    y = y * vm
    K = kernel(X, X, theta)  # (B, n, n)
    noise = theta["noise_std"] ** 2
    diag = torch.where(valid, noise, torch.ones_like(vm))
    if K.requires_grad:
        Kn = K * (vm[:, :, None] * vm[:, None, :]) + torch.diag_embed(diag)
    else:  # in place, and no padding pass when the batch has none
        Kn = K if bool(valid.all()) else K.mul_(vm[:, :, None] * vm[:, None, :])
        torch.diagonal(Kn, dim1=-2, dim2=-1).add_(diag)
    if not factorize:
        return LocalGPs(X, y, valid, kernel, theta, Kn, None, None, torch.zeros_like(vm[:, 0]))
    # Alg. 2.1 line 2 -> L = cholesky(K + σ² I)
    L, jitter = cholesky_jitter(Kn)
    # Alg. 2.1 line 3 -> alpha = L^T \ (L \ y); a row-major L (the compiled Cholesky's)
    # is handed over as the column-major upper factor Lᵀ, which LAPACK reads without a copy
    if L.is_contiguous():
        alpha = torch.cholesky_solve(y[..., None], L.mT, upper=True)[..., 0]
    else:
        alpha = torch.cholesky_solve(y[..., None], L)[..., 0]
    return LocalGPs(X, y, valid, kernel, theta, Kn, L, alpha, jitter)


def _batched(Xq: torch.Tensor | Grid) -> torch.Tensor | Grid:
    return Xq if isinstance(Xq, Grid) or Xq.dim() == 3 else Xq[None]


def _cross(gps: LocalGPs, Xq: torch.Tensor | Grid) -> torch.Tensor:
    """Cross-covariance (B, n, Q) between training inputs and test inputs, 0 on padding."""
    Ks = gps.kernel(gps.X, _batched(Xq), gps.theta)
    if bool(gps.valid.all()):  # no padding in this batch: skip a full pass
        return Ks
    pad = gps.valid.to(Ks.dtype)[:, :, None]
    return Ks.mul_(pad) if not Ks.requires_grad else Ks * pad


def _mean(gps: LocalGPs, Ks: torch.Tensor) -> torch.Tensor:
    """Posterior mean (B, Q) from the cross-covariance ``Ks`` (B, n, Q) (Alg. 2.1, line 4)."""
    # Alg. 2.1 line 4 -> mean = K*^T alpha
    # (B, 1, n) @ (B, n, Q): 6x faster than the same product as an einsum, which
    # transposes its operands first.
    return torch.bmm(gps.alpha[:, None, :], Ks)[:, 0]


def _mean_and_solve(gps: LocalGPs, Xq: torch.Tensor | Grid) -> tuple[torch.Tensor, torch.Tensor]:
    """Posterior mean (B, Q) and ``V = L⁻¹ K*`` (B, n, Q) (Alg. 2.1, lines 4-5)."""
    Ks = _cross(gps, Xq)  # (B, n, Q)
    mean = _mean(gps, Ks)
    # Alg. 2.1 line 5 -> v = L \ K*, in K*'s memory where it can (K* is not used again)
    return mean, lower_solve(gps.L, Ks, overwrite=True)  # (B, n, Q), row-major


def lower_solve(L: torch.Tensor, B: torch.Tensor, *, overwrite: bool = False) -> torch.Tensor:
    """``L⁻¹ B`` (..., n, Q), row-major, for lower-triangular ``L`` (..., n, n) and ``B``.

    Solved right-sided, as ``(Bᵀ L⁻ᵀ)ᵀ``: a row-major ``B`` is the column-major (Q, n)
    matrix that LAPACK's right-sided solve works on. With ``overwrite``, the solve runs
    in place in ``B``'s memory (no copy, no new buffer) when ``B`` is a contiguous CPU
    tensor that no gradient needs: 3.5x faster than the left-sided solve for 100 points
    and 1000 cells (torch 2.13 CPU); out of place, 1.9x there and 1.3x on two threads for
    1,000 × 20,000 in float64. The row-major result makes sums over ``n`` contiguous.
    """
    Bt = B.mT
    if overwrite and not B.requires_grad and B.is_contiguous() and B.device.type == "cpu":
        torch.linalg.solve_triangular(L.mT, Bt, upper=True, left=False, out=Bt)
        return B
    return torch.linalg.solve_triangular(L.mT, Bt, upper=True, left=False).mT


def variance_floor(dtype: torch.dtype) -> float:
    """Smallest predictive variance relative to the prior's, for arithmetic in ``dtype``.

    ``settings.variance_floor``, but at least the type's machine epsilon: a variance is
    ``k0 − k*ᵀ Kn⁻¹ k*``, and below a few units of ``k0``'s last place it is round-off.
    In float32 (ε 1.2e-7) with the bunny's trained noise (σ_n 3.3 µm, σ_n²/σ_f² 1e-9) a
    floor of 1e-12 let a few cells come out 7,000 standard deviations off and the band's
    NLPD at 260; with ε it is −4.48, the float64 map's.
    """
    return max(settings.variance_floor, torch.finfo(dtype).eps)


def predict(gps: LocalGPs, Xq: torch.Tensor | Grid) -> tuple[torch.Tensor, torch.Tensor]:
    """Posterior mean and variance of each GP (Kim & Kim's *independent* prediction, Eq. 9).

    Parameters
    ----------
    gps : LocalGPs
        Fitted with ``factorize=True``.
    Xq : (Q, 3) or (B, Q, 3) tensor, or Grid
        Test inputs, shared by all GPs or one set per GP.

    Returns
    -------
    mean : (B, Q) tensor
    var : (B, Q) tensor
        Clamped to ``[variance_floor(dtype) * k0, k0]`` (:func:`variance_floor`).

    See Also
    --------
    predict_covariance : the full (B, Q, Q) posterior covariance.
    """
    Ks = _cross(gps, Xq)  # (B, n, Q)
    mean = _mean(gps, Ks)
    if _compiled(gps.L, Ks):
        # Alg. 2.1 lines 5-6 -> v = L \ K*, v^T v, fused and without writing v out
        vv = ckernel.lower_sumsq(gps.L.contiguous(), Ks.contiguous())
    else:
        # Alg. 2.1 line 5 -> v = L \ K*, in K*'s memory where it can
        V = lower_solve(gps.L, Ks, overwrite=True)
        # V is row-major, so the sum runs along its rows (vector_norm over dim 1 would
        # be 7x slower on this layout); squared in place where no gradient needs V.
        vv = (V * V).sum(1) if V.requires_grad else V.square_().sum(1)
    k0 = gps.kernel.variance(gps.theta)
    # Alg. 2.1 line 6 -> var = k** - v^T v, clamped against round-off
    var = (k0 - vv).clamp(variance_floor(vv.dtype) * k0, k0)
    return mean, var


def predict_covariance(gps: LocalGPs, Xq: torch.Tensor | Grid) -> tuple[torch.Tensor, torch.Tensor]:
    """Posterior mean and full covariance of each GP (*dependent* prediction, Eq. 7).

    Parameters
    ----------
    gps : LocalGPs
        Fitted with ``factorize=True``.
    Xq : (Q, 3) or (B, Q, 3) tensor, or Grid
        Test inputs, shared by all GPs or one set per GP.

    Returns
    -------
    mean : (B, Q) tensor
    cov : (B, Q, Q) tensor
        ``K** − vᵀv``; its diagonal is clamped as the variances of :func:`predict`.
    """
    mean, V = _mean_and_solve(gps, Xq)
    k0 = gps.kernel.variance(gps.theta)
    Xqb = _batched(Xq.points if isinstance(Xq, Grid) else Xq)
    Kss = gps.kernel(Xqb, Xqb, gps.theta)
    cov = Kss - V.transpose(-1, -2) @ V
    d = torch.diagonal(cov, dim1=-2, dim2=-1)
    return mean, cov + torch.diag_embed(d.clamp(variance_floor(d.dtype) * k0, k0) - d)


def log_marginal_likelihood(gps: LocalGPs) -> torch.Tensor:
    """Log marginal likelihood (B,) of each GP (Kim & Kim 2014, Eq. 12).

    Padding contributes nothing: its quadratic and log-determinant terms are 0 and the
    normalising constant counts real points only.
    """
    quad = (gps.y * gps.alpha).sum(-1)
    logdet = torch.log(torch.diagonal(gps.L, dim1=-2, dim2=-1)).sum(-1)
    return -0.5 * quad - logdet - 0.5 * gps.n_valid.to(quad.dtype) * math.log(2 * math.pi)


def prior_factor(
    kernel: Kernel, theta: Mapping[str, torch.Tensor], Xq: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Cholesky factor ``L0`` (Q, Q) of the prior covariance K** of the test cells.

    Returns ``(L0, jitter)``; the jitter is a 0-d tensor.
    """
    Kss = kernel(Xq[None], Xq[None], theta)[0]
    L0, jitter = cholesky_jitter(Kss[None], what="prior cell covariance")
    return L0[0], jitter[0]


def whitened_information(
    gps: LocalGPs, Xq: torch.Tensor | Grid, L0: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Information that each GP adds to its block, in the prior-whitened basis.

    The BCM block update (Kim & Kim 2014, Eqs. 17-18) adds ``Σ_t⁻¹ μ_t`` and
    ``Σ_t⁻¹ − K**⁻¹`` to the information vector and matrix. With ``K** = L0 L0ᵀ``,
    ``U = L0⁻¹ K*ᵀ`` (Q, n) and ``S = Kn − UᵀU`` (n, n), the Woodbury identity gives
    exactly

        L0ᵀ (Σ_t⁻¹ − K**⁻¹) L0 = U S⁻¹ Uᵀ,      L0ᵀ Σ_t⁻¹ μ_t = U S⁻¹ y,

    so neither Σ_t nor K**⁻¹ is ever formed: Σ_t⁻¹ − K**⁻¹ would be the difference of
    two huge, nearly singular matrices, while ``U S⁻¹ Uᵀ`` is PSD by construction and
    costs O(Q² n) instead of O(Q³). ``S`` is the covariance of y given the cell values.

    Parameters
    ----------
    gps : LocalGPs
        May be fitted with ``factorize=False``.
    Xq : (Q, 3) tensor or Grid
        Test cells, the same for every GP of the batch (coordinates relative to the block).
    L0 : (Q, Q) tensor
        From :func:`prior_factor` on the same ``Xq``.

    Returns
    -------
    Ut : (B, Q, n) tensor
        ``U Ls⁻ᵀ`` with ``S = Ls Lsᵀ``, so the matrix increment is ``Ut Utᵀ``.
    xi : (B, Q) tensor
        The information-vector increment ``U S⁻¹ y``.
    jitter : (B,) tensor
        Jitter added to S.
    """
    Ks = _cross(gps, Xq)  # (B, n, Q)
    B, n, Q = Ks.shape
    # One triangular solve with all B·n right-hand sides: a batched solve would broadcast
    # L0 by copying it once per GP, and runs about 3x slower.
    # rhs (a copy of K*, or a view of it; neither is used again) is row-major, so it is
    # solved right-sided in its own memory (lower_solve)
    rhs = Ks.permute(2, 0, 1).reshape(Q, B * n)
    U_T = lower_solve(L0, rhs, overwrite=True).reshape(Q, B, n).permute(1, 0, 2)
    S = gps.Kn - U_T.transpose(-1, -2) @ U_T  # (B, n, n)
    S = 0.5 * (S + S.transpose(-1, -2))
    Ls, jitter = cholesky_jitter(S, what="conditional training covariance")
    Ut = torch.linalg.solve_triangular(Ls, U_T.transpose(-1, -2), upper=False).transpose(-1, -2)
    z = torch.linalg.solve_triangular(Ls, gps.y[..., None], upper=False)  # (B, n, 1)
    xi = (Ut @ z)[..., 0]
    return Ut, xi, jitter


def batch_plan(sizes: np.ndarray, bytes_per_chunk) -> Iterator[np.ndarray]:
    """Group chunks into batches of similar size under the memory budget.

    Parameters
    ----------
    sizes : (C,) int
        Points per chunk.
    bytes_per_chunk : callable
        ``bytes_per_chunk(n)``: memory of one chunk padded to n points.

    Yields
    ------
    (b,) int64 ndarray
        Chunk indices of one batch, largest first; the batch pads to its first size.
    """
    order = np.argsort(-np.asarray(sizes), kind="stable")
    i = 0
    while i < len(order):
        n = int(sizes[order[i]])
        b = max(1, int(settings.batch_bytes // max(bytes_per_chunk(n), 1)))
        yield order[i : i + b]
        i += b
