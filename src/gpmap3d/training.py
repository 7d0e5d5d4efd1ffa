"""Hyperparameter training by the sum of block log marginal likelihoods (Kim & Kim 2014, Eq. 13).

Each scan's training points are grouped by block (the paper's ``y^i``; or by extended
block), each group is split into chunks of at most ``max_points_per_gp`` exactly as
the map does, and the sum of the chunks' log marginal likelihoods over a random,
seeded subset of blocks is maximised with L-BFGS-B. Positivity is a constraint by
construction: the optimiser works on log-values, inside bounds.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Iterable, Sequence

import numpy as np
import torch

from . import blocks as _blocks
from . import localgp
from ._validation import check_choice, check_int
from .blocks import BlockGrid
from .exceptions import InputError
from .kernels import HYPERPARAMETER_NAMES, Hyperparameters, Kernel, thin_plate_radius
from .optim import minimise
from .scans import Scan, training_data

__all__ = [
    "HyperparameterFit",
    "fit_hyperparameters",
    "maximise_lml",
    "prepare_scans",
]

logger = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class HyperparameterFit:
    """Result of :func:`fit_hyperparameters`.

    Attributes
    ----------
    hyperparameters : dict
        Fitted values of all four hyperparameters.
    initial : dict
        Starting values.
    history : list of float
        Sum of block log marginal likelihoods after each L-BFGS iteration (the first
        entry is at the start).
    trained : tuple of str
        Names that were optimised (the others were held fixed).
    n_blocks, n_gps, n_points : int
        Size of the training subset.
    success : bool
    message : str
        From the optimiser.
    seconds : float
    """

    hyperparameters: dict
    initial: dict
    history: list
    trained: tuple
    n_blocks: int
    n_gps: int
    n_points: int
    success: bool
    message: str
    seconds: float


def prepare_scans(scans: Iterable, gap: float) -> list[Scan]:
    """Validate a sequence of ``(points, origin)`` pairs or :class:`Scan` objects."""
    out = []
    for i, s in enumerate(scans):
        if isinstance(s, Scan):
            out.append(s)
            continue
        try:
            points, origin = s
        except (TypeError, ValueError):
            raise InputError(f"scan {i} must be a (points, origin) pair") from None
        try:
            out.append(Scan.from_arrays(points, origin, gap=gap))
        except InputError as exc:
            raise InputError(f"scan {i}: {exc}") from None
    if not out:
        raise InputError("no scans given")
    return out


def _training_gps(
    scans: Sequence[Scan],
    grid: BlockGrid,
    gap: float,
    cap: int | None,
    max_blocks: int,
    neighbourhood: str,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Padded inputs (G, n, 3) relative to their block, targets (G, n), mask, block count."""
    xs, ys, blocks_of_gp = [], [], []
    n_terms = 0
    for _s_i, scan in enumerate(scans):
        X, y = training_data(scan, gap)
        pb = grid.blocks_of_cells(grid.cells_of(X))
        if neighbourhood == "block":
            codes, members = _blocks.encode(pb), np.arange(len(X))
        else:
            codes, members = _blocks.extended_members(pb)
        chunks = _blocks.make_chunks(codes, members, cap, rng)
        origins = grid.block_origins(_blocks.decode(chunks.block_codes))
        for c in range(chunks.n_chunks):
            idx = chunks.members[c, : chunks.sizes[c]]
            b = chunks.chunk_block[c]
            xs.append(X[idx] - origins[b])
            ys.append(y[idx])
            blocks_of_gp.append(n_terms + b)
        n_terms += chunks.n_blocks
    # A random subset of (scan, block) terms, with all their chunks.
    chosen = rng.permutation(n_terms)[:max_blocks]
    keep = np.isin(np.asarray(blocks_of_gp), chosen)
    xs = [x for x, k in zip(xs, keep, strict=True) if k]
    ys = [v for v, k in zip(ys, keep, strict=True) if k]
    n = max(len(v) for v in ys)
    Xp = np.zeros((len(xs), n, 3))
    yp = np.zeros((len(xs), n))
    valid = np.zeros((len(xs), n), dtype=bool)
    for i, (x, v) in enumerate(zip(xs, ys, strict=True)):
        Xp[i, : len(v)], yp[i, : len(v)], valid[i, : len(v)] = x, v, True
    return Xp, yp, valid, len(chosen)


