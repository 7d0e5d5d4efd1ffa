"""GPIS: Gaussian-process implicit surfaces of single objects (Gandler 2017).

Pipeline (Sec. 3.2.1): validate and normalise the cloud, add topology points
(:mod:`~gpmap3d.gpis.preprocess`) → choose a kernel and fit an exact GP or SGPR
(Titsias' collapsed bound), hyperparameters and inducing inputs by L-BFGS-B
(:mod:`~gpmap3d.gpis.fitting`) → posterior mean and variance anywhere → marching-cubes
mesh of the zero level set, coloured by variance; occupancy p(inside) = Φ(μ/σ).

Sign convention: **positive inside**, as :class:`gpmap3d.GPMap` and
:class:`gpmap3d.types.Prediction` (the thesis, Eq. 2.14, has the opposite sign). Values
are returned in the input's units (the normalised function times the normalisation
scale), so near the surface the mean is about a signed distance.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
import scipy.special
import torch

from .._validation import (
    MAX_RELATIVE,
    as_points,
    check_bounded,
    check_choice,
    check_int,
    check_positive,
    check_variance_threshold,
)
from ..config import settings
from ..exceptions import InputError, NotFittedError
from ..kernels import Kernel
from ..nbv import TouchPlanning
from ..surface import marching_cubes_cells
from ..types import Mesh, Prediction
from ..viewer.mixin import ViewerMixin
from .fitting import (
    DEFAULT_BOUNDS,
    KERNELS,
    Objective,
    check_exact_size,
    check_hyperparameters,
    hyperparameter_names,
    object_kernel,
    report_hyperparameters,
    train,
)
from .grid import CELLS_PER_SIDE, GridPrediction, cell_lattice, near_level
from .inducing import inducing_spacing, initial_inducing
from .meshing import keep_faces, relative_threshold, supported_components, surface_cells
from .posterior import lattice_state, predict_normalised
from .preprocess import (
    ObjectInput,
    check_object,
    count_training_inputs,
    parse_topology,
    training_set,
)

__all__ = ["AUTO_INDUCING", "DEFAULT_BOUNDS", "GPIS", "SURFACE_STD_CELLS", "GridPrediction"]

#: The default number of inducing inputs (at most a third of the points).
AUTO_INDUCING = 1000

#: The mesh ends where the posterior std exceeds this many default cells.
SURFACE_STD_CELLS = 1.5


class GPIS(ViewerMixin, TouchPlanning):
    """Gaussian-process implicit surface of one object, exact or sparse (SGPR).

    The implicit function is positive inside, zero on the surface and negative outside.

    Parameters
    ----------
    kernel : {"matern52", "se", "thinplate"} or Kernel
        Covariance. The thin-plate radius R is 1.1 × the largest pairwise distance of the
        (normalised) training inputs (the thesis uses the distance itself; the margin keeps
        the matrices positive definite), or the diagonal of the inducing inputs' box when
        those are optimised, whichever is larger.
    model : {"sgpr", "exact"}
    num_inducing : int, optional
        Inducing inputs of SGPR (at most the number of object points). None (default):
        ``min(1000, N // 3)``. Measured on the scanned butter box (3,000 points, 1 mm
        noise, before the shrinking-ball offsets), mesh accuracy 0.40% of the diagonal with
        300, 0.34% with 600, 0.29% with 1,000 (Poisson 0.29%), 0.32% with 2,000; with them
        (tuning objects, mean accuracy at 500 / 700 / 1,000): red bowl 0.31 / 0.26 / 0.23,
        ramekin 0.42 / 0.35 / 0.34, butter box 0.24 / 0.25 / 0.25.
    inducing_init : {"kmeans", "fps"}
        k-means centres (Lloyd's iterations from farthest points) or farthest-point
        samples of the training inputs.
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
        The values (or, with ``train=True``, the starting values), in **normalised** units
        like every other setting here: ``sigma_f`` (0.5), ``ell_m`` (0.5, or twice the
        inducing inputs' spacing when that is larger; the SE / Matérn length scale) and
        ``noise_std`` (default: measured from the cloud by local plane fits,
        :func:`~gpmap3d.gpis.normals.estimate_noise`; one per sensor label after fitting).
        Any other key raises :class:`~gpmap3d.exceptions.InputError`.
    bounds : dict, optional
        ``{"sigma_f" | "ell_m" | "noise_std": (low, high)}`` in normalised units, replacing
        :data:`DEFAULT_BOUNDS`. Inducing inputs stay in the box ``[-sphere_radius,
        sphere_radius]³``.
    train : bool
        Optimise hyperparameters (and inducing inputs) by L-BFGS-B on the SGPR bound (or
        the exact LML); else (default) use the values above. Off by default because it
        made meshes worse and slower: on the butter box with 1,000 inducing inputs it
        found the true noise (1.00 mm) but a length scale of 0.82 and a ghost sheet
        (accuracy 6.1%, median 0.42%, 290 s) where the defaults give 0.28% in seconds;
        with 300 inducing inputs it picks 1.04 (0.54%).
    maxiter : int
        L-BFGS-B iterations.
    seed : int
    dtype : {"float64", "float32"}
    device : str
        Torch device.

    Attributes
    ----------
    hyperparameters_ : dict
        Fitted values in the **input's units**: ``sigma_f``, ``ell_m`` (or ``ell_s``, the
        thin-plate radius), ``noise_std`` (``{label: value}``) and ``topology_noise_std``,
        each the normalised value times the normalisation scale.
    hyperparameters_normalised_ : dict
        The same in normalised units (what ``hyperparameters=`` and ``bounds=`` take).
    history_ : list of float
        Objective (SGPR bound or exact log marginal likelihood) at the start and after
        each L-BFGS-B iteration.

    Examples
    --------
    >>> import numpy as np
    >>> from gpmap3d.gpis import GPIS
    >>> d = np.random.default_rng(0).normal(size=(400, 3))
    >>> pts = d / np.linalg.norm(d, axis=1, keepdims=True)       # a unit sphere
    >>> g = GPIS(num_inducing=60, seed=0).fit(pts)
    >>> mean, var = g.predict([[0, 0, 0], [0, 0, 2.0]])
    >>> bool(mean[0] > 0 > mean[1])                               # positive inside
    True
    """

    def __init__(
        self,
        kernel: str | Kernel = "matern52",
        model: str = "sgpr",
        num_inducing: int | None = None,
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
        train: bool = False,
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
    def _check_settings(self) -> tuple[tuple[str, ...], dict, dict]:
        """Check the parameters; return the hyperparameter names, starting values, bounds."""
        check_choice(self.model, "model", ("sgpr", "exact"))
        if not isinstance(self.kernel, Kernel):
            check_choice(str(self.kernel).lower(), "kernel", tuple(KERNELS))
        if self.num_inducing is not None:
            check_int(self.num_inducing, "num_inducing")
        check_choice(self.inducing_init, "inducing_init", ("kmeans", "fps"))
        check_positive(self.sphere_radius, "sphere_radius")
        check_int(self.n_sphere, "n_sphere")
        check_positive(self.normal_offset, "normal_offset")
        check_positive(self.topology_noise, "topology_noise")
        check_int(self.maxiter, "maxiter")
        check_choice(self.dtype, "dtype", ("float64", "float32"))
        names = hyperparameter_names(self.kernel)
        return (names, *check_hyperparameters(self.hyperparameters, self.bounds, names))

    def _check_size(self, obj: ObjectInput, modes: tuple[str, ...]) -> None:
        """Refuse more inducing inputs than points, or an exact GP too large for memory."""
        n = len(obj.points)
        if self.model == "sgpr" and self._inducing_count(n) > n:
            raise InputError(
                f"fewer object points ({n}) than inducing inputs ({self.num_inducing}): "
                "lower num_inducing or use model='exact'"
            )
        if self.model == "exact":
            n_interior = 0 if obj.interior is None else len(obj.interior)
            check_exact_size(
                count_training_inputs(n, modes, n_sphere=self.n_sphere, n_interior=n_interior)
            )

    def _inducing_count(self, n: int) -> int:
        """Inducing inputs for ``n`` points: ``num_inducing``, or min(1000, n // 3)."""
        if self.num_inducing is not None:
            return int(self.num_inducing)
        return max(1, min(AUTO_INDUCING, n // 3))

    def fit(
        self,
        points,
        normals=None,
        *,
        labels: Sequence | None = None,
        interior=None,
        viewpoints=None,
    ) -> GPIS:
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
        viewpoints : (3,) or (N, 3) array, optional
            The sensor's position (input units), one or per point: estimated normals
            face it (:func:`~gpmap3d.gpis.normals.estimate_normals`). Not with normals.

        Returns
        -------
        self

        Raises
        ------
        InputError
            Bad or degenerate input, unknown hyperparameter names, fewer points than
            inducing inputs, and so on, before any work.
        """
        t0 = time.perf_counter()
        sgpr = self.model == "sgpr"
        # 1. Check the settings and the input, before any work.
        names, init, bounds = self._check_settings()
        obj = check_object(points, normals, labels=labels, interior=interior, viewpoints=viewpoints)
        has_normals = obj.normals is not None or self.topology == "auto"
        modes = parse_topology(self.topology, has_normals, obj.interior is not None)
        self._check_size(obj, modes)
        # 2. Normalise into the unit ball; add the topology points (targets positive inside).
        data = training_set(
            obj,
            modes,
            sphere_radius=self.sphere_radius,
            n_sphere=self.n_sphere,
            normal_offset=self.normal_offset,
        )
        # 3. The kernel and the objective: SGPR's collapsed bound or the exact LML.
        train_z = sgpr and self.optimize_inducing and self.train
        kernel = object_kernel(
            self.kernel, data.X, inducing_box=self.sphere_radius if train_z else None
        )
        Z0 = None
        if sgpr:
            m = self._inducing_count(len(obj.points))
            Z0 = initial_inducing(data.X, m, self.inducing_init, self.seed)
        given = self.hyperparameters or {}
        if sgpr and "ell_m" in names and "ell_m" not in given:
            # Few inducing inputs cannot carry a short length scale: at least twice their
            # spacing (the median nearest-neighbour distance), else the default.
            init["ell_m"] = max(init["ell_m"], 2.0 * inducing_spacing(Z0))
        if "noise_std" not in given:
            # The noise model: measured across the surface (local plane fits), not a
            # fixed 0.01 of the radius.
            lo, hi = bounds["noise_std"]
            init["noise_std"] = float(np.clip(data.noise, lo, hi))
        objective = Objective(
            data,
            kernel,
            Z0,
            topology_noise=self.topology_noise,
            dtype=torch.float64 if self.dtype == "float64" else torch.float32,
            device=torch.device(self.device),
        )
        params = objective.initial(init, names, len(data.labels), train_z=train_z)
        # 4. Train the hyperparameters (and the inducing inputs) by L-BFGS-B.
        if self.train:
            box = {**bounds, "Z": (-self.sphere_radius, self.sphere_radius)}
            params, self.history_, self.converged_ = train(
                objective, params, box, maxiter=self.maxiter
            )
        # 5. The posterior at the final parameters: one factorisation.
        evidence, self._state = objective.posterior(params)
        self._lattice_state = lattice_state(self._state)  # the mesh's means (float32)
        if not self.train:
            self.history_, self.converged_ = [evidence], True
        # 6. The learned state, in input units where it is a length.
        s = data.normalisation.scale
        self.kernel_ = kernel
        self.normalisation_ = data.normalisation
        self.topology_modes_ = data.modes
        self.normals_estimated_ = data.normals_estimated
        self.mesh_cell_factor_ = data.cell_factor
        self.labels_ = data.labels
        self.n_points_ = data.n_points
        self.n_train_ = len(data.X)
        self.training_inputs_ = data.X
        self.inducing_points_ = (
            data.normalisation.inverse(self._state.Z.cpu().numpy()) if sgpr else None
        )
        self.hyperparameters_normalised_ = report_hyperparameters(
            params, kernel, data.labels, self.topology_noise, 1.0
        )
        self.hyperparameters_ = report_hyperparameters(
            params, kernel, data.labels, self.topology_noise, s
        )
        self.fit_seconds_ = time.perf_counter() - t0
        return self

    # ------------------------------------------------------------------ prediction
    def _check_fitted(self) -> None:
        if not hasattr(self, "_state"):
            raise NotFittedError("this GPIS is not fitted yet: call fit() first")

    def predict(self, xyz) -> Prediction:
        """Posterior mean (positive inside) and variance at points (M, 3), input units."""
        self._check_fitted()
        xyz = as_points(xyz, "xyz", allow_empty=True)
        u = check_bounded(self.normalisation_.forward(xyz), "xyz / object radius", MAX_RELATIVE)
        m, v = predict_normalised(self._state, u)
        s = self.normalisation_.scale
        return Prediction(m * s, v * s * s)

    def occupancy(self, xyz) -> np.ndarray:
        """p(inside) = Φ(μ/σ) at points (M, 3)."""
        mean, var = self.predict(xyz)
        return scipy.special.ndtr(mean / np.sqrt(var))

    @property
    def prior_variance(self) -> float:
        """k(x, x) = (sigma_f × scale)², input units²: the variance far from the data."""
        self._check_fitted()
        return self.hyperparameters_["sigma_f"] ** 2

    def surface_variance(self) -> float:
        """Default variance threshold of :meth:`mesh`, input units².

        ``min(surface_variance_ratio × prior, (SURFACE_STD_CELLS × default cell)²)``: the
        mesh ends where the surface's position is uncertain by more than 1.5 cells of the
        default lattice (:meth:`default_resolution`, 1/64 of the longest side). Measured
        on the six tuning objects of ``benchmarks/bench_gpis_real.py``: spurious sheets
        far from the data (soup can, milk carton) have a standard deviation of 3-6% of the
        diagonal against < 0.8% for 99% of the vertices on the surface; this bound took
        the can's mean accuracy from 0.89% to 0.53% and the milk's from 0.47% to 0.37% of
        the diagonal, changed no completeness, and left the other four alone.
        """
        std = SURFACE_STD_CELLS * self.default_resolution()
        return min(settings.surface_variance_ratio * self.prior_variance, std * std)

    def default_resolution(self) -> float:
        """1/64 of the longest side of the object's bounding box (``CELLS_PER_SIDE``)."""
        self._check_fitted()
        u = self.training_inputs_[: self.n_points_]
        extent = self.normalisation_.scale * (u.max(axis=0) - u.min(axis=0))
        return float(extent.max()) / CELLS_PER_SIDE

    def grid(
        self,
        resolution: float | None = None,
        *,
        padding: float = 0.15,
        variance: str = "all",
        level: float = 0.0,
    ) -> GridPrediction:
        """The posterior on the cells of a grid around the object.

        Parameters
        ----------
        resolution : float, optional
            Cell edge, input units (default :meth:`default_resolution`).
        padding : float
            Margin around the bounding box, as a fraction of its longest side.
        variance : {"all", "surface"}
            Compute the variance at every cell, or only at cells next to a crossing of
            ``level`` by the mean (enough for a mesh; elsewhere it and the occupancy are
            NaN).
        level : float
            Iso-value of ``variance="surface"``, input units.

        Raises
        ------
        InputError
            If the grid would need more than ``config.settings.max_grid_bytes`` (the
            estimate is in the message).
        """
        self._check_fitted()
        check_choice(variance, "variance", ("all", "surface"))
        res = self.default_resolution() if resolution is None else resolution
        res = check_positive(res, "resolution")
        pts = self.normalisation_.inverse(self.training_inputs_[: self.n_points_])
        ijk, xyz, shape = cell_lattice(pts, res, padding)
        if variance == "all":
            mean, var = self.predict(xyz)
        else:
            u = self.normalisation_.forward(xyz)
            s = self.normalisation_.scale
            mean = predict_normalised(self._state, u, variance=False)[0] * s
            near = near_level(mean.reshape(shape), level).reshape(-1)
            var = np.full(len(mean), np.nan)
            var[near] = predict_normalised(self._state, u[near])[1] * s * s
        occ = scipy.special.ndtr(mean / np.sqrt(var))
        return GridPrediction(ijk, xyz, mean, var, occ, res, shape)

    def mesh(
        self,
        resolution: float | None = None,
        *,
        variance_threshold: float | str | None = "auto",
        level: float = 0.0,
    ) -> Mesh:
        """Marching-cubes mesh of the level set ``level``, with the variance at each vertex.

        Faces are oriented outwards (towards smaller values of the implicit function).

        Parameters
        ----------
        resolution : float, optional
            Grid cell, input units; None: :meth:`default_resolution` ×
            ``mesh_cell_factor_`` (0.7 or 0.5 for walls thinner than the default cell,
            :func:`~gpmap3d.gpis.thinwall.mesh_cell_factor`).
        variance_threshold : float, "auto" or None
            Cells with a larger variance (input units²) are left out (the mesh ends
            there). "auto" (default) uses :meth:`surface_variance` (1.5 default cells
            of std), raised to 3 × the median std of the mesh's vertices when that is
            larger (a coarse model, e.g. few inducing inputs, whose whole surface is
            that uncertain), at most ``surface_variance_ratio`` × the prior; None keeps
            every cell.
        level : float
            Iso-value, input units.

        Returns
        -------
        Mesh
            ``vertices (V, 3)``, ``faces (F, 3)``, ``vertex_variance (V,)``.
        """
        self._check_fitted()
        auto = isinstance(variance_threshold, str) and variance_threshold == "auto"
        variance_threshold = check_variance_threshold(variance_threshold, self.surface_variance())
        cell = self.default_resolution() * self.mesh_cell_factor_
        res = cell if resolution is None else resolution
        res = check_positive(res, "resolution")
        pts = self.normalisation_.inverse(self.training_inputs_[: self.n_points_])
        c = surface_cells(pts, res, 0.15, self._mean, level=level)
        mesh = marching_cubes_cells(c.resolution, c.ijk, c.mean, valid=c.crossing, level=level)
        # The variance at each vertex, predicted there (not interpolated from cells); faces
        # with a vertex above the threshold are left out (the mesh ends there).
        var = self.predict(mesh.vertices).var if len(mesh.vertices) else np.zeros(0)
        if auto:  # never below 3 × the median std of the vertices (a model with few Z)
            cap = settings.surface_variance_ratio * self.prior_variance
            variance_threshold = relative_threshold(var, variance_threshold, cap)
        mesh = keep_faces(mesh.vertices, mesh.faces, var, variance_threshold)
        # Ghost sheets where the mean returns to the prior (0) far from every point.
        return supported_components(mesh, pts, 3.0 * res + 3.0 * self._noise_input_units())

    def _noise_input_units(self) -> float:
        """The largest fitted noise standard deviation, input units."""
        return float(max(self.hyperparameters_["noise_std"].values()))

    def _mean(self, xyz: np.ndarray) -> np.ndarray:
        """Posterior mean only (input units) at points (M, 3), for the mesh's lattice.

        Float32 for SGPR with a stationary kernel (:func:`~gpmap3d.gpis.posterior.lattice_state`).
        """
        u = self.normalisation_.forward(xyz)
        state = getattr(self, "_lattice_state", self._state)
        m = predict_normalised(state, u, variance=False, chunk=16_384)[0]
        return m * self.normalisation_.scale
