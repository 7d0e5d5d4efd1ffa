"""The compiled Matérn-3/2 × sparse covariance (``_ckernel.c``) on plain float64 or float32
CPU tensors, the compiled Cholesky factors and variance solve of the local GPs, and the
compiled ray sample counts of :mod:`gpmap3d.rayevidence` (numpy arrays).

A leaf module: it imports nothing from gpmap3d but its own C extension, and reads no
settings. :mod:`gpmap3d.kernels` decides when to use the covariance (the kernel
``matern32*sparse``, float64 or float32 CPU tensors, no gradient,
``config.settings.compiled_kernel`` on and :func:`available`), :mod:`gpmap3d.localgp`
when to use the linear algebra (the same conditions), and they hand over the tensors in
the layout the C code reads. They are checked here (dtype, device, contiguity, shapes)
before their pointers go to C, so a wrong call raises :class:`ValueError` instead of
reading stray memory. The covariances agree with the torch formula to a few units in the
last place of their type (``tests/test_ckernel.py``), the linear algebra with float64
references to the accuracy of its type (``tests/test_clinalg.py``).
"""

from __future__ import annotations

import math

import numpy as np
import torch

try:  # optional: built by setup.py on x86-64 Linux
    from . import _ckernel
except ImportError:  # pragma: no cover - depends on the build machine
    _ckernel = None

__all__ = [
    "available",
    "cholesky",
    "grid_covariance",
    "lower_sumsq",
    "pair_covariance",
    "ray_counts",
    "ray_counts_available",
]


def available() -> bool:
    """Whether the extension is built and this CPU has AVX2 and FMA (checked by the C code).

    ``gpmap3d.config.settings.compiled_kernel`` is not consulted here; see
    :func:`gpmap3d.kernels.covariance_backend` for the backend actually in use.
    """
    return _ckernel is not None and bool(_ckernel.cpu_supported())


#: The dtypes the C code computes in.
DTYPES = (torch.float64, torch.float32)


def _check(
    t: torch.Tensor, name: str, shape: tuple[int | None, ...], dtype: torch.dtype | None = None
) -> None:
    """Raise ValueError unless ``t`` is a contiguous CPU tensor of ``shape`` and of
    ``dtype`` (None: float64 or float32).

    ``None`` in ``shape`` matches any length.
    """
    if not isinstance(t, torch.Tensor):
        raise ValueError(f"ckernel: `{name}` must be a torch tensor, got {type(t).__name__}")
    problems = []
    if dtype is None and t.dtype not in DTYPES:
        problems.append(f"dtype {t.dtype} (needs torch.float64 or torch.float32)")
    elif dtype is not None and t.dtype != dtype:
        problems.append(f"dtype {t.dtype} (needs {dtype}, as the first argument)")
    if t.device.type != "cpu":
        problems.append(f"device {t.device} (needs cpu)")
    if not t.is_contiguous():
        problems.append("non-contiguous memory")
    if t.requires_grad:
        problems.append("requires_grad=True (the compiled kernel has no gradient)")
    if t.dim() != len(shape) or any(
        n not in (None, m) for n, m in zip(shape, t.shape, strict=True)
    ):
        want = ", ".join("?" if n is None else str(n) for n in shape)
        problems.append(f"shape {tuple(t.shape)} (needs ({want}))")
    if problems:
        raise ValueError(f"ckernel: `{name}` has " + ", ".join(problems))


def _scalars(sigma_f: float, ell_m: float, ell_s: float) -> tuple[float, float, float]:
    """The C code's parameters √3/ℓ_m, 1/ℓ_s and σ_f² (finite; length-scales positive)."""
    for name, v, low in (("sigma_f", sigma_f, -math.inf), ("ell_m", ell_m, 0), ("ell_s", ell_s, 0)):
        if not (math.isfinite(v) and v > low):
            kind = "finite" if name == "sigma_f" else "positive finite"
            raise ValueError(f"ckernel: `{name}` must be a {kind} number, got {v!r}")
    return math.sqrt(3.0) / ell_m, 1.0 / ell_s, sigma_f**2


def _module():
    if _ckernel is None:
        raise RuntimeError("gpmap3d._ckernel is not built; use the torch kernels")
    return _ckernel


