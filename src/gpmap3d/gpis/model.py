"""GPIS: Gaussian-process implicit surfaces of single objects (Gandler 2017).

Pipeline (Sec. 3.2.1): validate and normalise the cloud → add topology points →
choose a kernel (SE, Matérn 5/2 or thin-plate with R = the largest pairwise distance)
→ fit an exact GP or SGPR (Titsias' collapsed bound), hyperparameters and inducing
inputs by L-BFGS-B → posterior mean and variance anywhere → marching-cubes mesh of the
zero level set, coloured by variance; occupancy p(inside) = Φ(−μ/σ).

Sign convention: **negative inside**, as in the thesis (Eq. 2.14) and the GPIS
literature; `GPMap` uses the opposite (positive inside) convention of the mapping
paper. Values are returned in the input's units (the normalised function times the
normalisation scale), so near the surface the mean is about a signed distance.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import scipy.special
import torch

from .. import localgp
from .._validation import as_points, check_choice, check_int, check_positive
from ..config import settings
from ..exceptions import InputError, NotFittedError
from ..kernels import Kernel, ThinPlate, make_kernel
from ..optim import minimise
from ..surface import marching_cubes_cells
from ..types import Mesh, Prediction
from .inducing import initial_inducing
from .preprocess import (
    Normalisation,
    check_cloud,
    estimate_normals,
    parse_topology,
    topology_points,
)
from .sgpr import SGPRState, sgpr_bound, sgpr_predict

__all__ = ["DEFAULT_BOUNDS", "GPIS", "GridPrediction"]

logger = logging.getLogger(__name__)

_KERNELS = {
    "se": "se",
    "rbf": "se",
    "matern52": "matern52",
    "matern32": "matern32",
    "thinplate": "thinplate",
    "tps": "thinplate",
    "thin-plate": "thinplate",
}
#: Bounds of the trained hyperparameters, normalised units (override with ``bounds=``).
DEFAULT_BOUNDS = {"sigma_f": (0.05, 20.0), "ell_m": (0.05, 4.0), "noise_std": (1e-3, 1.0)}


class GridPrediction(NamedTuple):
    """The posterior on a regular grid of cell centres.

    Attributes
    ----------
    ijk : (C, 3) int64
        Lattice indices; centres at ``(ijk + 0.5) * resolution``.
    xyz : (C, 3) float64
        Cell centres, input units.
    mean, var : (C,) float64
        Implicit function (negative inside) and its variance.
    occupancy : (C,) float64
        p(inside) = Φ(−mean / sqrt(var)).
    resolution : float
    shape : tuple of int
        Cells per axis.
    """

    ijk: np.ndarray
    xyz: np.ndarray
    mean: np.ndarray
    var: np.ndarray
    occupancy: np.ndarray
    resolution: float
    shape: tuple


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


def _near_sign_change(mean: np.ndarray) -> np.ndarray:
    """Cells (same shape) with a 26-neighbour of the other sign (or zero)."""
    neg = mean < 0
    near = mean == 0
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                near |= neg != np.roll(neg, (dx, dy, dz), axis=(0, 1, 2))
    return near


class GPIS:
    """Gaussian-process implicit surface of one object, exact or sparse (SGPR).

    Parameters
    ----------
    kernel : {"matern52", "se", "thinplate"} or Kernel
        Covariance. The thin-plate radius R is 1.1 × the largest pairwise distance of the
        (normalised) training inputs (the thesis uses the distance itself; the margin keeps
        the matrices positive definite), or the diagonal of the inducing inputs' box when
        those are optimised, whichever is larger.
    model : {"sgpr", "exact"}
    num_inducing : int
        Inducing inputs of SGPR (at most the number of object points).
    inducing_init : {"kmeans", "fps"}
        k-means centres or farthest-point samples of the training inputs.
    optimize_inducing : bool
        Optimise the inducing inputs with the hyperparameters (on the bound). Off by
        default: on the duck it cost 5-7x the time for no gain over k-means centres.
    topology : str
        See :mod:`gpmap3d.gpis.preprocess`; default "auto".
    sphere_radius, n_sphere, normal_offset : float, int, float
        Geometry of the topology points, in normalised units (the cloud fits the unit ball).
    topology_noise : float
        Fixed noise standard deviation of the topology points (normalised units).
    hyperparameters : dict, optional
        Starting values in normalised units: ``sigma_f`` (1.0), ``lengthscale`` (0.5),
        ``noise_std`` (0.01; one per sensor label after fitting).
    bounds : dict, optional
        ``{"sigma_f" | "ell_m" | "noise_std": (low, high)}`` in normalised units, replacing
        :data:`DEFAULT_BOUNDS`. Inducing inputs stay in the box ``[-sphere_radius,
        sphere_radius]³``.
    train : bool
        Optimise hyperparameters (and inducing inputs); else use the starting values.
    maxiter : int
        L-BFGS-B iterations.
    seed : int

    Examples
    --------
    >>> import numpy as np
    >>> from gpmap3d.gpis import GPIS
    >>> d = np.random.default_rng(0).normal(size=(400, 3))
    >>> pts = d / np.linalg.norm(d, axis=1, keepdims=True)       # a unit sphere
    >>> g = GPIS(num_inducing=60, seed=0).fit(pts)
    >>> mean, var = g.predict([[0, 0, 0], [0, 0, 2.0]])
    >>> bool(mean[0] < 0 < mean[1])                               # negative inside
    True
    """

    def __init__(
        self,
        kernel: str | Kernel = "matern52",
        model: str = "sgpr",
        num_inducing: int = 300,
        *,
        inducing_init: str = "kmeans",
        optimize_inducing: bool = False,
        topology: str = "auto",
        sphere_radius: float = 2.0,
        n_sphere: int = 64,
        normal_offset: float = 0.1,
        topology_noise: float = 0.05,
        hyperparameters: dict | None = None,
        bounds: dict | None = None,
        train: bool = True,
        maxiter: int = 200,
        seed: int = 0,
        dtype: str = "float64",
        device: str = "cpu",
    ) -> None:
        self.kernel = kernel
        self.model = model
        self.num_inducing = num_inducing
        self.inducing_init = inducing_init
        self.optimize_inducing = optimize_inducing
        self.topology = topology
        self.sphere_radius = sphere_radius
        self.n_sphere = n_sphere
        self.normal_offset = normal_offset
        self.topology_noise = topology_noise
        self.hyperparameters = hyperparameters
        self.bounds = bounds
        self.train = train
        self.maxiter = maxiter
        self.seed = seed
        self.dtype = dtype
        self.device = device

    # ------------------------------------------------------------------ fitting
    def _validate(self) -> None:
        check_choice(self.model, "model", ("sgpr", "exact"))
        if not isinstance(self.kernel, Kernel):
            check_choice(str(self.kernel).lower(), "kernel", tuple(_KERNELS))
        check_int(self.num_inducing, "num_inducing")
        check_choice(self.inducing_init, "inducing_init", ("kmeans", "fps"))
        check_positive(self.sphere_radius, "sphere_radius")
        check_int(self.n_sphere, "n_sphere")
        check_positive(self.normal_offset, "normal_offset")
        check_positive(self.topology_noise, "topology_noise")
        check_int(self.maxiter, "maxiter")
        check_choice(self.dtype, "dtype", ("float64", "float32"))

    def fit(self, points, normals=None, *, labels: Sequence | None = None, interior=None) -> GPIS:
        """Fit the implicit surface of one object.

        Parameters
        ----------
        points : (N, 3) array
            Surface points (input units), possibly noisy and incomplete.
        normals : (N, 3) array, optional
            Outward normals (any length; normalised here).
        labels : (N,) sequence, optional
            Sensor of each point (e.g. "visual", "tactile"); each gets its own noise level.
        interior : (K, 3) array, optional
            Points known to be inside (for the "interior" topology mode).

        Returns
        -------
        self

        Raises
        ------
        InputError
            Bad or degenerate input, fewer points than inducing inputs, and so on,
            before any work.
        """
        t0 = time.perf_counter()
        self._validate()
        pts = check_cloud(points)
        n = len(pts)
        nrm = None
        if normals is not None:
            nrm = as_points(normals, "normals")
            if nrm.shape != pts.shape:
                raise InputError(f"`normals` must have shape {pts.shape}, got {nrm.shape}")
            length = np.linalg.norm(nrm, axis=1)
            if np.any(length == 0):
                raise InputError(f"normal {int(np.flatnonzero(length == 0)[0])} has zero length")
            nrm = nrm / length[:, None]
        if labels is None:
            group = np.zeros(n, dtype=np.int64)
            self.labels_ = ["points"]
        else:
            lab = np.asarray(labels)
            if lab.shape != (n,):
                raise InputError(f"`labels` must have shape ({n},), got {lab.shape}")
            self.labels_, group = (list(v) for v in np.unique(lab, return_inverse=True))
            self.labels_ = [str(v) for v in self.labels_]
            group = np.asarray(group, dtype=np.int64)
        if self.model == "sgpr" and self.num_inducing > n:
            raise InputError(
                f"fewer object points ({n}) than inducing inputs ({self.num_inducing}): "
                "lower num_inducing or use model='exact'"
            )
        modes = parse_topology(
            self.topology, nrm is not None or self.topology == "auto", interior is not None
        )
        norm = Normalisation.of(pts)
        u = norm.forward(pts)
        self.normals_estimated_ = "normals" in modes and nrm is None
        if self.normals_estimated_:
            nrm = estimate_normals(u)
        inner = None if interior is None else norm.forward(as_points(interior, "interior"))
        Xt, yt, src = topology_points(
            u,
            nrm,
            modes,
            sphere_radius=self.sphere_radius,
            n_sphere=self.n_sphere,
            normal_offset=self.normal_offset,
            interior=inner,
        )
        X = np.concatenate([u, Xt])
        y = np.concatenate([np.zeros(n), yt])
        n_groups = len(self.labels_)
        # Offset points share the noise group of their surface point; the rest get the
        # fixed topology noise (group n_groups).
        group = np.concatenate([group, np.where(src >= 0, group[np.maximum(src, 0)], n_groups)])
        kernel = self._make_kernel(X)
        if self.model == "exact":
            need = 8 * len(X) ** 2 * 4
            limit = settings.max_grid_bytes
            if need > limit:
                raise InputError(
                    f"an exact GP on {len(X)} points needs about {need / 2**30:.1f} GiB "
                    f"(limit {limit / 2**30:.1f} GiB, config.settings.max_grid_bytes): "
                    "use model='sgpr'"
                )
        dtype = torch.float64 if self.dtype == "float64" else torch.float32
        dev = torch.device(self.device)
        Xt_ = torch.as_tensor(X, dtype=dtype, device=dev)
        yt_ = torch.as_tensor(y, dtype=dtype, device=dev)
        group_t = torch.as_tensor(group, device=dev)
        init = {"sigma_f": 1.0, "lengthscale": 0.5, "noise_std": 0.01}
        init.update(self.hyperparameters or {})
        params: dict = {
            "sigma_f": float(init["sigma_f"]),
            "noise_std": np.full(n_groups, float(init["noise_std"])),
        }
        if "ell_m" in kernel.uses:
            params["ell_m"] = float(init["lengthscale"])
        Z0 = None
        if self.model == "sgpr":
            Z0 = initial_inducing(X, self.num_inducing, self.inducing_init, self.seed)
            if self.optimize_inducing and self.train:
                params["Z"] = Z0
        fixed_noise = torch.tensor([self.topology_noise**2], dtype=dtype, device=dev)

        def theta_of(p):
            th = {"sigma_f": torch.as_tensor(p["sigma_f"], dtype=dtype, device=dev)}
            if "ell_m" in p:
                th["ell_m"] = torch.as_tensor(p["ell_m"], dtype=dtype, device=dev)
            noise = torch.cat(
                [torch.as_tensor(p["noise_std"], dtype=dtype, device=dev) ** 2, fixed_noise]
            )
            return th, noise[group_t]

        def objective(p):
            th, noise_var = theta_of(p)
            if self.model == "sgpr":
                Z = p["Z"] if "Z" in p else torch.as_tensor(Z0, dtype=dtype, device=dev)
                bound, _ = sgpr_bound(Xt_, yt_, noise_var, Z, kernel, th)
            else:
                gps = localgp.fit(
                    Xt_[None],
                    yt_[None],
                    torch.ones_like(yt_, dtype=torch.bool)[None],
                    kernel,
                    {**th, "noise_std": torch.sqrt(noise_var)[None]},
                )
                bound = localgp.log_marginal_likelihood(gps)[0]
            return -bound / len(X)

        positive = {"sigma_f", "ell_m", "noise_std"} & set(params)
        # Bounds in normalised units (the object fits the unit ball, targets are ±1): wide
        # enough for any object, tight enough to keep the optimiser out of the degenerate
        # limits (an interpolating, noise-free, polynomial-like fit) it otherwise runs to.
        bounds = {**DEFAULT_BOUNDS, "Z": (-self.sphere_radius, self.sphere_radius)}
        bounds.update(self.bounds or {})
        if self.train:
            res = minimise(
                objective,
                params,
                positive=positive,
                bounds=bounds,
                maxiter=self.maxiter,
                dtype=dtype,
                device=dev,
            )
            params = {**params, **res.params}
            self.history_ = [-v * len(X) for v in res.history]
            self.converged_ = res.success
        else:
            with torch.no_grad():
                self.history_ = [
                    -float(
                        objective(
                            {
                                k: torch.as_tensor(v, dtype=dtype, device=dev)
                                for k, v in params.items()
                            }
                        )
                    )
                    * len(X)
                ]
            self.converged_ = True
        # The posterior with the final parameters, for prediction.
        with torch.no_grad():
            th, noise_var = theta_of(params)
            if self.model == "sgpr":
                Z = torch.as_tensor(params.get("Z", Z0), dtype=dtype, device=dev)
                _, self._state = sgpr_bound(Xt_, yt_, noise_var, Z, kernel, th)
                self.inducing_points_ = norm.inverse(Z.cpu().numpy())
            else:
                self._state = localgp.fit(
                    Xt_[None],
                    yt_[None],
                    torch.ones_like(yt_, dtype=torch.bool)[None],
                    kernel,
                    {**th, "noise_std": torch.sqrt(noise_var)[None]},
                )
                self.inducing_points_ = None
        self.kernel_ = kernel
        self.normalisation_ = norm
        self.topology_modes_ = modes
        self.n_points_ = n
        self.n_train_ = len(X)
        self.training_inputs_ = X
        noise = np.atleast_1d(params["noise_std"])
        self.hyperparameters_ = {
            "sigma_f": float(params["sigma_f"]),
            **({"lengthscale": float(params["ell_m"])} if "ell_m" in params else {}),
            **({"R": kernel.radius} if isinstance(kernel, ThinPlate) else {}),
            "noise_std": dict(zip(self.labels_, map(float, noise), strict=True)),
            "topology_noise_std": self.topology_noise,
        }
        self._dtype, self._device = dtype, dev
        self.fit_seconds_ = time.perf_counter() - t0
        return self

    def _make_kernel(self, X: np.ndarray) -> Kernel:
        if isinstance(self.kernel, Kernel):
            return self.kernel
        name = _KERNELS[str(self.kernel).lower()]
        if name == "thinplate":
            # The thesis's R is the largest pairwise distance. We add 10%: at exactly that
            # distance the matrix of points on opposite sides of the object has negative
            # eigenvalues (about -4e-6 of the largest, measured on a noisy sphere) that the
            # jitter ladder cannot absorb; with the margin it is positive definite.
            R = 1.1 * _max_pairwise_distance(X)
            if self.model == "sgpr" and self.optimize_inducing and self.train:
                # Inducing inputs may move anywhere in their box; R must cover it, or the
                # truncated kernel is not positive definite there.
                R = max(R, 2.0 * np.sqrt(3.0) * self.sphere_radius)
            if not R > 0:
                raise InputError("the thin-plate kernel needs at least two distinct points (R = 0)")
            return ThinPlate(radius=R)
        return make_kernel(name)

    # ------------------------------------------------------------------ prediction
    def _check_fitted(self) -> None:
        if not hasattr(self, "_state"):
            raise NotFittedError("this GPIS is not fitted yet: call fit() first")

    def _predict_normalised(
        self, u: np.ndarray, *, variance: bool = True, chunk: int = 50_000
    ) -> tuple[np.ndarray, np.ndarray | None]:
        means, vars_ = [np.zeros(0)], [np.zeros(0)]
        with torch.no_grad():
            for i in range(0, len(u), chunk):
                q = torch.as_tensor(u[i : i + chunk], dtype=self._dtype, device=self._device)
                if isinstance(self._state, SGPRState):
                    m, v = sgpr_predict(self._state, q, variance=variance)
                else:
                    m, v = localgp.predict(self._state, q[None])
                    m, v = m[0], v[0]
                means.append(m.cpu().numpy().astype(np.float64))
                if variance:
                    vars_.append(v.cpu().numpy().astype(np.float64))
        return np.concatenate(means), (np.concatenate(vars_) if variance else None)

    def predict(self, xyz) -> Prediction:
        """Posterior mean (negative inside) and variance at points (M, 3), in input units."""
        self._check_fitted()
        xyz = as_points(xyz, "xyz", allow_empty=True)
        m, v = self._predict_normalised(self.normalisation_.forward(xyz))
        s = self.normalisation_.scale
        return Prediction(m * s, v * s * s)

    def occupancy(self, xyz) -> np.ndarray:
        """p(inside) = Φ(−μ/σ) at points (M, 3)."""
        mean, var = self.predict(xyz)
        return scipy.special.ndtr(-mean / np.sqrt(var))

    def default_resolution(self) -> float:
        """1/64 of the longest side of the object's bounding box."""
        self._check_fitted()
        u = self.training_inputs_[: self.n_points_]
        extent = self.normalisation_.scale * (u.max(axis=0) - u.min(axis=0))
        return float(extent.max()) / 64.0

    def grid(
        self, resolution: float | None = None, *, padding: float = 0.15, variance: str = "all"
    ) -> GridPrediction:
        """The posterior on the cells of a grid around the object.

        Parameters
        ----------
        resolution : float, optional
            Cell edge, input units (default :meth:`default_resolution`).
        padding : float
            Margin around the bounding box, as a fraction of its longest side.
        variance : {"all", "surface"}
            Compute the variance at every cell, or only at cells next to a sign change of
            the mean (enough for a mesh; elsewhere it and the occupancy are NaN).

        Raises
        ------
        InputError
            If the grid would need more than ``config.settings.max_grid_bytes`` (the
            estimate is in the message).
        """
        self._check_fitted()
        check_choice(variance, "variance", ("all", "surface"))
        if resolution is None:
            res = self.default_resolution()
        else:
            res = check_positive(resolution, "resolution")
        pts = self.normalisation_.inverse(self.training_inputs_[: self.n_points_])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        pad = padding * float((hi - lo).max())
        a = np.floor((lo - pad) / res).astype(np.int64)
        b = np.ceil((hi + pad) / res).astype(np.int64)
        shape = tuple(int(v) for v in (b - a + 1))
        n_cells = int(np.prod(shape, dtype=np.float64))
        need = n_cells * 8 * 12  # ijk, xyz, mean, var, occupancy and temporaries, float64
        if need > settings.max_grid_bytes:
            raise InputError(
                f"a grid of {shape[0]}x{shape[1]}x{shape[2]} = {n_cells:,} cells at resolution "
                f"{res:g} needs about {need / 2**30:.1f} GiB (limit "
                f"{settings.max_grid_bytes / 2**30:.1f} GiB, config.settings.max_grid_bytes): "
                "use a coarser resolution"
            )
        axes = [np.arange(a[k], b[k] + 1) for k in range(3)]
        ijk = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        xyz = (ijk + 0.5) * res
        if variance == "all":
            mean, var = self.predict(xyz)
        else:
            u = self.normalisation_.forward(xyz)
            s = self.normalisation_.scale
            mean = self._predict_normalised(u, variance=False)[0] * s
            near = _near_sign_change(mean.reshape(shape)).reshape(-1)
            var = np.full(len(mean), np.nan)
            var[near] = self._predict_normalised(u[near])[1] * s * s
        occ = scipy.special.ndtr(-mean / np.sqrt(var))
        return GridPrediction(ijk, xyz, mean, var, occ, res, shape)

    def mesh(
        self, resolution: float | None = None, *, variance_threshold: float | None = None
    ) -> Mesh:
        """Marching-cubes mesh of the zero level set, with the variance at each vertex.

        Parameters
        ----------
        resolution : float, optional
            Grid cell, input units; None: :meth:`default_resolution`.
        variance_threshold : float, optional
            Leave out cells with a larger variance (input units²).
        """
        g = self.grid(resolution, variance="surface")
        known = np.isfinite(g.var)
        valid = known if variance_threshold is None else known & (g.var <= variance_threshold)
        # marching_cubes_cells orients faces towards larger values: pass −mean (inside high).
        return marching_cubes_cells(
            g.resolution, g.ijk, -g.mean, valid=valid, var=np.where(known, g.var, 0.0), level=0.0
        )
