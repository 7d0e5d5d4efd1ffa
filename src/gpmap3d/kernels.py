"""Stationary isotropic covariance functions in torch, batched and differentiable.

Every kernel here is ``k(x, x') = sigma_f**2 * c(r)`` with ``r = |x - x'|`` and a
correlation ``c(0) = 1``. A kernel only holds its *structure*; the hyperparameter
values are passed at call time as a mapping of scalar tensors, so the same kernel
serves prediction (plain floats) and training (tensors with gradients).

Hyperparameter names (Kim & Kim 2014, Sec. 4.3):

``sigma_f``    signal standard deviation (all kernels)
``ell_m``      length-scale of the Matérn and squared-exponential kernels, metres
``ell_s``      support radius of the compact "sparse" kernel, metres; also the
               radius R of the thin-plate kernel unless it is fixed
``noise_std``  observation noise standard deviation, metres (the likelihood's, not the kernel's)

Products are written ``Matern32() * Sparse()`` or as the spec string ``"matern32*sparse"``.

A kernel structure may have a fused compiled implementation (:data:`FUSED`, keyed by
:func:`structure`): ``matern32*sparse`` on CPU tensors without gradient is evaluated
by :mod:`gpmap3d.ckernel` (float64 or float32) where it is built and
``settings.compiled_kernel`` is on; everything else uses the torch formulas below, which
give the same numbers.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping

import torch

from . import ckernel
from ._validation import check_positive
from .config import settings
from .exceptions import InputError
from .hyperparameters import HYPERPARAMETER_NAMES, Hyperparameters

__all__ = [
    "FUSED",
    "HYPERPARAMETER_NAMES",
    "Fused",
    "Grid",
    "Hyperparameters",
    "Kernel",
    "Matern32",
    "Matern52",
    "Product",
    "Sparse",
    "SquaredExponential",
    "ThinPlate",
    "check_support",
    "covariance_backend",
    "distances",
    "fused_covariance",
    "grid_distances",
    "make_kernel",
    "structure",
]


def distances(xa: torch.Tensor, xb: torch.Tensor) -> torch.Tensor:
    """Euclidean distances between two batched point sets.

    Parameters
    ----------
    xa : (..., Na, 3) tensor
    xb : (..., Nb, 3) tensor
        Batch dimensions broadcast.

    Returns
    -------
    (..., Na, Nb) tensor
        Computed from coordinate differences, not from the expansion
        |a|² + |b|² − 2ab, which loses all digits for nearby points far from the origin.
    """
    return torch.cdist(xa, xb, compute_mode="donot_use_mm_for_euclid_dist")


@dataclasses.dataclass(frozen=True)
class Grid:
    """A regular grid of test points, given by its three axes.

    The points are all ``(ax[i], ay[j], az[k])`` in ``"ij"`` order (``k`` fastest), the
    order of :meth:`gpmap3d.blocks.BlockGrid.cell_offsets`. Kernels evaluate distances
    to a grid from per-axis differences (:func:`grid_distances`), about twice as fast as
    distances to the same points given as a list.

    Attributes
    ----------
    axes : tuple of three (m_a,) tensors
        Coordinates along x, y and z, metres.
    """

    axes: tuple[torch.Tensor, torch.Tensor, torch.Tensor]

    @classmethod
    def from_points(cls, points: torch.Tensor) -> Grid:
        """The grid whose points are ``points (Q, 3)`` in ``"ij"`` order; raises if none is."""
        axes = tuple(torch.unique(points[:, d]) for d in range(3))
        grid = cls(axes)  # type: ignore[arg-type]
        if grid.n_points != len(points) or not torch.equal(grid.points, points):
            raise InputError("the points are not a regular grid in 'ij' order")
        return grid

    @property
    def n_points(self) -> int:
        return math.prod(len(a) for a in self.axes)

    @property
    def points(self) -> torch.Tensor:
        """(Q, 3) coordinates of the grid points."""
        return torch.cartesian_prod(*self.axes).reshape(-1, 3)


def grid_distances(xa: torch.Tensor, grid: Grid) -> torch.Tensor:
    """Distances (..., N, Q) from points ``xa (..., N, 3)`` to the points of ``grid``.

    Squared coordinate differences are formed per axis (N·m values each) and summed by
    broadcasting, so the full-size work is two additions and a square root.
    """
    ax, ay, az = grid.axes
    dx = (xa[..., 0:1] - ax).square_()  # (..., N, mx)
    dy = (xa[..., 1:2] - ay).square_()
    dz = (xa[..., 2:3] - az).square_()
    dxy = dx[..., :, None] + dy[..., None, :]  # (..., N, mx, my)
    r2 = dxy[..., None] + dz[..., None, None, :]  # (..., N, mx, my, mz)
    return r2.sqrt_().reshape(*xa.shape[:-1], -1)


class Kernel:
    """Base class: ``k(xa, xb) = sigma_f**2 * correlation(|xa - xb|)``.

    Subclasses set :attr:`uses` (the length-scale names they read) and implement
    :meth:`correlation`.
    """

    uses: tuple[str, ...] = ()
    name: str = "kernel"

    def correlation(self, r: torch.Tensor, theta: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Unit-variance correlation c(r) for distances ``r`` (any shape, metres)."""
        raise NotImplementedError

    def __call__(
        self, xa: torch.Tensor, xb: torch.Tensor | Grid, theta: Mapping[str, torch.Tensor]
    ) -> torch.Tensor:
        """Covariance (..., Na, Nb) between ``xa`` (..., Na, 3) and ``xb`` (..., Nb, 3).

        ``xb`` may also be a :class:`Grid` (shared by every batch of ``xa``).
        """
        tensors = (xa, *xb.axes) if isinstance(xb, Grid) else (xa, xb)
        needs_grad = torch.is_grad_enabled() and any(
            isinstance(v, torch.Tensor) and v.requires_grad for v in (*tensors, *theta.values())
        )
        fused = None if needs_grad else fused_covariance(self, xa, xb, theta)
        if fused is not None:
            return fused(xa, xb, theta)
        r = grid_distances(xa, xb) if isinstance(xb, Grid) else distances(xa, xb)
        if needs_grad:
            return theta["sigma_f"] ** 2 * self.correlation(r, theta)
        # No gradient needed (the mapping hot path): evaluate in place, which halves the
        # memory traffic of these element-wise kernels.
        return self.correlation_(r, theta).mul_(theta["sigma_f"] ** 2)

    def correlation_(self, r: torch.Tensor, theta: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Like :meth:`correlation`, but may overwrite ``r`` and returns the result in it."""
        return self.correlation(r, theta)

    def variance(self, theta: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Prior variance k(x, x) = sigma_f**2 (all kernels here have c(0) = 1)."""
        return theta["sigma_f"] ** 2

    def __mul__(self, other: Kernel) -> Product:
        if not isinstance(other, Kernel):
            return NotImplemented
        return Product(self, other)

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"

    @property
    def spec(self) -> str:
        """The spec string that :func:`make_kernel` turns back into this kernel."""
        return self.name


class Matern32(Kernel):
    """Matérn ν = 3/2: c(r) = (1 + √3 r/ℓ_m) exp(−√3 r/ℓ_m) (Kim & Kim 2014, Eq. 10)."""

    uses = ("ell_m",)
    name = "matern32"

    def correlation(self, r, theta):
        a = math.sqrt(3.0) * r / theta["ell_m"]
        return (1.0 + a) * torch.exp(-a)

    def correlation_(self, r, theta):
        # Three passes over memory: na = -a, e = exp(na), e - e * na = (1 + a) e.
        na = r.mul_(-math.sqrt(3.0) / theta["ell_m"])
        e = torch.exp(na)
        return torch.addcmul(e, e, na, value=-1.0, out=na)


class Matern52(Kernel):
    """Matérn ν = 5/2: c(r) = (1 + √5 r/ℓ + 5r²/(3ℓ²)) exp(−√5 r/ℓ), with ℓ = ℓ_m."""

    uses = ("ell_m",)
    name = "matern52"

    def correlation(self, r, theta):
        a = math.sqrt(5.0) * r / theta["ell_m"]
        return (1.0 + a + a * a / 3.0) * torch.exp(-a)

    def correlation_(self, r, theta):
        # One temporary (e); the polynomial and the product overwrite r.
        a = r.mul_(math.sqrt(5.0) / theta["ell_m"])
        e = torch.neg(a).exp_()
        poly = torch.addcmul(a, a, a, value=1.0 / 3.0, out=a)  # a + a²/3
        return torch.addcmul(e, e, poly, out=poly)  # (1 + a + a²/3) e


class SquaredExponential(Kernel):
    """Squared exponential: c(r) = exp(−r² / (2 ℓ_m²))."""

    uses = ("ell_m",)
    name = "se"

    def correlation(self, r, theta):
        return torch.exp(-0.5 * (r / theta["ell_m"]) ** 2)

    def correlation_(self, r, theta):
        return r.mul_(1.0 / theta["ell_m"]).square_().mul_(-0.5).exp_()


class Sparse(Kernel):
    """Compactly supported kernel of Melkumyan & Ramos (Kim & Kim 2014, Eq. 11).

    c(s) = (2 + cos 2πs)/3 · (1 − s) + sin(2πs)/(2π) for s = r/ℓ_s < 1, and exactly 0
    for s ≥ 1.
    """

    uses = ("ell_s",)
    name = "sparse"

    def correlation(self, r, theta):
        s = r / theta["ell_s"]
        inside = s < 1.0
        # Clamp before the trigonometry so that gradients outside the support are 0, not NaN.
        sc = torch.where(inside, s, torch.zeros_like(s))
        two_pi_s = 2.0 * math.pi * sc
        c = (2.0 + torch.cos(two_pi_s)) / 3.0 * (1.0 - sc) + torch.sin(two_pi_s) / (2.0 * math.pi)
        return torch.where(inside, c, torch.zeros_like(c))

    def correlation_(self, r, theta):
        # In w = 1 - s (clamped at 0), cos 2πs = cos 2πw and sin 2πs = -sin 2πw, so
        # c = ((2 + cos 2πw) w - 3 sin(2πw) / 2π) / 3 is exactly 0 outside the support
        # (w = 0) without a mask: ten passes over memory instead of thirteen.
        w = r.mul_(-1.0 / theta["ell_s"]).add_(1.0).clamp_(min=0.0)
        t = w * (2.0 * math.pi)
        c = torch.cos(t).add_(2.0).mul_(w)
        c.sub_(t.sin_(), alpha=3.0 / (2.0 * math.pi))
        return c.mul_(1.0 / 3.0)


class ThinPlate(Kernel):
    """Thin-plate kernel of Williams & Fitzgibbon (2006), normalised to c(0) = 1.

    k(r) = 2r³ − 3Rr² + R³ for r ≤ R; here c(r) = 2(r/R)³ − 3(r/R)² + 1 and the scale is
    ``sigma_f**2`` (``sigma_f**2 = R³`` recovers the unnormalised kernel). Beyond R the
    cubic would grow again, so it is set to 0 there, but that truncation is not positive
    semi-definite in 3-D: R must be at least the largest distance in the data (as the
    thesis chooses it), which :class:`~gpmap3d.GPMap` enforces. Even then the kernel is
    only conditionally positive definite (tiny negative eigenvalues, about 1e-5 of the
    largest, that the noise term absorbs).

    Parameters
    ----------
    radius : float, optional
        A fixed R in metres. If None, R is the hyperparameter ``ell_s``.
    """

    name = "thinplate"

    def __init__(self, radius: float | None = None) -> None:
        self.radius = None if radius is None else check_positive(radius, "radius")
        self.uses = () if radius is not None else ("ell_s",)

    def correlation(self, r, theta):
        radius = self.radius if self.radius is not None else theta["ell_s"]
        s = r / radius
        inside = s < 1.0
        sc = torch.where(inside, s, torch.ones_like(s))
        c = 2.0 * sc**3 - 3.0 * sc**2 + 1.0
        return torch.where(inside, c, torch.zeros_like(c))

    def __repr__(self) -> str:
        return f"ThinPlate(radius={self.radius!r})"


class Product(Kernel):
    """Product of kernels: c(r) = Π c_i(r); the amplitude sigma_f is applied once."""

    def __init__(self, *factors: Kernel) -> None:
        flat: list[Kernel] = []
        for f in factors:
            flat.extend(f.factors if isinstance(f, Product) else [f])
        if len(flat) < 2:
            raise InputError("a product kernel needs at least two factors")
        self.factors = tuple(flat)
        self.uses = tuple(dict.fromkeys(u for f in self.factors for u in f.uses))

    def correlation(self, r, theta):
        out = self.factors[0].correlation(r, theta)
        for f in self.factors[1:]:
            out = out * f.correlation(r, theta)
        return out

    def correlation_(self, r, theta):
        out = None
        for i, f in enumerate(self.factors):
            c = f.correlation_(r if i == len(self.factors) - 1 else r.clone(), theta)
            out = c if out is None else out.mul_(c)
        return out

    @property
    def name(self) -> str:  # type: ignore[override]
        return "*".join(f.name for f in self.factors)

    def __repr__(self) -> str:
        return " * ".join(repr(f) for f in self.factors)


_ALIASES: dict[str, type[Kernel]] = {
    "matern32": Matern32,
    "matern": Matern32,
    "matern3/2": Matern32,
    "matern52": Matern52,
    "matern5/2": Matern52,
    "se": SquaredExponential,
    "rbf": SquaredExponential,
    "sqexp": SquaredExponential,
    "squared_exponential": SquaredExponential,
    "sparse": Sparse,
    "compact": Sparse,
    "thinplate": ThinPlate,
    "thin-plate": ThinPlate,
    "thin_plate": ThinPlate,
    "tps": ThinPlate,
}


def thin_plate_radius(kernel: Kernel, theta: Mapping[str, float]) -> float | None:
    """The radius R of a thin-plate factor of ``kernel`` (None if it has none)."""
    factors = kernel.factors if isinstance(kernel, Product) else (kernel,)
    for f in factors:
        if isinstance(f, ThinPlate):
            return f.radius if f.radius is not None else float(theta["ell_s"])
    return None


def check_support(kernel: Kernel, theta: Mapping[str, float], need: float) -> None:
    """Refuse (InputError) a thin-plate factor whose radius is shorter than ``need``
    (metres, the diagonal of an extended block): it is no valid covariance there."""
    radius = thin_plate_radius(kernel, theta)
    if radius is not None and radius < need:
        raise InputError(
            f"the thin-plate kernel's radius R={radius:g} m is shorter than the diagonal "
            f"of an extended block ({need:.4g} m); it is not a valid covariance there. "
            "Set ell_s (or ThinPlate(radius=...)) to at least that, or use smaller blocks"
        )


Covariance = Callable[
    [torch.Tensor, "torch.Tensor | Grid", Mapping[str, torch.Tensor]], torch.Tensor
]


@dataclasses.dataclass(frozen=True)
class Fused:
    """A fused implementation of one kernel structure, for some dtypes on one device type.

    Attributes
    ----------
    dtypes : tuple of torch.dtype
    device_type : str
        ``"cpu"`` or ``"cuda"``: what every tensor (points, grid axes, hyperparameters)
        must be for the implementation to apply.
    enabled : callable
        ``enabled() -> bool``: built, usable on this machine and switched on, now.
    covariance : callable
        ``covariance(xa, xb, theta)`` with the arguments of :meth:`Kernel.__call__`.
    """

    dtypes: tuple[torch.dtype, ...]
    device_type: str
    enabled: Callable[[], bool]
    covariance: Covariance


def structure(kernel: Kernel) -> tuple[type[Kernel], ...]:
    """The exact types of the factors of ``kernel``, in a fixed order: the :data:`FUSED` key.

    Exact types, not ``isinstance``: a subclass may change the formula.
    """
    factors = kernel.factors if isinstance(kernel, Product) else (kernel,)
    return tuple(sorted((type(f) for f in factors), key=lambda t: (t.__module__, t.__qualname__)))


def _compiled_enabled() -> bool:
    return settings.compiled_kernel and ckernel.available()


def _compiled_matern32_sparse(xa, xb, theta) -> torch.Tensor:
    """``matern32*sparse`` by :mod:`gpmap3d.ckernel`, in the layouts its C code reads."""
    params = {k: float(theta[k]) for k in ("sigma_f", "ell_m", "ell_s")}
    if isinstance(xb, Grid):
        x = xa.reshape(-1, 3).contiguous()
        out = ckernel.grid_covariance(x, tuple(ax.contiguous() for ax in xb.axes), **params)
        return out.reshape(*xa.shape[:-1], xb.n_points)
    batch = torch.broadcast_shapes(xa.shape[:-2], xb.shape[:-2])
    nb = math.prod(batch)
    a = xa.expand(*batch, *xa.shape[-2:]).reshape(nb, *xa.shape[-2:]).contiguous()
    bt = xb.expand(*batch, *xb.shape[-2:]).reshape(nb, *xb.shape[-2:]).transpose(1, 2)
    out = ckernel.pair_covariance(a, bt.contiguous(), **params)  # bt: (nb, 3, Nb)
    return out.reshape(*batch, xa.shape[-2], xb.shape[-2])


#: Fused implementations by kernel :func:`structure`; :func:`fused_covariance` picks one.
FUSED: dict[tuple[type[Kernel], ...], Fused] = {
    structure(Matern32() * Sparse()): Fused(
        ckernel.DTYPES, "cpu", _compiled_enabled, _compiled_matern32_sparse
    ),
}


def has_fused(kernel: Kernel, dtype: torch.dtype, device: torch.device | str) -> bool:
    """Whether :func:`fused_covariance` has an implementation for these tensors."""
    impl = FUSED.get(structure(kernel))
    ok = impl is not None and dtype in impl.dtypes
    return ok and torch.device(device).type == impl.device_type and impl.enabled()


def fused_covariance(
    kernel: Kernel, xa: torch.Tensor, xb: torch.Tensor | Grid, theta: Mapping[str, torch.Tensor]
) -> Covariance | None:
    """The fused implementation that can evaluate ``kernel(xa, xb, theta)``, or None.

    One applies when :data:`FUSED` has the kernel's :func:`structure`, it is enabled, and
    the points, grid axes and the hyperparameters the kernel reads are tensors of its
    dtype on its device type that do not require gradients.
    """
    if not has_fused(kernel, xa.dtype, xa.device):
        return None
    tensors = [xa, *(xb.axes if isinstance(xb, Grid) else (xb,))]
    tensors += [theta.get(k) for k in ("sigma_f", *kernel.uses)]
    same = (isinstance(t, torch.Tensor) and t.dtype == xa.dtype for t in tensors)
    if all(same) and all(t.device == xa.device and not t.requires_grad for t in tensors):
        return FUSED[structure(kernel)].covariance
    return None


def covariance_backend() -> str:
    """``"compiled"`` or ``"torch"``: what evaluates ``matern32*sparse`` on float64 or
    float32 CPU tensors without gradient (the mapping hot path) with the current settings
    on this machine."""
    return "compiled" if _compiled_enabled() else "torch"


def make_kernel(spec: str | Kernel) -> Kernel:
    """Build a kernel from a spec string such as ``"matern32*sparse"``, or pass one through.

    Parameters
    ----------
    spec : str or Kernel
        Factor names joined by ``*``: ``matern32``, ``matern52``, ``se``, ``sparse``,
        ``thinplate`` (aliases: ``matern``, ``rbf``, ``compact``, ``tps``, ...).

    Raises
    ------
    InputError
        For an unknown name or an empty spec.

    Examples
    --------
    >>> make_kernel("matern32*sparse").name
    'matern32*sparse'
    """
    if isinstance(spec, Kernel):
        return spec
    if not isinstance(spec, str) or not spec.strip():
        raise InputError(f"`kernel` must be a kernel object or a spec string, got {spec!r}")
    factors = []
    for part in spec.lower().replace(" ", "").split("*"):
        if part not in _ALIASES:
            raise InputError(
                f"unknown kernel {part!r} in {spec!r}; known names: {sorted(set(_ALIASES))}"
            )
        factors.append(_ALIASES[part]())
    return factors[0] if len(factors) == 1 else Product(*factors)
