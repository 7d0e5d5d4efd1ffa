"""The compiled Matérn-3/2 × sparse covariance: the CPU hot path of mapping.

:class:`~gpmap3d.kernels.Kernel` calls :func:`covariance` instead of its torch formula
when :func:`fits` says so: the paper's kernel ``matern32*sparse``, float64 tensors on the
CPU, no gradient, an x86-64 CPU with AVX2 and FMA, the extension built (``setup.py``) and
``settings.compiled_kernel`` on. Everything else (training, GPUs, float32, other kernels)
uses torch. The two agree to a few units in the last place (``tests/test_ckernel.py``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping

import torch

from .config import settings

try:  # optional: built by setup.py where a C compiler with AVX2 and libmvec exists
    from . import _ckernel
except ImportError:  # pragma: no cover - depends on the build machine
    _ckernel = None

__all__ = ["available", "covariance", "fits"]


@functools.cache
def _cpu_ok() -> bool:
    # The extension is compiled for AVX2 + FMA; torch reports AVX2 only when both exist.
    return torch.backends.cpu.get_cpu_capability() in ("AVX2", "AVX512")


def available() -> bool:
    """Whether the compiled kernel is built, usable on this CPU and switched on."""
    return _ckernel is not None and settings.compiled_kernel and _cpu_ok()


def fits(kernel, xa: torch.Tensor, xb, theta: Mapping[str, torch.Tensor]) -> bool:
    """Whether :func:`covariance` can evaluate ``kernel(xa, xb, theta)``."""
    from .kernels import Grid, Matern32, Product, Sparse

    if not (isinstance(kernel, Product) and available()):
        return False
    # One of each, by exact type: a subclass may change the formula.
    types = [type(f) for f in kernel.factors]
    if len(types) != 2 or set(types) != {Matern32, Sparse}:
        return False
    tensors = [xa, *(xb.axes if isinstance(xb, Grid) else (xb,))]
    tensors += [theta[k] for k in ("sigma_f", "ell_m", "ell_s")]
    return all(
        isinstance(t, torch.Tensor)
        and t.dtype == torch.float64
        and t.device.type == "cpu"
        and not t.requires_grad
        for t in tensors
    )


def _params(theta: Mapping[str, torch.Tensor]) -> tuple[float, float, float]:
    a = math.sqrt(3.0) / float(theta["ell_m"])
    return a, 1.0 / float(theta["ell_s"]), float(theta["sigma_f"]) ** 2


def covariance(xa: torch.Tensor, xb, theta: Mapping[str, torch.Tensor]) -> torch.Tensor:
    """``σ_f² · Matérn32(r) · Sparse(r)`` between ``xa (..., Na, 3)`` and ``xb``.

    Parameters
    ----------
    xa : (..., Na, 3) float64 CPU tensor
    xb : (..., Nb, 3) float64 CPU tensor, or :class:`~gpmap3d.kernels.Grid`
        Batch dimensions broadcast against those of ``xa``.
    theta : mapping
        ``sigma_f``, ``ell_m``, ``ell_s``.

    Returns
    -------
    (..., Na, Nb) tensor
    """
    from .kernels import Grid

    a, inv_ls, s2 = _params(theta)
    threads = torch.get_num_threads()
    if isinstance(xb, Grid):
        axes = [ax.contiguous() for ax in xb.axes]
        X = xa.contiguous()
        out = torch.empty((*xa.shape[:-1], xb.n_points), dtype=torch.float64)
        n_pts = X.numel() // 3
        sizes = [len(ax) for ax in axes]
        _ckernel.grid_cov(
            X.data_ptr(), n_pts,
            axes[0].data_ptr(), sizes[0], axes[1].data_ptr(), sizes[1],
            axes[2].data_ptr(), sizes[2],
            a, inv_ls, s2, out.data_ptr(), threads,
        )  # fmt: skip
        return out
    batch = torch.broadcast_shapes(xa.shape[:-2], xb.shape[:-2])
    A = xa.expand(*batch, *xa.shape[-2:]).contiguous()
    Bt = xb.expand(*batch, *xb.shape[-2:]).transpose(-1, -2).contiguous()  # (..., 3, Nb)
    na, nb = A.shape[-2], Bt.shape[-1]
    out = torch.empty((*batch, na, nb), dtype=torch.float64)
    _ckernel.pair_cov(
        A.data_ptr(), math.prod(batch), na, Bt.data_ptr(), nb,
        a, inv_ls, s2, out.data_ptr(), threads,
    )  # fmt: skip
    return out