def pair_covariance(
    a: torch.Tensor,
    bt: torch.Tensor,
    *,
    sigma_f: float,
    ell_m: float,
    ell_s: float,
    threads: int | None = None,
) -> torch.Tensor:
    """``σ_f² · Matérn32(r) · Sparse(r)`` between the rows of ``a`` and the columns of ``bt``.

    Parameters
    ----------
    a : (B, Na, 3) contiguous float64 or float32 CPU tensor
        First points per batch, metres.
    bt : (B, 3, Nb) contiguous CPU tensor of ``a``'s dtype
        Second points per batch, by coordinate (the transpose of (B, Nb, 3)), metres.
    sigma_f, ell_m, ell_s : float
        Signal standard deviation, Matérn length-scale and support radius (metres).
    threads : int, optional
        OpenMP threads; default ``torch.get_num_threads()``.

    Returns
    -------
    (B, Na, Nb) tensor of ``a``'s dtype

    Raises
    ------
    ValueError
        For a tensor of another dtype, device, layout or shape, a length-scale that is
        not positive or a parameter that is not finite.
    RuntimeError
        Where the extension is not built or the CPU lacks AVX2/FMA.
    """
    _check(a, "a", (None, None, 3))
    nb, na = a.shape[0], a.shape[1]
    _check(bt, "bt", (nb, 3, None), a.dtype)
    scalars = _scalars(sigma_f, ell_m, ell_s)
    out = torch.empty((nb, na, bt.shape[2]), dtype=a.dtype)
    _module().pair_cov(
        a.data_ptr(), nb, na, bt.data_ptr(), bt.shape[2], *scalars, out.data_ptr(),
        threads or torch.get_num_threads(), a.dtype == torch.float32,
    )  # fmt: skip
    return out


def grid_covariance(
    x: torch.Tensor,
    axes: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
    *,
    sigma_f: float,
    ell_m: float,
    ell_s: float,
    threads: int | None = None,
) -> torch.Tensor:
    """``σ_f² · Matérn32(r) · Sparse(r)`` between the points ``x`` and a regular grid.

    Parameters
    ----------
    x : (N, 3) contiguous float64 or float32 CPU tensor
        Points, metres.
    axes : three (m_x,), (m_y,), (m_z,) contiguous CPU tensors of ``x``'s dtype
        Grid axes, metres; the grid points are ``(ax[i], ay[j], az[k])``, ``k`` fastest.
    sigma_f, ell_m, ell_s, threads
        As in :func:`pair_covariance`.

    Returns
    -------
    (N, m_x·m_y·m_z) tensor of ``x``'s dtype

    Raises
    ------
    ValueError, RuntimeError
        As in :func:`pair_covariance`.
    """
    _check(x, "x", (None, 3))
    if len(axes) != 3:
        raise ValueError(f"ckernel: a grid needs three axes, got {len(axes)}")
    for name, ax in zip("xyz", axes, strict=True):
        _check(ax, f"axes[{name}]", (None,), x.dtype)
    scalars = _scalars(sigma_f, ell_m, ell_s)
    sizes = [len(ax) for ax in axes]
    out = torch.empty((x.shape[0], math.prod(sizes)), dtype=x.dtype)
    _module().grid_cov(
        x.data_ptr(), x.shape[0],
        axes[0].data_ptr(), sizes[0], axes[1].data_ptr(), sizes[1], axes[2].data_ptr(), sizes[2],
        *scalars, out.data_ptr(), threads or torch.get_num_threads(), x.dtype == torch.float32,
    )  # fmt: skip
    return out


