"""GPMap: a recursively updated Gaussian-process map of one signed-distance field.

The pipeline of Kim & Kim (2014), one scan at a time: hits and virtual empty points
→ octree blocks and extended blocks → batched local GPs → BCM fusion. Queries
return the fused value of the cell that contains each point; occupancy comes from
PLSC and the surface from marching cubes on the fused mean.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np
import torch

from . import blocks as _blocks
from ._validation import as_points, check_choice, check_int, check_positive
from .bcm import BlockState, CellState
from .blocks import BlockGrid, BlockIndex
from .config import settings
from .engine import ScanProblem, block_increments, cell_increments
from .exceptions import InputError, NotFittedError
from .kernels import Hyperparameters, Kernel, make_kernel, thin_plate_radius
from .localgp import prior_factor
from .occupancy import default_plsc, fit_plsc, plsc
from .scans import Scan, training_data
from .surface import marching_cubes_blocks
from .types import CellTable, Mesh, Prediction, UpdateStats

__all__ = ["GPMap"]

logger = logging.getLogger(__name__)


_DTYPES = {"float64": torch.float64, "float32": torch.float32}


def _connect(executor):
    """A Dask client from a client or a scheduler address (None stays None)."""
    if executor is None or not isinstance(executor, str):
        if executor is not None and not hasattr(executor, "submit"):
            raise InputError(
                f"`executor` must be a dask.distributed.Client or an address, not {executor!r}"
            )
        return executor
    try:
        from distributed import Client
    except ImportError as exc:
        from .exceptions import MissingDependencyError

        raise MissingDependencyError(
            "a scheduler address needs Dask: pip install 'gpmap3d[dask]'"
        ) from exc
    timeout = settings.dask_timeout
    try:
        return Client(executor, timeout=f"{timeout}s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise InputError(
            f"cannot reach the Dask scheduler at {executor!r} within {timeout:g} s: {exc}"
        ) from None


class GPMap:
    """Gaussian-process occupancy map and surface, updated scan by scan.

    Parameters
    ----------
    resolution : float
        Cell edge, metres (default 0.002, the paper's bunny setting).
    block_size : float
        Block edge, metres, a whole multiple of ``resolution`` (default 0.02).
    kernel : str or Kernel
        Covariance function, e.g. ``"matern32*sparse"`` (default), ``"matern52"``, ``"se"``,
        ``"sparse"``, ``"thinplate"``, or a :class:`~gpmap3d.kernels.Kernel`.
    hyperparameters : dict, optional
        ``sigma_f``, ``ell_m``, ``ell_s``, ``noise_std``; missing ones take the paper's
        bunny values (0.1078, 0.05894, 0.06704, 2.616e-4).
    gap : float
        Distance from each hit to its virtual empty point, metres (default 0.001).
    max_points_per_gp : int or None
        Largest local GP; larger extended blocks are split at random into balanced
        chunks fused by the BCM (default 100). None keeps every extended block whole.
    update : {"cell", "block"}
        Recursive per-cell BCM (default; mean and variance per cell) or per-block BCM
        (full information matrix per block, dependent prediction).
    seed : int
        Seed of the random chunking.
    occupancy_alpha, occupancy_beta : float, optional
        PLSC parameters; defaults from :func:`~gpmap3d.occupancy.default_plsc`.
    device : str
        Torch device, ``"cpu"`` (default) or ``"cuda"``.
    dtype : {"float64", "float32"}
        Precision of the GP computations (default float64).
    executor : dask.distributed.Client or str, optional
        Run each scan's local GPs as tasks on a Dask cluster: a client, or a scheduler
        address such as ``"tcp://host:8786"`` (connected with a bounded wait,
        ``config.settings.dask_timeout``). Each task gets only its chunks' points and
        block origins; the fusion stays here. The result equals a local run. Not saved.

    Examples
    --------
    >>> import numpy as np
    >>> from gpmap3d import GPMap
    >>> from gpmap3d.datasets import synthetic
    >>> scene = synthetic.demo_scene()
    >>> points, origin = synthetic.scan(scene, origin=[0.3, 0.2, 0.25], n_rays=(24, 24))
    >>> m = GPMap(resolution=0.004, block_size=0.02)
    >>> m = m.update(points, origin)
    >>> mean, var = m.query(points)   # the cells holding the hits: near the zero level set
    >>> bool(np.abs(mean).max() < 2 * m.resolution)
    True
    >>> float(m.occupancy([[5.0, 5.0, 5.0]])[0])   # never observed: unknown
    0.5
    """

    def __init__(
        self,
        resolution: float = 0.002,
        block_size: float = 0.02,
        kernel: str | Kernel = "matern32*sparse",
        hyperparameters: Mapping[str, float] | Hyperparameters | None = None,
        gap: float = 0.001,
        max_points_per_gp: int | None = 100,
        update: str = "cell",
        seed: int = 0,
        *,
        occupancy_alpha: float | None = None,
        occupancy_beta: float | None = None,
        device: str = "cpu",
        dtype: str = "float64",
        executor=None,
    ) -> None:
        self.grid = BlockGrid(resolution, block_size)
        self.kernel = make_kernel(kernel)
        self._hp = Hyperparameters.from_any(hyperparameters)
        self.gap = check_positive(gap, "gap")
        self.max_points_per_gp = (
            None if max_points_per_gp is None else check_int(max_points_per_gp, "max_points_per_gp")
        )
        self.update_mode = check_choice(update, "update", ("cell", "block"))
        self.seed = check_int(seed, "seed", minimum=0)
        a0, b0 = default_plsc(self.grid.resolution)
        self.occupancy_alpha = (
            a0 if occupancy_alpha is None else check_positive(occupancy_alpha, "occupancy_alpha")
        )
        self.occupancy_beta = b0 if occupancy_beta is None else float(occupancy_beta)
        self.dtype = _DTYPES[check_choice(dtype, "dtype", tuple(_DTYPES))]
        try:
            self.device = torch.device(device)
        except (RuntimeError, TypeError) as exc:
            raise InputError(f"invalid `device` {device!r}: {exc}") from None
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise InputError("`device` is 'cuda' but torch reports no CUDA device")
        self._check_support()
        self.executor = _connect(executor)
        self.reset()

    def _check_support(self) -> None:
        """A thin-plate kernel must cover every distance inside an extended block."""
        radius = thin_plate_radius(self.kernel, self._hp.to_dict())
        need = self.extended_diagonal
        if radius is not None and radius < need:
            raise InputError(
                f"the thin-plate kernel's radius R={radius:g} m is shorter than the diagonal "
                f"of an extended block ({need:.4g} m); it is not a valid covariance there. "
                "Set ell_s (or ThinPlate(radius=...)) to at least that, or use smaller blocks"
            )

    @property
    def extended_diagonal(self) -> float:
        """Largest distance inside an extended block, 3·√3·block_size, metres."""
        return 3.0 * np.sqrt(3.0) * self.block_size

    # ------------------------------------------------------------------ properties
    @property
    def resolution(self) -> float:
        return self.grid.resolution

    @property
    def block_size(self) -> float:
        return self.grid.block_size

    @property
    def hyperparameters(self) -> dict[str, float]:
        """The four hyperparameters, as a dict (a copy)."""
        return self._hp.to_dict()

    @hyperparameters.setter
    def hyperparameters(self, value: Mapping[str, float]) -> None:
        if self.n_blocks:
            raise InputError(
                "cannot change the hyperparameters of a map that holds data; call reset() first"
            )
        old = self._hp
        self._hp = Hyperparameters.from_any({**self._hp.to_dict(), **dict(value)})
        try:
            self._check_support()
        except InputError:
            self._hp = old
            raise
        self.reset()

    @property
    def n_blocks(self) -> int:
        """Number of predicted blocks."""
        return len(self._index)

    @property
    def n_cells(self) -> int:
        """Number of predicted cells (blocks × m³)."""
        return self.n_blocks * self.grid.cells_per_block

    @property
    def nbytes(self) -> int:
        """Memory of the map state, bytes: the BCM information of every predicted block
        (in pages) and the block index. Cell updates keep 16 bytes per cell in float64
        (ξ and λ); block updates keep an m³ × m³ matrix per block."""
        state = 0 if self._state is None else self._state.nbytes
        return state + self._index.nbytes

    @property
    def n_updates(self) -> int:
        """Number of scans fused so far."""
        return self._n_updates

    @property
    def block_keys(self) -> np.ndarray:
        """(K, 3) int64 keys of the predicted blocks, in insertion order."""
        return _blocks.decode(self._index.codes)

    @property
    def prior_variance(self) -> float:
        """k(x, x) = sigma_f²: the variance of a cell never predicted."""
        return self._hp.sigma_f**2

    def __repr__(self) -> str:
        return (
            f"GPMap(resolution={self.resolution}, block_size={self.block_size}, "
            f"kernel={self.kernel.spec!r}, update={self.update_mode!r}, "
            f"blocks={self.n_blocks}, scans={self.n_updates})"
        )

    # ------------------------------------------------------------------ mapping
    def reset(self) -> GPMap:
        """Forget all data (the map returns to the prior); keeps every parameter."""
        self._index = BlockIndex()
        self._rng = np.random.default_rng(self.seed)
        self._n_updates = 0
        self._theta = self._hp.tensors(self.dtype, self.device)
        self._offsets = torch.as_tensor(
            self.grid.cell_offsets(), dtype=self.dtype, device=self.device
        )
        self._state = None  # built on first use: the block state needs chol(K**)
        self.last_update_: UpdateStats | None = None
        return self

    def _get_state(self) -> CellState | BlockState:
        if self._state is None:
            var0 = self.prior_variance
            if self.update_mode == "cell":
                self._state = CellState(
                    self.grid.cells_per_block, var0, dtype=self.dtype, device=self.device
                )
            else:
                L0, jitter = prior_factor(self.kernel, self._theta, self._offsets)
                if float(jitter) > 0:
                    logger.info("prior cell covariance needed jitter %.3g", float(jitter))
                self._state = BlockState(L0, var0)
        return self._state

    def update(self, points, origin) -> GPMap:
        """Fuse one scan into the map.

        Parameters
        ----------
        points : array_like, (N, 3)
            Hit points, metres, world frame.
        origin : array_like, (3,) or (N, 3)
            Sensor origin of the scan, or of each point.

        Returns
        -------
        GPMap
            ``self``; what the update did is in :attr:`last_update_` (:class:`UpdateStats`).

        Raises
        ------
        InputError
            Invalid points or origins (the map is left unchanged).
        NumericalError
            A local GP could not be factorised even with the largest jitter.
        """
        t_start = time.perf_counter()
        grid = self.grid
        # 1. Scan -> training data: hits (y = 0) and virtual empty points (y = -gap).
        scan = Scan.from_arrays(points, origin, gap=self.gap)
        X, y = training_data(scan, self.gap)
        # 2. Blocks: each point joins the extended blocks of its block's 27 neighbours.
        point_blocks = grid.blocks_of_cells(grid.cells_of(X))
        targets, members = _blocks.extended_members(point_blocks)
        # 3. Local GPs: split large extended blocks at random into chunks.
        chunks = _blocks.make_chunks(targets, members, self.max_points_per_gp, self._rng)
        state = self._get_state()
        problem = ScanProblem(
            X=torch.as_tensor(X, dtype=self.dtype, device=self.device),
            y=torch.as_tensor(y, dtype=self.dtype, device=self.device),
            chunks=chunks,
            origins=torch.as_tensor(
                grid.block_origins(_blocks.decode(chunks.block_codes)),
                dtype=self.dtype,
                device=self.device,
            ),
            offsets=self._offsets,
            kernel=self.kernel,
            theta=self._theta,
        )
        # 4-5. Predict each chunk on its block's cells and fuse by the BCM. Cell updates
        # touch the map only once every prediction succeeded.
        if isinstance(state, CellState):
            dxi, dlam = cell_increments(problem, self.executor)
            t0 = time.perf_counter()
            rows, n_new = self._index.insert(chunks.block_codes)
            state.extend(n_new)
            state.fuse(rows, dxi, dlam)
            problem.seconds["update"] += time.perf_counter() - t0
        else:
            rows, n_new = self._index.insert(chunks.block_codes)
            state.extend(n_new)
            for sel, Ut, xi_w in block_increments(problem, state.L0, self.executor):
                t0 = time.perf_counter()
                state.add(rows[sel], Ut, xi_w)
                problem.seconds["update"] += time.perf_counter() - t0
        self._n_updates += 1
        stats = UpdateStats(
            scan=self._n_updates - 1,
            n_points=len(scan),
            n_train=len(X),
            n_blocks=chunks.n_blocks,
            n_new_blocks=n_new,
            n_chunks=chunks.n_chunks,
            max_chunk=int(chunks.sizes.max()),
            jitter=problem.jitter,
            predict_seconds=problem.seconds["predict"],
            update_seconds=problem.seconds["update"],
            seconds=time.perf_counter() - t_start,
        )
        if stats.jitter > 0:
            logger.info("update %d needed jitter up to %.3g", stats.scan, stats.jitter)
        self.last_update_ = stats
        return self

    def update_many(self, scans: Iterable) -> list[UpdateStats]:
        """Fuse a sequence of ``(points, origin)`` scans; returns the stats of each."""
        return [self.update(p, o).last_update_ for p, o in scans]

    def refresh(self) -> float:
        """Compute now the posteriors that block updates defer; returns the seconds taken.

        With ``update="block"`` a block's mean and variance (a factorisation of its m³×m³
        information matrix) are computed on the first query after an update, so a block
        that several scans touch is factorised once. This does them all now, e.g. to time
        a whole mapping run. With ``update="cell"`` there is nothing to do.
        """
        t0 = time.perf_counter()
        if isinstance(self._state, BlockState):
            self._state.refresh()
            if self._state.jitter > 0:
                logger.info("block information needed jitter up to %.3g", self._state.jitter)
        return time.perf_counter() - t0

    # ------------------------------------------------------------------ queries
    def _locate(self, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cells = self.grid.cells_of(xyz)
        keys = self.grid.blocks_of_cells(cells)
        ok = _blocks.in_range(keys)
        codes = np.full(len(xyz), -1, dtype=np.int64)
        codes[ok] = _blocks.encode(keys[ok])
        rows = self._index.lookup(codes)
        return rows, self.grid.local_index(cells)

    def predict(self, xyz) -> Prediction:
        """Fused posterior of the cell containing each point.

        Parameters
        ----------
        xyz : array_like, (M, 3)
            Query points, metres.

        Returns
        -------
        Prediction
            ``mean (M,)`` and ``var (M,)``; the prior (0, sigma_f²) outside predicted blocks.
        """
        xyz = as_points(xyz, "xyz", allow_empty=True)
        mean = np.zeros(len(xyz))
        var = np.full(len(xyz), self.prior_variance)
        if self._state is None or len(xyz) == 0:
            return Prediction(mean, var)
        rows, local = self._locate(xyz)
        found = rows >= 0
        if found.any():
            mu, s2 = self._state.cell_mean_var(rows[found], local[found])
            mean[found] = mu.cpu().numpy()
            var[found] = s2.cpu().numpy()
        return Prediction(mean, var)

    def query(self, xyz) -> Prediction:
        """Alias of :meth:`predict`."""
        return self.predict(xyz)

    def occupancy(self, xyz) -> np.ndarray:
        """Occupancy probability (M,) in [0, 1] of the cell containing each point (PLSC)."""
        mean, var = self.predict(xyz)
        return plsc(mean, var, self.occupancy_alpha, self.occupancy_beta)

    def cells(self) -> CellTable:
        """Centres, means and variances of all predicted cells."""
        if not self.n_blocks:
            return CellTable(np.zeros((0, 3)), np.zeros(0), np.zeros(0))
        mean, var = self._block_fields()
        xyz = self.grid.cell_centres(self.block_keys).reshape(-1, 3)
        return CellTable(xyz, mean.reshape(-1), var.reshape(-1))

    def _block_fields(self) -> tuple[np.ndarray, np.ndarray]:
        mean, var = self._state.mean_var(np.arange(self.n_blocks))
        return mean.cpu().numpy(), var.cpu().numpy()

    def mesh(self, *, variance_threshold: float | str | None = "auto", level: float = 0.0) -> Mesh:
        """Surface mesh: marching cubes on the fused mean at ``level`` (default 0).

        Parameters
        ----------
        variance_threshold : float, "auto" or None
            Cells with a larger variance are left out (the mesh ends there). "auto"
            (default) uses :meth:`surface_variance` (far from the data the mean returns
            to the prior mean 0, the surface level, and would give spurious surfaces);
            None keeps every predicted cell.
        level : float
            Iso-value, metres.

        Returns
        -------
        Mesh
            ``vertices (V, 3)``, ``faces (F, 3)``, ``vertex_variance (V,)``; unpacks as a tuple.
        """
        if not self.n_blocks:
            raise NotFittedError("the map holds no data yet: call update() first")
        if isinstance(variance_threshold, str):
            check_choice(variance_threshold, "variance_threshold", ("auto",))
            variance_threshold = self.surface_variance()
        elif variance_threshold is not None:
            variance_threshold = check_positive(variance_threshold, "variance_threshold")
        mean, var = self._block_fields()
        return marching_cubes_blocks(
            self.grid,
            self.block_keys,
            mean,
            var,
            level=level,
            variance_threshold=variance_threshold,
        )

    def surface_variance(self) -> float:
        """Default variance threshold of :meth:`mesh`: ``surface_variance_ratio`` × prior."""
        return settings.surface_variance_ratio * self.prior_variance

    def unknown_variance(self) -> float:
        """Variance above which a cell is unknown: ``unknown_variance_ratio`` × prior."""
        return settings.unknown_variance_ratio * self.prior_variance

    # ------------------------------------------------------------------ training
    def fit_hyperparameters(self, scans: Iterable, **options) -> GPMap:
        """Train the hyperparameters on scans by the sum of block log marginal likelihoods.

        Must be called before any :meth:`update` (the map's state depends on them).

        Parameters
        ----------
        scans : iterable of (points, origin)
        **options
            Passed to :func:`gpmap3d.training.fit_hyperparameters` (``max_blocks``,
            ``train``, ``maxiter``, ``seed``, ``neighbourhood``, ``bounds``).

        Returns
        -------
        GPMap
            ``self``, with ``hyperparameters`` set to the fitted values; the fit itself
            (values, objective history, timing) is in ``hyperparameter_fit_``
            (:class:`~gpmap3d.training.HyperparameterFit`).
        """
        from .training import fit_hyperparameters

        if self.n_blocks:
            raise InputError(
                "fit_hyperparameters() must come before update(): the map already holds "
                "data predicted with the old values; call reset() first"
            )
        options.setdefault("seed", self.seed)
        result = fit_hyperparameters(
            scans,
            kernel=self.kernel,
            initial=self._hp,
            grid=self.grid,
            gap=self.gap,
            max_points_per_gp=self.max_points_per_gp,
            device=self.device,
            dtype=self.dtype,
            **options,
        )
        self._hp = Hyperparameters.from_any(result.hyperparameters)
        self.reset()
        self.hyperparameter_fit_ = result
        return self

    def fit_occupancy(self, xyz, labels) -> tuple[float, float]:
        """Fit the PLSC parameters α, β to labelled points (1 = occupied) by maximum likelihood.

        Returns the new ``(occupancy_alpha, occupancy_beta)``.
        """
        mean, var = self.predict(xyz)
        self.occupancy_alpha, self.occupancy_beta = fit_plsc(
            mean, var, labels, alpha0=self.occupancy_alpha, beta0=self.occupancy_beta
        )
        return self.occupancy_alpha, self.occupancy_beta

    def block_information(self, key) -> tuple[np.ndarray, np.ndarray]:
        """Information vector ξ (m³,) and matrix Λ (m³, m³) of one block (``update="block"``)."""
        if not isinstance(self._state, BlockState):
            raise InputError("block_information() needs a map built with update='block'")
        row = self._index.lookup(_blocks.encode(np.asarray(key).reshape(1, 3)))
        if row[0] < 0:
            raise InputError(f"block {list(key)} has not been predicted")
        xi, lam = self._state.information(row)
        return xi[0].cpu().numpy(), lam[0].cpu().numpy()

    # ------------------------------------------------------------------ memory
    def crop(self, lo, hi, *, spill=None) -> int:
        """Keep only the blocks that overlap the box ``[lo, hi]``; drop (or spill) the rest.

        The memory policy: a map stores only predicted blocks, so it grows with the
        observed volume, not the bounding box; ``crop`` bounds it to a region of interest
        (e.g. around a robot). Later scans may predict dropped blocks again, from the
        prior.

        Parameters
        ----------
        lo, hi : array_like, (3,)
            Corners of the region of interest, metres.
        spill : path-like, optional
            Write the dropped blocks first, as a map file of their own (:meth:`save`
            format), loadable with :meth:`load` for queries and exports.

        Returns
        -------
        int
            Number of blocks dropped.
        """
        lo = np.asarray(lo, dtype=np.float64).reshape(3)
        hi = np.asarray(hi, dtype=np.float64).reshape(3)
        if not (np.isfinite(lo).all() and np.isfinite(hi).all() and (lo <= hi).all()):
            raise InputError(f"crop box must be finite with lo <= hi, got {lo}, {hi}")
        if self._state is None or self.n_blocks == 0:
            return 0
        corner = self.block_keys * self.block_size
        keep = np.all((corner + self.block_size > lo) & (corner < hi), axis=1)
        if keep.all():
            return 0
        drop = np.flatnonzero(~keep)
        if spill is not None:
            self._subset(drop).save(spill)
        kept = np.flatnonzero(keep)
        self._index, self._state = self._index_of(kept), self._state.take(kept)
        return len(drop)

    def _index_of(self, rows: np.ndarray) -> BlockIndex:
        index = BlockIndex()
        index.insert(self._index.codes[rows])
        return index

    def _subset(self, rows: np.ndarray) -> GPMap:
        """A map holding blocks ``rows`` of this one (same parameters and counters)."""
        sub = GPMap(**self._params(), device=str(self.device))
        sub._rng.bit_generator.state = self._rng.bit_generator.state
        sub._n_updates = self._n_updates
        sub._index, sub._state = self._index_of(rows), self._state.take(rows)
        return sub

    # ------------------------------------------------------------------ persistence
    def _params(self) -> dict:
        """The constructor arguments that rebuild this map (without its data)."""
        spec = self.kernel.spec
        if repr(make_kernel(spec)) != repr(self.kernel):
            raise InputError(
                f"cannot save a map with kernel {self.kernel!r}: its spec {spec!r} does not "
                "rebuild it (use a kernel given by a spec string)"
            )
        return {
            "resolution": self.resolution,
            "block_size": self.block_size,
            "kernel": spec,
            "hyperparameters": self.hyperparameters,
            "gap": self.gap,
            "max_points_per_gp": self.max_points_per_gp,
            "update": self.update_mode,
            "seed": self.seed,
            "occupancy_alpha": self.occupancy_alpha,
            "occupancy_beta": self.occupancy_beta,
            "dtype": str(self.dtype).removeprefix("torch."),
        }

    def save(self, path) -> Path:
        """Write the map to ``path`` (format: :mod:`gpmap3d.io.mapfile`), atomically.

        Stores the parameters, the hyperparameters, the chunking generator's state and
        the information state of every predicted block, so that :meth:`load` followed by
        more updates gives the same map as an unbroken run. The device is not stored
        (load chooses it).

        Raises
        ------
        InputError
            If the directory does not exist or is not writable (the previous file is
            left untouched), or the kernel cannot be written as a spec string.
        """
        from .io.mapfile import write_map_file

        K, Q = self.n_blocks, self.grid.cells_per_block
        state = self._get_state()
        rows = np.arange(K)

        def host(t: torch.Tensor) -> np.ndarray:
            return t.detach().cpu().numpy()

        if isinstance(state, CellState):
            arrays = {"xi": host(state.xi.gather(rows)), "lam": host(state.lam.gather(rows))}
        else:
            arrays = {
                "xi_w": host(state.xi_w.gather(rows)),
                "lam_w": host(state.lam_w.gather(rows)),
            }
        arrays["codes"] = self._index.codes
        header = {
            "params": self._params(),
            "n_updates": self._n_updates,
            "rng_state": self._rng.bit_generator.state,
            "n_blocks": K,
            "cells_per_block": Q,
        }
        return write_map_file(path, header, arrays)

    @classmethod
    def load(cls, path, *, device: str = "cpu", executor=None) -> GPMap:
        """Read a map written by :meth:`save`; ``device`` and ``executor`` as in the constructor.

        Raises
        ------
        FileFormatError
            If the file is missing, truncated, corrupted, foreign, of a newer format
            version, or inconsistent; no partial map is ever returned.
        """
        from .exceptions import FileFormatError
        from .io.mapfile import read_map_file

        header, arrays = read_map_file(path)
        try:
            m = cls(**header["params"], device=device)
            m._rng.bit_generator.state = header["rng_state"]
        except (InputError, TypeError, ValueError, KeyError) as exc:
            raise FileFormatError(f"{path}: invalid map parameters: {exc}") from None
        m.executor = _connect(executor)  # outside: a scheduler error is not a file error
        if header["cells_per_block"] != m.grid.cells_per_block:
            raise FileFormatError(f"{path}: cells per block do not match resolution/block size")
        codes = arrays["codes"].astype(np.int64)
        if len(np.unique(codes)) != len(codes):
            raise FileFormatError(f"{path}: duplicate block codes")
        rows, n_new = m._index.insert(codes)
        state = m._get_state()
        state.extend(n_new)

        def dev(a: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(a, dtype=m.dtype, device=m.device)

        if isinstance(state, CellState):
            state.xi.set(rows, dev(arrays["xi"]))
            state.lam.set(rows, dev(arrays["lam"]))
        else:
            state.xi_w.set(rows, dev(arrays["xi_w"]))
            state.lam_w.set(rows, dev(arrays["lam_w"]))
            state.mark_stale(rows)
        m._n_updates = int(header["n_updates"])
        return m

    # ------------------------------------------------------------------ exports
    def known_cells(self) -> tuple[CellTable, np.ndarray]:
        """Predicted cells whose variance is below :meth:`unknown_variance`, and their occupancy.

        Cells above it carry too little information to call free or occupied, and
        exports leave them unknown.
        """
        c = self.cells()
        keep = c.var < self.unknown_variance()
        c = CellTable(c.xyz[keep], c.mean[keep], c.var[keep])
        return c, plsc(c.mean, c.var, self.occupancy_alpha, self.occupancy_beta)

    def export_octomap(self, path) -> Path:
        """Write the occupancy of the known cells as an OctoMap ``.ot`` or ``.bt`` file.

        ``.ot`` keeps each cell's probability (as OctoMap log-odds); ``.bt`` keeps only
        occupied / free. Unknown cells (see :meth:`known_cells`) are left out, so OctoMap
        sees them as unknown. Readable by OctoMap (``OcTree.read`` / ``readBinary``,
        octovis).
        """
        from .io.export import write_octomap

        cells, p = self.known_cells()
        return write_octomap(path, cells.xyz, p, self.resolution)

    def export_mesh(self, path, **mesh_options) -> Path:
        """Write :meth:`mesh` to ``.ply`` (with a ``variance`` vertex property) or ``.obj``."""
        from .io.export import write_mesh

        return write_mesh(path, self.mesh(**mesh_options))

    def export_cells(self, path, *, occupied_only: bool = True) -> Path:
        """Write cells as a ``.ply`` or ``.pcd`` point cloud with occupancy and variance.

        By default only the occupied cells (p > 0.5 and variance at most
        :meth:`surface_variance`, as in the pictures); else every known cell.
        """
        from .io.export import write_cells

        cells, p = self.known_cells()
        keep = (p > 0.5) & (cells.var <= self.surface_variance()) if occupied_only else slice(None)
        return write_cells(path, cells.xyz[keep], p[keep], cells.var[keep])
