"""Training a GPIS: hyperparameter names, the kernel, the objective and the posterior.

:meth:`gpmap3d.gpis.GPIS.fit` runs, on a :class:`~gpmap3d.gpis.preprocess.TrainingSet`:

1. :func:`check_hyperparameters` — starting values and bounds, by the names
   :class:`gpmap3d.GPMap` uses (``sigma_f``, ``ell_m``, ``ell_s``, ``noise_std``), in
   normalised units (the object scaled into the unit ball);
2. :func:`object_kernel` — the covariance, with the thin-plate radius from the data;
3. :class:`Objective` — SGPR's collapsed bound (Titsias 2009; Gandler 2017, Eq. 2.35)
   or the exact log marginal likelihood, as a function of named parameters;
4. :func:`train` — L-BFGS-B on the objective (:func:`gpmap3d.optim.minimise`);
5. :meth:`Objective.evidence` once more at the final parameters, without gradients: its
   factorisation is the posterior used for prediction (the GP is factorised once);
6. :func:`report_hyperparameters` — the fitted values in input units.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

from .. import localgp
from .._validation import check_positive
from ..config import settings
from ..exceptions import InputError
from ..kernels import Kernel, ThinPlate, make_kernel, thin_plate_radius
from ..localgp import LocalGPs
from ..optim import minimise
from .preprocess import TrainingSet
from .sgpr import SGPRState, sgpr_bound

__all__ = [
    "DEFAULT_BOUNDS",
    "DEFAULT_HYPERPARAMETERS",
    "KERNELS",
    "Objective",
    "check_exact_size",
    "check_hyperparameters",
    "hyperparameter_names",
    "object_kernel",
    "report_hyperparameters",
    "train",
]

#: Kernel names GPIS accepts, and the kernel each one means.
KERNELS = {
    "se": "se",
    "rbf": "se",
    "matern52": "matern52",
    "matern32": "matern32",
    "thinplate": "thinplate",
    "tps": "thinplate",
    "thin-plate": "thinplate",
}
#: Starting values, normalised units (override with ``hyperparameters=``). ``ell_s`` is
#: read only by kernels that use it (a compact factor, a thin-plate kernel without radius).
DEFAULT_HYPERPARAMETERS = {"sigma_f": 0.5, "ell_m": 0.5, "ell_s": 1.0, "noise_std": 0.01}
#: Bounds of the trained hyperparameters, normalised units (override with ``bounds=``).
#: The object fits the unit ball and the targets are ±1: wide enough for any object,
#: tight enough to keep L-BFGS-B out of the degenerate limits (an interpolating,
#: noise-free, polynomial-like fit) it otherwise runs to.
DEFAULT_BOUNDS = {
    "sigma_f": (0.05, 20.0),
    "ell_m": (0.05, 4.0),
    "ell_s": (0.05, 4.0),
    "noise_std": (1e-3, 1.0),
}


def hyperparameter_names(kernel: str | Kernel) -> tuple[str, ...]:
    """The trained hyperparameters of a GPIS with this kernel, in optimiser order.

    ``("sigma_f", "noise_std", *length scales)``: the length scales the kernel reads
    (``ell_m`` for SE and Matérn; none for the thin-plate kernel, whose radius is set
    from the data).
    """
    if isinstance(kernel, Kernel):
        uses = kernel.uses
    else:
        name = KERNELS[str(kernel).lower()]
        uses = () if name == "thinplate" else make_kernel(name).uses
    return ("sigma_f", "noise_std", *uses)


def check_hyperparameters(
    values: Mapping | None, bounds: Mapping | None, names: tuple[str, ...]
) -> tuple[dict[str, float], dict[str, tuple[float, float]]]:
    """Starting values and bounds of the hyperparameters ``names``, checked.

    Parameters
    ----------
    values : dict, optional
        ``{name: value}``, normalised units; missing names get
        :data:`DEFAULT_HYPERPARAMETERS`.
    bounds : dict, optional
        ``{name: (low, high)}``, normalised units; missing names get :data:`DEFAULT_BOUNDS`.
    names : tuple of str
        The accepted names (:func:`hyperparameter_names`).

    Returns
    -------
    init : dict
        ``{name: float}`` for every name.
    box : dict
        ``{name: (low, high)}`` for every name.

    Raises
    ------
    InputError
        An argument that is not a dict, a key not in ``names`` (the message lists the
        accepted keys), a value that is not positive, or bounds not ``0 < low < high``.
    """
    for arg, given in (("hyperparameters", values), ("bounds", bounds)):
        if given is None:
            continue
        if not isinstance(given, Mapping):
            raise InputError(f"`{arg}` must be a dict, got {type(given).__name__}")
        unknown = sorted(set(given) - set(names), key=str)
        if unknown:
            hint = ""
            if "lengthscale" in unknown:
                hint = " (`lengthscale` is now called `ell_m`)"
            elif names == ("sigma_f", "noise_std"):
                hint = " (no length scale is trained: the thin-plate radius is set from the data)"
            raise InputError(
                f"unknown key(s) {unknown} in `{arg}`; accepted keys: {list(names)}{hint}"
            )
    init = {k: DEFAULT_HYPERPARAMETERS[k] for k in names}
    for k, v in (values or {}).items():
        init[k] = check_positive(v, f"hyperparameters['{k}']")
    box = {k: DEFAULT_BOUNDS[k] for k in names}
    for k, b in (bounds or {}).items():
        try:
            lo, hi = (float(v) for v in b)
        except (TypeError, ValueError):
            raise InputError(f"`bounds['{k}']` must be a pair (low, high), got {b!r}") from None
        if not 0 < lo < hi < np.inf:
            raise InputError(f"`bounds['{k}']` must satisfy 0 < low < high, got {(lo, hi)}")
        box[k] = (lo, hi)
    return init, box


def check_exact_size(n_train: int) -> None:
    """Refuse an exact GP whose covariance would not fit ``settings.max_grid_bytes``."""
    need = 8 * n_train**2 * 4
    limit = settings.max_grid_bytes
    if need > limit:
        raise InputError(
            f"an exact GP on {n_train} points needs about {need / 2**30:.1f} GiB "
            f"(limit {limit / 2**30:.1f} GiB, config.settings.max_grid_bytes): "
            "use model='sgpr'"
        )


def _max_pairwise_distance(X: np.ndarray) -> float:
    """Largest pairwise distance, over the convex-hull vertices (exact, fast)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        V = X[ConvexHull(X).vertices]
    except (QhullError, ValueError):
        V = X
    if len(V) > 4000:
        V = V[np.random.default_rng(0).choice(len(V), 4000, replace=False)]
    d2 = ((V[:, None, :] - V[None, :, :]) ** 2).sum(-1)
    return float(np.sqrt(d2.max()))


