"""Where hyperparameter training searches: an SDF-aware parametrisation, scale-aware
bounds and a weak log-normal prior (used by :mod:`gpmap3d.training`).

**Parametrisation.** A signed-distance field has a unit gradient, so the roughness of
the GP prior is best told by the rms gradient magnitude of its draws,

    G = σ_f · √(3 κ),    κ = −c''(0),   c(r) ≈ 1 − κ r² / 2 near r = 0,

(each of the three partial derivatives of a draw has variance σ_f² κ). G is
dimensionless, hence the same at every scale: the paper's bunny values give G ≈ 11.5 for
``matern32*sparse`` at any grid :meth:`~gpmap3d.hyperparameters.Hyperparameters.for_grid`
scales them to. Training searches ``(gradient, ell_m, ell_s, noise_std)`` in
log-space and sets ``sigma_f = G / √(3 κ(ℓ))``; a name that is not trained keeps its
start's value (G when ``sigma_f`` is not trained, so that σ_f follows the lengths).

The targets (0 at hits, −gap at virtual points) only span the gap, so their likelihood
prefers rough, low-amplitude fields: trained freely (bounds start/1000 .. start×1000),
σ_f went to 0.0095 m and the length-scales to 58.9 m on the 3DMatch frames (an empty
mesh). Inside the bounds below, training all four stops at G = 1 (the lower bound) on
every data set tried: with one-block lengths on the 3DMatch frames and the sparse demo
scans, ℓ_m at its upper bound on the la3dm world, and near them on the bunny (G ≈ 1.3,
ℓ_m ≈ 1.7 blocks). That gave the most accurate but least complete 3DMatch mesh, a
better la3dm map (held-out AUC 0.836 against 0.744), an empty demo mesh and a worse
bunny (occupancy AUC 0.980 against 0.990, mesh 0.56 mm against 0.12 mm); choosing the
start by held-out likelihood does not change that. So :mod:`gpmap3d.training` trains
the noise only by default and holds the scale-aware lengths and G; pass ``train`` to
train the others by the likelihood, or ``select_gradient=True`` to choose G by the
held-out occupancy log-loss of cells the scans label themselves
(:mod:`gpmap3d.gradientselect`, which sees free space: better occupancy on the la3dm
world, worse meshes on the bunny and the 3DMatch frames).

**Bounds** follow the grid: length-scales from one block (shorter ones decorrelate
neighbouring hits) to the diagonal of an extended block (the largest distance a local
GP ever sees, so longer ones are not identified by the data); the noise from gap/1000
to gap/2 (beyond it the data cannot tell a hit from its virtual point); G from 1 (a
prior smoother than a unit-gradient field makes a signed distance improbable) to 100.

**Prior.** A weak log-normal prior centred on the scale-aware start (``for_grid``) with a
log-standard deviation of ln 10 for the lengths and the noise and ln 3 for G: a few nats
against the thousands of points a fit sees, so it only decides where the likelihood is
flat.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import torch

from .blocks import BlockGrid
from .exceptions import InputError
from .kernels import Hyperparameters, Kernel, thin_plate_radius

__all__ = [
    "SEARCH_NAMES",
    "TrainingPrior",
    "curvature",
    "default_prior",
    "gradient_scale",
    "hyperparameters_of",
]

#: The names training searches, in natural units: G replaces sigma_f.
SEARCH_NAMES = ("gradient", "ell_m", "ell_s", "noise_std")

#: Lowest and highest rms prior gradient allowed by default (a signed distance has 1).
GRADIENT_BOUNDS = (1.0, 100.0)


def curvature(kernel: Kernel, theta: Mapping[str, torch.Tensor]) -> torch.Tensor:
    """κ = −c''(0) of the kernel's correlation, 1/m², differentiable in ``theta``.

    From the second-order difference ``q(h) = 2 (1 − c(h)) / h²`` at ``h`` = 10⁻⁴ of the
    shortest length-scale, in float64, Richardson-extrapolated as ``2 q(h/2) − q(h)``
    (a Matérn 3/2's next term is cubic, so q(h) alone is off by about 10⁻⁴; this leaves
    about 10⁻⁸).
    """
    t64 = {
        k: v.to(torch.float64)
        if torch.is_tensor(v)
        else torch.tensor(float(v), dtype=torch.float64)
        for k, v in theta.items()
    }
    scales = [t64[k] for k in kernel.uses] or [torch.tensor(1.0, dtype=torch.float64)]
    radius = thin_plate_radius(kernel, {"ell_s": 1.0})
    if radius is not None and "ell_s" not in kernel.uses:
        scales.append(torch.tensor(radius, dtype=torch.float64))
    h = 1e-4 * torch.stack(scales).min()

    def q(step: torch.Tensor) -> torch.Tensor:
        return 2.0 * (1.0 - kernel.correlation(step, t64)) / step**2

    return 2.0 * q(h / 2) - q(h)


def gradient_scale(kernel: Kernel, theta: Mapping[str, torch.Tensor | float]) -> float:
    """The rms gradient magnitude G = σ_f √(3κ) of the prior's draws (dimensionless)."""
    t = {k: torch.as_tensor(float(v), dtype=torch.float64) for k, v in theta.items()}
    return float(t["sigma_f"] * torch.sqrt(3.0 * curvature(kernel, t)))


