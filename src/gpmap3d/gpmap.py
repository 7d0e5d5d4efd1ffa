"""GPMap: a recursively updated Gaussian-process map of one signed-distance field.

The pipeline of Kim & Kim (2014), one scan at a time (:meth:`GPMap.update`): hits and
virtual empty points (:mod:`~gpmap3d.scans`) → octree blocks, extended blocks and
chunks (:mod:`~gpmap3d.blocks`) → batched local GPs (:mod:`~gpmap3d.engine`,
:mod:`~gpmap3d.localgp`) → BCM fusion (:mod:`~gpmap3d.bcm`). Queries return the fused
value of the cell that contains each point; occupancy comes from PLSC
(:mod:`~gpmap3d.occupancy`) and the surface from marching cubes on the fused mean.
Files: :mod:`gpmap3d.io.mapfile` (the map), :mod:`gpmap3d.io.export` (other tools).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable, Mapping

import numpy as np
import torch

from . import blocks as _blocks
from . import memory, threads
from ._validation import (
    as_points,
    check_choice,
    check_device,
    check_finite,
    check_fraction,
    check_int,
    check_positive,
    check_variance_threshold,
)
from .bcm import new_state
from .blockmap import BlockMap
from .blocks import CHUNKINGS, BlockGrid
from .config import settings
from .distributed import connect
from .engine import FUSIONS, ScanProblem
from .exceptions import InputError, NotFittedError
from .kernels import Hyperparameters, Kernel, check_support, make_kernel
from .mapfiles import MapFiles
from .mapoccupancy import MapOccupancy
from .nbv import ViewPlanning
from .occupancy import SelfCalibration, default_plsc
from .queries import Queries
from .rayevidence import RayEvidence
from .scans import Scan, training_data
from .surface import marching_cubes_blocks
from .types import CellTable, Mesh, Prediction, UpdateStats
from .viewer.mixin import ViewerMixin

__all__ = ["GPMap"]

logger = logging.getLogger(__name__)

#: Tile edge of marching cubes, in blocks (bounds a mesh's dense tile; memory guard).
TILE_BLOCKS = 16

_DTYPES = {"float64": torch.float64, "float32": torch.float32}


class GPMap(MapOccupancy, MapFiles, Queries, ViewerMixin, ViewPlanning):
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
        ``sigma_f``, ``ell_m``, ``ell_s``, ``noise_std``; missing ones take
        :meth:`Hyperparameters.for_grid <gpmap3d.hyperparameters.Hyperparameters.for_grid>`:
        the paper's bunny values (0.1078, 0.05894, 0.06704, 2.616e-4 at 2 mm cells,
        2 cm blocks, 1 mm gap) scaled to the grid.
    gap : float, optional
        Distance from each hit to its virtual empty point, metres. Default half a cell,
        the paper's ratio (1 mm at 2 mm cells), so that the map stays scale-free.
    max_points_per_gp : int or None
        Largest local GP; larger extended blocks are split at random into balanced
        chunks fused by the BCM (default 100). None keeps every extended block whole.
    update : {"cell", "block"}
        Recursive per-cell BCM (default; mean and variance per cell) or per-block BCM
        (full information matrix per block, dependent prediction).
    seed : int
        Seed of the random chunking.
    occupancy_alpha, occupancy_beta : float, optional
        PLSC parameters, fixed. If both are None (default) they are fitted to the cells
        the scans label themselves (free before each hit, occupied just behind it;
        :class:`~gpmap3d.occupancy.SelfCalibration`), kept up to date as scans arrive.
    ray_evidence : bool
        Also count, on a lattice of two-cell edge, how often rays crossed or ended in
        each place (:class:`~gpmap3d.rayevidence.RayEvidence`; default True), and let the
        occupancy weigh it with the field (fitted with α, β; free space far from walls,
        where the field returns to its prior, is then called free). False: the paper's
        PLSC on the field alone.
    fusion : {"bcm", "rbcm", "gpoe"}
        How the chunks' predictions of a cell are fused (:data:`~gpmap3d.engine.FUSIONS`):
        the paper's BCM (default; the best on held-out data, la3dm), the robust BCM or
        the generalised product of experts; the latter two with ``update="cell"`` only.
    chunking : {"compact", "random"}
        How an extended block above ``max_points_per_gp`` is split: into spatially
        compact runs of its points (Morton order; default) or at random (the paper's).
    forgetting : float
        In [0, 1): before each scan is fused, the information earlier scans gave the
        blocks it touches is kept only ``1 − forgetting`` times (exponential forgetting
        toward the prior), so what moved away fades after a few scans of the place.
        0 (default): the paper's static map, every scan counts forever.
    device : str
        Torch device, ``"cpu"`` (default) or ``"cuda"``.
    dtype : {"float32", "float64"}, optional
        Precision of the GP computations and the map state. Default: float32 for cell
        updates (it changes no occupancy or mesh decision on the bunny,
        ``tests/test_precision.py``, and is 1.5× faster), float64 for block updates
        (their m³ × m³ information matrices). Training always runs in float64.
    executor : dask.distributed.Client or str, optional
        Run each scan's local GPs as tasks on a Dask cluster: a client, or a scheduler
        address such as ``"tcp://host:8786"`` (see :func:`gpmap3d.distributed.connect`).
        Each task gets only its chunks' points and block origins; the fusion stays
        here. The result equals a local run. Not saved.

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
        gap: float | None = None,
        max_points_per_gp: int | None = 100,
        update: str = "cell",
        seed: int = 0,
        *,
        fusion: str = "bcm",
        chunking: str = "compact",
        ray_evidence: bool = True,
        occupancy_alpha: float | None = None,
        occupancy_beta: float | None = None,
        forgetting: float = 0.0,
        device: str = "cpu",
        dtype: str | None = None,
        executor=None,
    ) -> None:
        self.grid = BlockGrid(resolution, block_size)
        self.kernel = make_kernel(kernel)
        self.gap = check_positive(self.grid.resolution / 2 if gap is None else gap, "gap")
        # Missing values come from the paper's bunny values scaled to this grid.
        base = Hyperparameters.for_grid(self.grid.resolution, self.grid.block_size, self.gap)
        if not isinstance(hyperparameters, Hyperparameters):
            hyperparameters = {**base.to_dict(), **dict(hyperparameters or {})}
        self._hp = Hyperparameters.from_any(hyperparameters)
        self.max_points_per_gp = (
            None if max_points_per_gp is None else check_int(max_points_per_gp, "max_points_per_gp")
        )
        self.update_mode = check_choice(update, "update", ("cell", "block"))
        self.fusion = check_choice(fusion, "fusion", FUSIONS)
        if self.update_mode == "block" and self.fusion != "bcm":
            raise InputError(
                f"fusion={fusion!r} needs update='cell'; block updates fuse by the BCM "
                "(Kim & Kim 2014, Eqs. 17-18)"
            )
        self.chunking = check_choice(chunking, "chunking", CHUNKINGS)
        self.seed = check_int(seed, "seed", minimum=0)
        self.forgetting = check_fraction(forgetting, "forgetting")
        self.ray_evidence = bool(ray_evidence)
        self._auto_plsc = occupancy_alpha is None and occupancy_beta is None
        a0, b0 = default_plsc(self.grid.resolution)
        self._plsc = (
            a0 if occupancy_alpha is None else check_positive(occupancy_alpha, "occupancy_alpha"),
            b0 if occupancy_beta is None else check_finite(occupancy_beta, "occupancy_beta"),
            0.0,
            0.0,
        )
        if dtype is None:
            dtype = "float32" if self.update_mode == "cell" else "float64"
        self.dtype = _DTYPES[check_choice(dtype, "dtype", tuple(_DTYPES))]
        self.device = check_device(device)
        self._check_support()
        self.executor = connect(executor)
        self._check_memory(0, 0)
        self.reset()

    def _check_support(self) -> None:
        check_support(self.kernel, self._hp.to_dict(), self.extended_diagonal)

    def _check_memory(self, n_blocks: int, n_new: int) -> None:
        """The memory guard (:func:`gpmap3d.memory.check_map`)."""
        memory.check_map(self, n_blocks, n_new)

    # ------------------------------------------------------------------ properties
    @property
    def extended_diagonal(self) -> float:
        """Largest distance inside an extended block, 3·√3·block_size, metres."""
        return 3.0 * np.sqrt(3.0) * self.block_size

    @property
    def resolution(self) -> float:
        return self.grid.resolution

    @property
    def block_size(self) -> float:
        return self.grid.block_size

    @property
    def hyperparameters(self) -> dict[str, float]:
        """The four hyperparameters, as a dict (a copy); settable while the map is empty."""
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
        return len(self._blocks)

    @property
    def n_cells(self) -> int:
        """Number of predicted cells (blocks × m³)."""
        return self.n_blocks * self.grid.cells_per_block

    @property
    def nbytes(self) -> int:
        """Memory of the map state, bytes: the BCM information of every predicted block
        (in pages) and the block index. Cell updates keep ξ and λ, 8 bytes per cell in
        float32 (16 in float64); block updates keep an m³ × m³ matrix per block."""
        return self._blocks.nbytes

    @property
    def n_updates(self) -> int:
        """Number of scans fused so far."""
        return self._n_updates

    @property
    def scan_origins(self) -> np.ndarray:
        """(S, 3) sensor origin of each scan fused so far (the mean of its rays' origins),
        metres; a copy."""
        return self._scan_origins.copy()

    @property
    def block_keys(self) -> np.ndarray:
        """(K, 3) int64 keys of the predicted blocks, in insertion order."""
        return self._blocks.keys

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
        self._rng = np.random.default_rng(self.seed)
        self._n_updates = 0
        self._scan_origins = np.zeros((0, 3))
        self._theta = self._hp.tensors(self.dtype, self.device)
        self._offsets = torch.as_tensor(
            self.grid.cell_offsets(), dtype=self.dtype, device=self.device
        )
        state = new_state(
            self.update_mode, self.kernel, self._theta, self._offsets, self.prior_variance
        )
        self._blocks = BlockMap(self.grid, state)
        self.last_update_: UpdateStats | None = None
        self.calibration = SelfCalibration(self.resolution, seed=self.seed)
        edge = 2 * self.resolution  # lattice and stop margin: two cells (la3dm, bunny)
        self.evidence = RayEvidence(edge, edge, seed=self.seed) if self.ray_evidence else None
        self._plsc_stale = self._auto_plsc
        return self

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
            Invalid points or origins, or an update whose memory estimate exceeds
            ``config.settings.max_memory`` (:mod:`gpmap3d.memory`).
        NumericalError
            A local GP could not be factorised even with the largest jitter.

        Notes
        -----
        All or nothing: on any exception (these, ``MemoryError``, ``KeyboardInterrupt``, a
        lost Dask worker) the map is left exactly as before the call.
        """
        t_start = time.perf_counter()
        # 1. Scan -> training points: hits (y = 0), virtual empty points gap before (y = -gap).
        scan = Scan.from_arrays(points, origin, gap=self.gap)
        X, y = training_data(scan, self.gap)
        # All or nothing: on any exception the blocks roll back (BlockMap.apply), and the
        # chunking's generator, the calibration reservoir and the rays' are put back here.
        rng, rays = self._rng.bit_generator.state, self._snapshot_rays()
        observe = self._observer(scan)  # refuses rays first, on any thread count
        try:
            # 2-5: blocks, chunks, local GPs, fusion; beside them (independent of the
            # field) 6: calibration samples (free before hits, occupied behind), ray counts.
            with threads.map_work() as n, threads.beside(observe, workers=n) as obs:
                chunks, problem, n_new, update_seconds, table = self._fuse_scan(X, y, obs)
        except BaseException:
            self._rng.bit_generator.state = rng
            self._restore_rays(rays)
            raise
        self._fuse_rays(table)
        # 7. Stats.
        self._n_updates += 1
        self._scan_origins = np.vstack([self._scan_origins, scan.origins.mean(axis=0)])
        self.last_update_ = UpdateStats(
            scan=self._n_updates - 1,
            n_points=len(scan),
            n_train=len(X),
            n_blocks=chunks.n_blocks,
            n_new_blocks=n_new,
            n_chunks=chunks.n_chunks,
            max_chunk=int(chunks.sizes.max()),
            jitter=problem.jitter,
            predict_seconds=problem.seconds["predict"],
            update_seconds=update_seconds,
            seconds=time.perf_counter() - t_start,
        )
        if problem.jitter > 0:
            logger.info("update %d needed jitter up to %.3g", self._n_updates - 1, problem.jitter)
        return self

    def _fuse_scan(self, X: np.ndarray, y: np.ndarray, before_fusion=lambda: None):
        """Steps 2-5 of :meth:`update` for ``X (N, 3)``, ``y (N,)``; ``before_fusion()``
        runs (its result returned last) before the map changes, so its errors undo all."""
        grid = self.grid
        # 2. Blocks: each point joins the extended blocks of its block's 27 neighbours.
        targets, members = _blocks.extended_members(grid.blocks_of_cells(grid.cells_of(X)))
        # 3. Chunks: extended blocks above max_points_per_gp are split (compact or random).
        cells = grid.cells_of(X) if self.chunking == "compact" else None
        chunks = _blocks.make_chunks(
            targets, members, self.max_points_per_gp, self._rng, point_cells=cells
        )
        codes = chunks.block_codes
        self._check_memory(len(codes), int((self._blocks.index.lookup(codes) < 0).sum()))
        # 4. Local GPs: each chunk predicts its block's cells, in batches; the state picks
        #    independent (cell) or dependent (block) prediction. Cell increments are all
        #    computed here, before the map changes; block ones as step 5 consumes them.
        problem = ScanProblem.of_scan(
            X, y, chunks, grid, self._offsets, self.kernel, self._theta, self.fusion
        )
        increments = self._blocks.state.increments(problem, self.executor)
        extra = before_fusion()
        # 5. BCM fusion, all or nothing: new blocks start at the prior; each chunk is one
        #    expert.
        n_new, seconds = self._blocks.apply(codes, increments, keep=1.0 - self.forgetting)
        return chunks, problem, n_new, seconds, extra

    def update_many(self, scans: Iterable) -> list[UpdateStats]:
        """Fuse a sequence of ``(points, origin)`` scans; returns the stats of each."""
        return [self.update(p, o).last_update_ for p, o in scans]

    def refresh(self) -> float:
        """Compute now the posteriors that block updates defer; returns the seconds taken.

        With ``update="block"`` a block's posterior (a factorisation of its m³×m³
        information matrix) waits for its next query, so a block that several scans touch
        is factorised once; this does them all now, e.g. to time a whole mapping run.
        """
        t0 = time.perf_counter()
        self._blocks.state.refresh()
        return time.perf_counter() - t0

    # ------------------------------------------------------------------ queries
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
        return Prediction(*self._blocks.predict(as_points(xyz, "xyz", allow_empty=True)))

    def cells(self) -> CellTable:
        """Centres, means and variances of all predicted cells."""
        return self._blocks.cells()

    def mesh(self, *, variance_threshold: float | str | None = "auto", level: float = 0.0) -> Mesh:
        """Surface mesh ``vertices (V, 3)``, ``faces (F, 3)``, ``vertex_variance (V,)``:
        marching cubes on the fused mean at ``level`` (metres, default 0).

        ``variance_threshold`` (float, "auto" or None): cells with a larger variance are
        left out (the mesh ends there). "auto" (default) uses :meth:`surface_variance`
        (far from the data the mean returns to the prior mean 0, the surface level, and
        would give spurious surfaces); None keeps every predicted cell.
        """
        if not self.n_blocks:
            raise NotFittedError("the map holds no data yet: call update() first")
        variance_threshold = check_variance_threshold(variance_threshold, self.surface_variance())
        keys, m = self.block_keys, self.grid.m
        tile = np.minimum((keys.max(0) - keys.min(0) + 1) * m, TILE_BLOCKS * m).prod()
        need = memory.mesh_bytes(self.n_blocks, self.grid.cells_per_block, tile)
        memory.check(need, f"a mesh of {self.n_blocks} blocks", "crop() the map first")
        mean, var = self._blocks.fields()
        options = dict(level=level, variance_threshold=variance_threshold)
        return marching_cubes_blocks(self.grid, keys, mean, var, tile_blocks=TILE_BLOCKS, **options)

    def surface_variance(self) -> float:
        """Default variance threshold of :meth:`mesh`, m²: ``surface_variance_ratio`` × prior,
        or less, so that the mesh ends where the field's standard deviation exceeds
        ``surface_std_cells`` cells (:data:`~gpmap3d.config.settings`). Such places give
        the ghost pieces of a mesh: far from the data the mean returns to the prior mean
        0, the surface level."""
        by_cells = (settings.surface_std_cells * self.resolution) ** 2
        return min(settings.surface_variance_ratio * self.prior_variance, by_cells)

    # ------------------------------------------------------------------ training
    def fit_hyperparameters(self, scans: Iterable, **options) -> GPMap:
        """Train the hyperparameters on ``(points, origin)`` scans by the sum of block log
        marginal likelihoods, before any :meth:`update` (the map's state depends on them).

        ``options`` go to :func:`gpmap3d.training.fit_hyperparameters` (``max_blocks``,
        ``train``, ``maxiter``, ``seed``, ``neighbourhood``, ``bounds``,
        ``select_gradient``). Returns ``self``
        with the fitted ``hyperparameters``; the fit (values, objective history, timing)
        is in ``hyperparameter_fit_`` (:class:`~gpmap3d.training.HyperparameterFit`).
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
            chunking=self.chunking,
            fusion=self.fusion,
            device=self.device,
            dtype=torch.float64,  # the optimiser's gradients need it; training is offline
            **options,
        )
        self._hp = Hyperparameters.from_any(result.hyperparameters)
        self.reset()
        self.hyperparameter_fit_ = result
        return self