def object_kernel(spec: str | Kernel, X: np.ndarray, *, inducing_box: float | None) -> Kernel:
    """The covariance of a GPIS on normalised inputs ``X`` (T, 3).

    Parameters
    ----------
    spec : str or Kernel
        A name of :data:`KERNELS`, or a kernel used as it is.
    X : (T, 3) array
        Training inputs, normalised.
    inducing_box : float, optional
        Half-edge of the box the inducing inputs may move in when they are optimised
        (None when they are fixed): the thin-plate radius must cover it.
    """
    if isinstance(spec, Kernel):
        return spec
    name = KERNELS[str(spec).lower()]
    if name != "thinplate":
        return make_kernel(name)
    # The thesis's R is the largest pairwise distance. We add 10%: at exactly that
    # distance the matrix of points on opposite sides of the object has negative
    # eigenvalues (about -4e-6 of the largest, measured on a noisy sphere) that the
    # jitter ladder cannot absorb; with the margin it is positive definite.
    R = 1.1 * _max_pairwise_distance(X)
    if inducing_box is not None:
        # Inducing inputs may move anywhere in their box; R must cover it, or the
        # truncated kernel is not positive definite there.
        R = max(R, 2.0 * np.sqrt(3.0) * inducing_box)
    if not R > 0:
        raise InputError("the thin-plate kernel needs at least two distinct points (R = 0)")
    return ThinPlate(radius=R)