def cholesky(a: torch.Tensor, *, threads: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Cholesky factors of a batch of small SPD matrices, as ``torch.linalg.cholesky_ex``.

    Why: LAPACK's ``potrf`` (MKL in torch 2.13 CPU) reaches 5 GFLOP/s on a batch of
    100 × 100 matrices, the size of the map's local GPs; this right-looking Cholesky
    along contiguous rows is about 2× faster on the same batch. For n of a few hundred
    and more LAPACK's blocked one is faster (:func:`gpmap3d.localgp.cholesky_jitter`
    picks).

    Parameters
    ----------
    a : (B, n, n) contiguous float64 or float32 CPU tensor
        Symmetric positive definite; only the lower triangle is read.
    threads : int, optional
        OpenMP threads; default ``torch.get_num_threads()``.

    Returns
    -------
    L : (B, n, n) tensor of ``a``'s dtype
        Lower-triangular, zeros above the diagonal; all 0 where ``info`` is not.
    info : (B,) int32 tensor
        0, or the 1-based order of the first leading minor that is not positive
        definite (LAPACK's ``potrf`` convention, as torch's ``info``).
    """
    _check(a, "a", (None, None, None))
    nb, n = a.shape[0], a.shape[1]
    if a.shape[2] != n:
        raise ValueError(f"ckernel: `a` must hold square matrices, got shape {tuple(a.shape)}")
    L = torch.empty_like(a)
    info = torch.empty(nb, dtype=torch.int64)
    _module().cholesky(
        a.data_ptr(), nb, n, L.data_ptr(), info.data_ptr(),
        threads or torch.get_num_threads(), a.dtype == torch.float32,
    )  # fmt: skip
    return L, info.to(torch.int32)


def lower_sumsq(L: torch.Tensor, k: torch.Tensor, *, threads: int | None = None) -> torch.Tensor:
    """``((L⁻¹ k)²).sum(-2)``: a GP's explained variance ``k*ᵀ Kn⁻¹ k*`` per test point.

    Why: the triangular solve LAPACK offers (``trsm``; MKL in torch 2.13 CPU) runs at a
    third of the speed of a matrix product of the same shape on the map's local GPs
    (100 points, 1,000 cells); this forward substitution keeps a tile of ``L⁻¹ k`` in
    the L1 cache, sums its squares on the way and never writes it out.

    Parameters
    ----------
    L : (B, n, n) contiguous float64 or float32 CPU tensor
        Lower-triangular Cholesky factors with a nonzero diagonal; the upper triangle
        is not read.
    k : (B, n, Q) contiguous CPU tensor of ``L``'s dtype
        Cross-covariances; not modified.
    threads : int, optional
        OpenMP threads; default ``torch.get_num_threads()``.

    Returns
    -------
    (B, Q) tensor of ``L``'s dtype
    """
    _check(L, "L", (None, None, None))
    nb, n = L.shape[0], L.shape[1]
    if L.shape[2] != n:
        raise ValueError(f"ckernel: `L` must hold square matrices, got shape {tuple(L.shape)}")
    _check(k, "k", (nb, n, None), L.dtype)
    vv = torch.empty((nb, k.shape[2]), dtype=L.dtype)
    _module().lower_sumsq(
        L.data_ptr(), nb, n, k.data_ptr(), k.shape[2], vv.data_ptr(),
        threads or torch.get_num_threads(), L.dtype == torch.float32,
    )  # fmt: skip
    return vv


def ray_counts_available() -> bool:
    """Whether the extension has :func:`ray_counts` (plain C: any x86-64 CPU)."""
    return _ckernel is not None and hasattr(_ckernel, "ray_count")


def ray_counts(start, step, phase, n, shape) -> np.ndarray:
    """Count ray samples in a box of lattice cells (for :mod:`gpmap3d.rayevidence`).

    Parameters
    ----------
    start, step : (N, 3) float32 arrays
        Each ray's origin, in lattice units relative to the box corner, and its unit
        direction.
    phase : (N,) float32 array
        Offset of each ray's first sample, in [0, 1).
    n : (N,) int64 array
        Samples per ray; sample k lies at ``start + (k + phase) step``.
    shape : (3,) ints
        The box, lattice cells per axis; every sample must lie inside it (indices are
        clamped, so a sample outside is counted at the face, never written outside).

    Returns
    -------
    (prod(shape),) int64 array
        Samples per cell, in row-major order of the box.
    """
    if not ray_counts_available():
        raise ValueError("ckernel: the compiled ray counts are not built")
    arrays = {"start": (start, np.float32, 2), "step": (step, np.float32, 2)}
    arrays |= {"phase": (phase, np.float32, 1), "n": (n, np.int64, 1)}
    N = len(n)
    for name, (a, dtype, ndim) in arrays.items():
        want = (N, 3) if ndim == 2 else (N,)
        if not isinstance(a, np.ndarray) or a.dtype != dtype or a.shape != want:
            raise ValueError(f"ckernel: `{name}` must be a {dtype.__name__} array {want}")
        if not a.flags.c_contiguous:
            raise ValueError(f"ckernel: `{name}` must be C-contiguous")
    sx, sy, sz = (int(v) for v in shape)
    if min(sx, sy, sz) < 1:
        raise ValueError(f"ckernel: box shape {shape} must be positive")
    box = np.zeros(sx * sy * sz, np.int64)
    ptr = [a.ctypes.data for a in (start, step, phase, n)]
    _ckernel.ray_count(*ptr, N, sx, sy, sz, box.ctypes.data)
    return box