def hyperparameters_of(kernel: Kernel, search: Mapping[str, torch.Tensor]) -> dict:
    """The four hyperparameters (tensors) of a point of the search space."""
    theta = {k: v for k, v in search.items() if k != "gradient"}
    kappa = curvature(kernel, theta).to(search["gradient"].dtype)
    theta["sigma_f"] = search["gradient"] / torch.sqrt(3.0 * kappa)
    return theta


@dataclasses.dataclass(frozen=True)
class TrainingPrior:
    """Bounds and a weak log-normal prior on the search parameters.

    Attributes
    ----------
    bounds : dict
        ``{name: (low, high)}`` in natural units, for the names of :data:`SEARCH_NAMES`.
    center : dict
        Median of the log-normal prior of each name.
    log_std : dict
        Its standard deviation in log-space; a name absent here has no prior.
    """

    bounds: dict
    center: dict
    log_std: dict

    def log_density(self, search: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Σ −½ ((ln θ − ln center) / log_std)² over the searched names (nats, no constant)."""
        total = torch.zeros((), dtype=torch.float64)
        for k, v in search.items():
            if k in self.log_std:
                z = (torch.log(v.to(torch.float64)) - math.log(self.center[k])) / self.log_std[k]
                total = total - 0.5 * z * z
        return total

    def with_bounds(self, bounds: Mapping[str, tuple[float, float]] | None) -> TrainingPrior:
        """A copy with some bounds replaced (validated: names, 0 < low < high)."""
        new = dict(self.bounds)
        for k, b in dict(bounds or {}).items():
            if k == "sigma_f":
                raise InputError(
                    "training searches the prior's rms gradient `gradient` (sigma_f follows "
                    "the length-scales); bound 'gradient' instead of 'sigma_f'"
                )
            if k not in SEARCH_NAMES:
                raise InputError(f"unknown bound {k!r}; valid names are {list(SEARCH_NAMES)}")
            try:
                lo, hi = (float(x) for x in b)
            except (TypeError, ValueError):
                raise InputError(f"bounds[{k!r}] must be a (low, high) pair, got {b!r}") from None
            if not 0 < lo < hi < math.inf:
                raise InputError(f"bounds[{k!r}] must satisfy 0 < low < high, got {(lo, hi)}")
            new[k] = (lo, hi)
        return dataclasses.replace(self, bounds=new)


def default_prior(kernel: Kernel, grid: BlockGrid, gap: float) -> TrainingPrior:
    """The scale-aware bounds and weak prior of the module docstring for this grid and gap."""
    res, ext = grid.resolution, 3.0 * math.sqrt(3.0) * grid.block_size
    start = Hyperparameters.for_grid(res, grid.block_size, gap)
    bounds = {
        "gradient": GRADIENT_BOUNDS,
        "ell_m": (grid.block_size, ext),
        "ell_s": (grid.block_size, ext),
        "noise_std": (gap * 1e-3, gap / 2),
    }
    if thin_plate_radius(kernel, {"ell_s": 1.0}) is not None:
        # A thin-plate radius must cover an extended block to stay a valid covariance.
        bounds["ell_s"] = (ext, 4.0 * ext)
    center = {
        "gradient": gradient_scale(kernel, start.to_dict()),
        "ell_m": start.ell_m,
        "ell_s": max(start.ell_s, bounds["ell_s"][0]),
        "noise_std": start.noise_std,
    }
    ln10, ln3 = math.log(10.0), math.log(3.0)
    log_std = {"gradient": ln3, "ell_m": ln10, "ell_s": ln10, "noise_std": ln10}
    return TrainingPrior(bounds, center, log_std)