class Objective:
    """The training objective of one GPIS problem, as a function of named parameters.

    Parameters (natural, normalised units): ``sigma_f``; ``noise_std`` (G,), one per
    sensor label; the kernel's length scales; ``Z`` (M, 3) when the inducing inputs are
    trained. The topology points have the fixed noise ``topology_noise``.

    Parameters
    ----------
    data : TrainingSet
    kernel : Kernel
    Z0 : (M, 3) array or None
        Initial inducing inputs (SGPR), or None for the exact GP.
    topology_noise : float
    dtype, device
        Torch precision and device of the computation.
    """

    def __init__(
        self,
        data: TrainingSet,
        kernel: Kernel,
        Z0: np.ndarray | None,
        *,
        topology_noise: float,
        dtype: torch.dtype,
        device: torch.device,
    ) -> None:
        self.kernel, self.Z0, self.dtype, self.device = kernel, Z0, dtype, device
        self.n = len(data.X)
        self.X = self._t(data.X)  # (T, 3)
        self.y = self._t(data.y)  # (T,)
        self.group = torch.as_tensor(data.group, device=device)  # (T,)
        self.fixed_noise_var = self._t([topology_noise**2])  # (1,)

    def _t(self, a) -> torch.Tensor:
        return torch.as_tensor(a, dtype=self.dtype, device=self.device)

    def initial(
        self, init: Mapping[str, float], names: tuple[str, ...], n_labels: int, *, train_z: bool
    ) -> dict:
        """Starting parameters, in the order the optimiser sees them (it matters to it)."""
        params: dict = {k: float(init[k]) for k in names}
        params["noise_std"] = np.full(n_labels, float(init["noise_std"]))
        if train_z:
            params["Z"] = self.Z0
        return params

    def _theta(self, p: Mapping) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """Kernel hyperparameters and the noise variance (T,) of every input."""
        theta = {k: self._t(v) for k, v in p.items() if k not in ("noise_std", "Z")}
        noise = torch.cat([self._t(p["noise_std"]) ** 2, self.fixed_noise_var])
        return theta, noise[self.group]

    def evidence(self, p: Mapping) -> tuple[torch.Tensor, SGPRState | LocalGPs]:
        """The SGPR bound or exact log marginal likelihood (0-d), and the posterior state."""
        theta, noise_var = self._theta(p)
        if self.Z0 is not None:
            Z = self._t(p["Z"]) if "Z" in p else self._t(self.Z0)  # (M, 3)
            return sgpr_bound(self.X, self.y, noise_var, Z, self.kernel, theta)
        gps = localgp.fit(
            self.X[None],
            self.y[None],
            torch.ones_like(self.y, dtype=torch.bool)[None],
            self.kernel,
            {**theta, "noise_std": torch.sqrt(noise_var)[None]},
        )
        return localgp.log_marginal_likelihood(gps)[0], gps

    def loss(self, p: Mapping) -> torch.Tensor:
        """What L-BFGS-B minimises: minus the evidence per training input."""
        return -self.evidence(p)[0] / self.n

    def posterior(self, p: Mapping) -> tuple[float, SGPRState | LocalGPs]:
        """The evidence and the posterior state at the final parameters, without gradients."""
        with torch.no_grad():
            value, state = self.evidence(p)
        return float(value), state


def train(
    objective: Objective,
    params: dict,
    bounds: Mapping[str, tuple[float, float]],
    *,
    maxiter: int,
) -> tuple[dict, list[float], bool]:
    """L-BFGS-B on ``objective``; log-transformed positive hyperparameters in ``bounds``.

    Returns
    -------
    params : dict
        The fitted parameters (natural units).
    history : list of float
        The evidence (bound or LML) at the start and after each iteration.
    converged : bool
    """
    res = minimise(
        objective.loss,
        params,
        positive=set(params) - {"Z"},
        bounds=bounds,
        maxiter=maxiter,
        dtype=objective.dtype,
        device=objective.device,
    )
    return {**params, **res.params}, [-v * objective.n for v in res.history], res.success


def report_hyperparameters(
    params: Mapping, kernel: Kernel, labels: list[str], topology_noise: float, scale: float
) -> dict:
    """The hyperparameters as ``hyperparameters_`` shows them, times ``scale``.

    ``scale`` = the normalisation scale gives input units (length scales, ``sigma_f``
    and noise standard deviations all scale with the object); 1 gives normalised units.
    ``noise_std`` is ``{label: value}``; the thin-plate radius is ``ell_s``.
    """
    out = {"sigma_f": float(params["sigma_f"]) * scale}
    out.update({k: float(params[k]) * scale for k in kernel.uses})
    radius = thin_plate_radius(kernel, params)
    if radius is not None and "ell_s" not in out:
        out["ell_s"] = radius * scale
    noise = np.atleast_1d(params["noise_std"])
    out["noise_std"] = {k: float(v) * scale for k, v in zip(labels, noise, strict=True)}
    out["topology_noise_std"] = topology_noise * scale
    return out