def fit_hyperparameters(
    scans: Iterable,
    *,
    kernel: Kernel,
    initial: Hyperparameters,
    grid: BlockGrid,
    gap: float,
    max_points_per_gp: int | None = 100,
    max_blocks: int = 256,
    train: Sequence[str] | None = None,
    neighbourhood: str = "block",
    bounds: dict | None = None,
    maxiter: int = 100,
    seed: int = 0,
    device: str | torch.device = "cpu",
    dtype: torch.dtype = torch.float64,
) -> HyperparameterFit:
    """Maximise the sum of block log marginal likelihoods over a random subset of blocks.

    Parameters
    ----------
    scans : iterable of (points, origin)
    kernel : Kernel
    initial : Hyperparameters
        Starting point; the names not trained keep these values.
    grid : BlockGrid
    gap : float
    max_points_per_gp : int or None
        Chunk cap, as in the map.
    max_blocks : int
        Size of the random subset of (scan, block) terms.
    train : sequence of str, optional
        Names to optimise; default ``sigma_f``, the kernel's length-scales and ``noise_std``.
    neighbourhood : {"block", "extended"}
        Group points by their own block (the paper's Eq. 13) or by extended block.
    bounds : dict, optional
        ``{name: (low, high)}`` in natural units; default ``initial / 1000 .. initial * 1000``
        (and, for a thin-plate ``ell_s``, at least the extended-block diagonal).
    maxiter : int
        L-BFGS-B iterations.
    seed : int
        Seeds the chunking and the block subset.

    Returns
    -------
    HyperparameterFit
    """
    t0 = time.perf_counter()
    neighbourhood = check_choice(neighbourhood, "neighbourhood", ("block", "extended"))
    max_blocks = check_int(max_blocks, "max_blocks")
    scans = prepare_scans(scans, gap)
    rng = np.random.default_rng(seed)
    Xp, yp, valid, n_blocks = _training_gps(
        scans, grid, gap, max_points_per_gp, max_blocks, neighbourhood, rng
    )
    bounds = dict(bounds or {})
    if "ell_s" not in bounds and thin_plate_radius(kernel, {"ell_s": 1.0}) is not None:
        # A thin-plate R must cover an extended block to stay a valid covariance.
        lo = max(initial.ell_s / 1e3, 3.0 * np.sqrt(3.0) * grid.block_size)
        bounds["ell_s"] = (lo, max(initial.ell_s * 1e3, 2 * lo))
    fit = maximise_lml(
        Xp,
        yp,
        valid,
        kernel=kernel,
        initial=initial,
        train=train,
        bounds=bounds,
        maxiter=maxiter,
        device=device,
        dtype=dtype,
    )
    return dataclasses.replace(fit, n_blocks=n_blocks, seconds=time.perf_counter() - t0)


def maximise_lml(
    X: np.ndarray,
    y: np.ndarray,
    valid: np.ndarray,
    *,
    kernel: Kernel,
    initial: Hyperparameters,
    train: Sequence[str] | None = None,
    bounds: dict | None = None,
    maxiter: int = 100,
    device: str | torch.device = "cpu",
    dtype: torch.dtype = torch.float64,
) -> HyperparameterFit:
    """Maximise the summed log marginal likelihood of a padded batch of independent GPs.

    Parameters
    ----------
    X : (G, n, 3) array
        Inputs of each GP, padded.
    y : (G, n) array
        Targets.
    valid : (G, n) bool array
        Real points.
    kernel, initial, train, bounds, maxiter
        As in :func:`fit_hyperparameters`.

    Returns
    -------
    HyperparameterFit
        ``n_blocks`` is the number of GPs here.
    """
    t0 = time.perf_counter()
    maxiter = check_int(maxiter, "maxiter")
    train = tuple(train) if train is not None else ("sigma_f", *kernel.uses, "noise_std")
    unknown = set(train) - set(HYPERPARAMETER_NAMES)
    if unknown or not train:
        raise InputError(
            f"`train` must name some of {list(HYPERPARAMETER_NAMES)}, got {list(train)}"
        )
    Xt = torch.as_tensor(X, dtype=dtype, device=device)
    yt = torch.as_tensor(y, dtype=dtype, device=device)
    mask = torch.as_tensor(valid, device=device)
    n_points = int(np.asarray(valid).sum())
    if n_points == 0:
        raise InputError("no training points")
    init = initial.to_dict()
    fixed = {
        k: torch.tensor(v, dtype=dtype, device=device) for k, v in init.items() if k not in train
    }

    def loss(params: dict[str, torch.Tensor]) -> torch.Tensor:
        gps = localgp.fit(Xt, yt, mask, kernel, {**fixed, **params})
        # The negative LML per point, so that the scale does not depend on the data size.
        return -localgp.log_marginal_likelihood(gps).sum() / n_points

    res = minimise(
        loss,
        {k: init[k] for k in train},
        positive=set(train),
        bounds=bounds,
        maxiter=maxiter,
        dtype=dtype,
        device=device,
    )
    fitted = {**init, **{k: float(v) for k, v in res.params.items()}}
    history = [-v * n_points for v in res.history]
    return HyperparameterFit(
        hyperparameters=fitted,
        initial=init,
        history=history,
        trained=train,
        n_blocks=len(X),
        n_gps=len(X),
        n_points=n_points,
        success=res.success,
        message=res.message,
        seconds=time.perf_counter() - t0,
    )
