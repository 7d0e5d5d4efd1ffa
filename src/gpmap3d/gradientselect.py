"""Choosing the prior's rms gradient G by a held-out occupancy log-loss on rays the scans
label themselves (used by :func:`gpmap3d.training.fit_hyperparameters`).

The log marginal likelihood of the training targets (0 at hits, −gap at virtual points)
says nothing about free space away from the surface, so it cannot choose the prior's
rms gradient G = σ_f √(3κ) (:mod:`gpmap3d.regularisation`): the bunny needs G ≈ 11, the
la3dm world G below 1. The rays do say something about free space: everything in
front of a hit is free, the cell just behind it is occupied. So, for each candidate G
on a log grid around the scale-aware start (:data:`GRADIENT_FACTORS`):

1. rays held out from every scan (:data:`HELDOUT_RAYS` of them, at most
   ``rays_per_scan``) label cells on themselves with
   :func:`~gpmap3d.occupancy.ray_samples` (free from 1 to ``depth`` cells in front of
   the hit, occupied up to one cell behind); their hits are left out of the field;
2. the blocks of a seeded subset of those cells (at most ``max_blocks``, and at most
   ``max_gps`` local GPs) are predicted as the map predicts them, from the other rays
   only: each scan's points in the extended block, split into chunks as the map splits
   them (``chunking``, cap), one exact float64 local GP per chunk, predicting the
   labelled cells only (one
   eigen-decomposition per chunk serves every candidate, :class:`ChunkSpectra`), fused
   over chunks and scans as the map fuses them (``fusion``,
   :func:`~gpmap3d.engine.expert_weights`);
3. PLSC α, β are fitted by maximum likelihood (:func:`~gpmap3d.occupancy.fit_plsc`,
   the map's self-calibration) on one half of the cells and the log-loss is scored on
   the other half, and the other way round (two-fold; the mean is the score).

The G with the lowest held-out log-loss wins. Only the blocks of the labelled cells are
predicted, and only at those cells, so a candidate costs a small share of an update.

**What it finds.** The labels prefer a low G wherever the targets are precise: the
field's mean alone then classifies the labelled cells, and a large prior variance only
pulls far cells toward p = 0.5 (the la3dm world chooses 1.44: held-out AUC 0.744 →
0.844). The loss rises again at the lowest G only where the noise is large against σ_f
(the mean then shrinks to the prior; the noisy 3DMatch frames choose 5.7). But the
labels never reach the inside of an object, where the bunny's band occupancy and the
meshes need the wide variance of a high G: with the chosen G the bunny (2.87) keeps
its AUC (0.986 against 0.990) but its mesh error grows from 0.12 to 0.32 mm, and the
3DMatch mesh's median distance to the depth points from 10.9 to 14.8 mm (Open3D's TSDF:
13.8). So :func:`gpmap3d.training.fit_hyperparameters` selects G only on request
(``select_gradient=True``).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence

import numpy as np
import torch

from . import blocks as _blocks
from . import localgp, threads
from ._validation import check_choice, check_int, check_positive
from .blocks import CHUNKINGS, BlockGrid
from .engine import FUSIONS, expert_increments, gpoe_normaliser
from .exceptions import InputError
from .kernels import Hyperparameters, Kernel
from .occupancy import default_plsc, fit_plsc, plsc
from .regularisation import gradient_scale
from .scans import Scan
from .trainingdata import SampleProblem, labelled_rays, sample_problem

__all__ = [
    "GRADIENT_FACTORS",
    "ChunkSpectra",
    "GradientSelection",
    "fuse",
    "fused_posterior",
    "heldout_log_loss",
    "log_losses",
    "select_gradient",
    "selected_hyperparameters",
    "selection_wanted",
]

#: Candidates of G, as factors of the start's G: 2^k for k = −5 … 1 (with the
#: paper's bunny start G0 ≈ 11.5: 0.36 … 23).
GRADIENT_FACTORS = tuple(2.0**k for k in range(-5, 2))

#: Local GPs one candidate may fit (:func:`select_gradient`'s ``max_gps``): an update
#: of the bunny's 4 scans fits 8,799 chunks, one of la3dm's 8 scans about 15,100.
MAX_GPS = 1000

#: Smallest probability the log-loss sees (one confident mistake costs 27.6 nats).
PROBABILITY_FLOOR = 1e-12

#: Chunks per batch of local GPs (bounds memory: 256 × 100² float64 is 20 MB).
BATCH_CHUNKS = 256


@dataclasses.dataclass(frozen=True)
class GradientSelection:
    """Result of :func:`select_gradient`.

    Attributes
    ----------
    candidates : tuple of float
        The G values tried (dimensionless), ascending.
    log_loss : tuple of float
        Held-out log-loss of each, nats per labelled cell (two-fold mean).
    standard_error : tuple of float
        Standard error of each one's mean loss minus the lowest one's (paired per cell).
    chosen : float
        The G with the lowest log-loss.
    n_samples, n_occupied : int
        Labelled cells scored (and the occupied ones among them).
    n_blocks, n_gps : int
        Blocks predicted and local GPs fitted per candidate.
    seconds : float
    """

    candidates: tuple
    log_loss: tuple
    standard_error: tuple
    chosen: float
    n_samples: int
    n_occupied: int
    n_blocks: int
    n_gps: int
    seconds: float

    def as_dict(self) -> dict:
        """JSON-serialisable fields."""
        return {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()
        }


@dataclasses.dataclass(frozen=True)
class ChunkSpectra:
    """Eigen-decomposition of every chunk's correlation matrix, shared by all candidates.

    With ``C = Q diag(λ) Qᵀ`` the chunk's correlation (σ_f = 1) and ``r² = σ_n²/σ_f²``,
    the chunk's GP (Rasmussen & Williams 2006, Eqs. 2.25-2.26) predicts a query with
    cross-correlations ``c`` as::

        mean = Σ_j w_j u_j / (λ_j + r²),   var = σ_f² (1 − Σ_j w_j² / (λ_j + r²))

    with ``w = Qᵀ c`` and ``u = Qᵀ y``: one decomposition serves every σ_f, so a
    candidate costs O(n q) per chunk instead of a factorisation.

    Attributes
    ----------
    lam : (C, n) float64 tensor
        Eigenvalues (clamped at 0); padding has 1 and w = u = 0.
    w : (C, n, q) float64 tensor
    w2 : (C, n, q) float64 tensor
        ``w²``.
    u : (C, n) float64 tensor
    """

    lam: torch.Tensor
    w: torch.Tensor
    w2: torch.Tensor
    u: torch.Tensor

    @classmethod
    def of(cls, problem: SampleProblem, kernel: Kernel, theta: dict) -> ChunkSpectra:
        """Decompose the chunks of ``problem`` with the length-scales of ``theta``."""
        t = {k: torch.tensor(float(v), dtype=torch.float64) for k, v in theta.items()}
        t["sigma_f"] = torch.tensor(1.0, dtype=torch.float64)
        lams, ws, us = [], [], []
        for start in range(0, problem.n_gps, BATCH_CHUNKS):
            s = slice(start, start + BATCH_CHUNKS)
            X, y = torch.as_tensor(problem.X[s]), torch.as_tensor(problem.y[s])
            vm = torch.as_tensor(problem.valid[s]).to(torch.float64)
            K = kernel(X, X, t) * (vm[:, :, None] * vm[:, None, :])
            K = K + torch.diag_embed(1.0 - vm)  # identity on padding
            lam, Q = torch.linalg.eigh(K)
            cross = kernel(X, torch.as_tensor(problem.Xq[s]), t) * vm[:, :, None]
            lams.append(lam.clamp_min(0.0))
            ws.append(Q.transpose(-1, -2) @ cross)
            us.append((Q.transpose(-1, -2) @ (y * vm)[..., None])[..., 0])
        w = torch.cat(ws)
        return cls(torch.cat(lams), w, w * w, torch.cat(us))

    def predict(self, sigma_f: float, noise_std: float) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean (C, q), metres, and variance (C, q), m², of every chunk at its queries,
        the variance clamped to ``[floor σ_f², σ_f²]`` as the map clamps it
        (:func:`gpmap3d.localgp.variance_floor`)."""
        d = 1.0 / (self.lam + (noise_std / sigma_f) ** 2)  # (C, n)
        mean = torch.bmm((d * self.u)[:, None, :], self.w)[:, 0]
        var = sigma_f**2 * (1.0 - torch.bmm(d[:, None, :], self.w2)[:, 0])
        k0 = sigma_f**2
        return mean, var.clamp(localgp.variance_floor(var.dtype) * k0, k0)


def fuse(
    problem: SampleProblem, mean: torch.Tensor, var: torch.Tensor, prior_var: float, fusion: str
) -> tuple[np.ndarray, np.ndarray]:
    """Fuse the chunks' predictions (C, q) of the labelled cells as the map fuses them.

    Per cell, with prior variance σ0² and each chunk's ``μ_k``, ``σ_k²`` and weight
    ``β_k`` (1 for the BCM; :func:`~gpmap3d.engine.expert_weights` otherwise, normalised
    to sum to 1 over a scan's chunks of a block for the gPoE)::

        λ = 1/σ0² + Σ_k β_k (1/σ_k² − 1/σ0²),   mean = Σ_k β_k μ_k/σ_k² / λ,   var = 1/λ

    Returns
    -------
    mean, var : (M,) float64 ndarrays
        Metres and m², at ``problem.xyz``.
    """
    pv = torch.tensor(float(prior_var), dtype=torch.float64)
    a, b, beta = expert_increments(mean, var, pv, fusion)
    if fusion == "gpoe":
        group = torch.as_tensor(problem.group)
        wsum = torch.zeros((int(group.max()) + 1, beta.shape[1]), dtype=torch.float64)
        scale = gpoe_normaliser(wsum.index_add_(0, group, beta))[group]
        a, b = a * scale, b * scale
    M = len(problem.xyz)
    idx = torch.as_tensor(problem.sample).clone()
    idx[idx < 0] = M  # padding goes to a spare slot
    xi = torch.zeros(M + 1, dtype=torch.float64).index_add_(0, idx.reshape(-1), a.reshape(-1))
    lam = torch.zeros(M + 1, dtype=torch.float64).index_add_(0, idx.reshape(-1), b.reshape(-1))
    lam = lam[:M] + 1.0 / pv
    return (xi[:M] / lam).numpy(), (1.0 / lam).numpy()


def fused_posterior(
    problem: SampleProblem,
    kernel: Kernel,
    theta: dict,
    fusion: str,
    spectra: ChunkSpectra | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Map posterior (M,) at the labelled cells: each chunk's exact float64 GP
    (:class:`ChunkSpectra`), fused as the map fuses them (:func:`fuse`).

    Parameters
    ----------
    problem : SampleProblem
    kernel : Kernel
    theta : dict
        The four hyperparameters (floats).
    fusion : {"bcm", "rbcm", "gpoe"}
    spectra : ChunkSpectra, optional
        ``ChunkSpectra.of(problem, kernel, theta)``, reused across values of σ_f and σ_n.

    Returns
    -------
    mean, var : (M,) float64 ndarrays
        Metres and m².
    """
    spectra = ChunkSpectra.of(problem, kernel, theta) if spectra is None else spectra
    mean, var = spectra.predict(float(theta["sigma_f"]), float(theta["noise_std"]))
    return fuse(problem, mean, var, float(theta["sigma_f"]) ** 2, fusion)


def log_losses(p: np.ndarray, occupied: np.ndarray) -> np.ndarray:
    """−log p(label) (M,) of probabilities ``p (M,)`` of occupied, nats; p clipped to
    [:data:`PROBABILITY_FLOOR`, 1 − :data:`PROBABILITY_FLOOR`]."""
    p = np.clip(p, PROBABILITY_FLOOR, 1.0 - PROBABILITY_FLOOR)
    return -np.where(occupied, np.log(p), np.log1p(-p))


def heldout_log_loss(
    mean: np.ndarray,
    var: np.ndarray,
    occupied: np.ndarray,
    prior_var: float,
    resolution: float,
    folds: np.ndarray,
) -> np.ndarray:
    """Two-fold held-out log-loss of PLSC fitted by maximum likelihood.

    α, β are fitted on each fold (:func:`~gpmap3d.occupancy.fit_plsc`, from
    :func:`~gpmap3d.occupancy.default_plsc`, β scaled by the explained variance as in
    the map) and the other fold is scored.

    Parameters
    ----------
    mean, var : (M,) arrays
        Posterior at the labelled cells, metres and m².
    occupied : (M,) bool array
    prior_var : float
        σ0², m².
    resolution : float
        Cell edge, metres (the PLSC start α0 = 10/resolution).
    folds : (M,) bool array
        True for the first fold; each fold must hold both classes.

    Returns
    -------
    losses : (M,) float64 ndarray
        −log p(label) of each cell under the PLSC fitted on the other fold, nats.
    """
    a0, b0 = default_plsc(resolution)
    losses = np.empty(len(mean))
    for train in (folds, ~folds):
        test = ~train
        alpha, beta = fit_plsc(
            mean[train], var[train], occupied[train], alpha0=a0, beta0=b0, prior_var=prior_var
        )
        p = plsc(mean[test], var[test], alpha, beta, prior_var=prior_var)
        losses[test] = log_losses(p, occupied[test])
    return losses


def _paired_se(losses: np.ndarray) -> np.ndarray:
    """(K,) standard error of each candidate's mean loss minus the best one's."""
    diff = losses - losses[int(np.argmin(losses.mean(1)))]
    return diff.std(1, ddof=1) / np.sqrt(losses.shape[1])


def _stratified_halves(occupied: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(M,) bool: a random half of each class (the first fold)."""
    first = np.zeros(len(occupied), dtype=bool)
    for cls in (True, False):
        idx = np.flatnonzero(occupied == cls)
        first[rng.permutation(idx)[: len(idx) // 2]] = True
    return first


def select_gradient(
    scans: Sequence[Scan],
    *,
    kernel: Kernel,
    hyperparameters: Hyperparameters,
    grid: BlockGrid,
    gap: float,
    max_points_per_gp: int | None = 100,
    chunking: str = "compact",
    fusion: str = "bcm",
    candidates: Sequence[float] | None = None,
    rays_per_scan: int = 500,
    max_blocks: int = 256,
    max_gps: int | None = MAX_GPS,
    depth: float = 5.0,
    seed: int = 0,
) -> GradientSelection:
    """Choose the prior's rms gradient G by the held-out occupancy log-loss of the
    module notes; the length-scales and the noise are held.

    Parameters
    ----------
    scans : sequence of Scan
    kernel : Kernel
    hyperparameters : Hyperparameters
        The lengths and noise to hold; their G times :data:`GRADIENT_FACTORS` are the
        default candidates.
    grid, gap, max_points_per_gp, chunking, fusion
        As the map's.
    candidates : sequence of float, optional
        G values to try (positive).
    rays_per_scan : int
        Most rays held out per scan (each labels a free and an occupied cell).
    max_blocks : int
        Most blocks predicted per candidate.
    max_gps : int or None
        Most local GPs (chunks over all scans) per candidate, its cost; blocks are
        added in a random order until one more would exceed it (:data:`MAX_GPS`).
    depth : float
        Deepest free labelled cell in front of a hit, cells: by default 5, the labels
        the map's own PLSC calibration uses (:class:`~gpmap3d.occupancy.SelfCalibration`).
    seed : int
        Seeds the held-out rays, the blocks, the chunking and the folds.

    Returns
    -------
    GradientSelection
    """
    t0 = time.perf_counter()
    fusion = check_choice(fusion, "fusion", FUSIONS)
    chunking = check_choice(chunking, "chunking", CHUNKINGS)
    rays_per_scan = check_int(rays_per_scan, "rays_per_scan")
    max_blocks = check_int(max_blocks, "max_blocks")
    depth = check_positive(depth, "depth")
    if depth < 1.0:
        raise InputError(f"`depth` must be at least 1 cell, got {depth}")
    base = hyperparameters.to_dict()
    g0 = gradient_scale(kernel, base)
    if candidates is None:
        candidates = [g0 * f for f in GRADIENT_FACTORS]
    candidates = sorted(check_positive(g, "candidates") for g in candidates)
    if not candidates:
        raise InputError("`candidates` must name at least one G")
    rng = np.random.default_rng([int(seed), 41])
    kept, xyz, occupied = labelled_rays(scans, grid.resolution, rays_per_scan, rng, depth=depth)
    if occupied.all() or not occupied.any():
        raise InputError("the scans gave too few rays to label free and occupied cells")
    problem = sample_problem(
        kept,
        xyz,
        occupied,
        grid=grid,
        gap=gap,
        cap=max_points_per_gp,
        chunking=chunking,
        max_blocks=max_blocks,
        max_gps=None if max_gps is None else check_int(max_gps, "max_gps"),
        rng=rng,
    )
    occ = problem.occupied
    folds = _stratified_halves(occ, rng)
    losses = []
    # One intra-op thread: many small operators; a spinning OpenMP team under a
    # competing process costs far more than it gains (see gpmap3d.threads.map_work).
    with threads.intra_op(1):
        spectra = ChunkSpectra.of(problem, kernel, base)
        for g in candidates:
            theta = {**base, "sigma_f": base["sigma_f"] * g / g0}
            mean, var = fused_posterior(problem, kernel, theta, fusion, spectra)
            prior_var = theta["sigma_f"] ** 2
            losses.append(heldout_log_loss(mean, var, occ, prior_var, grid.resolution, folds))
    losses = np.asarray(losses)
    best = int(np.argmin(losses.mean(1)))
    return GradientSelection(
        candidates=tuple(float(g) for g in candidates),
        log_loss=tuple(float(v) for v in losses.mean(1)),
        standard_error=tuple(float(v) for v in _paired_se(losses)),
        chosen=float(candidates[best]),
        n_samples=len(problem.xyz),
        n_occupied=int(problem.occupied.sum()),
        n_blocks=len(np.unique(_blocks.encode(grid.blocks_of_cells(grid.cells_of(problem.xyz))))),
        n_gps=problem.n_gps,
        seconds=time.perf_counter() - t0,
    )


def selection_wanted(select_gradient: bool, train) -> bool:
    """Validate the ``select_gradient`` option of
    :func:`gpmap3d.training.fit_hyperparameters` against its ``train``."""
    if not isinstance(select_gradient, bool | np.bool_):
        raise InputError(f"`select_gradient` must be True or False, got {select_gradient!r}")
    if select_gradient and train is not None and "sigma_f" in tuple(train):
        raise InputError(
            "select_gradient=True chooses G itself; it cannot be combined with 'sigma_f' "
            "in `train` (which trains G by the likelihood)"
        )
    return bool(select_gradient)


def selected_hyperparameters(
    scans: Sequence[Scan], *, kernel: Kernel, hyperparameters: dict, **options
) -> tuple[dict, GradientSelection]:
    """``hyperparameters`` with σ_f set to the G :func:`select_gradient` chooses
    (``options`` go to it), and the selection."""
    hp = Hyperparameters.from_any(hyperparameters)
    sel = select_gradient(scans, kernel=kernel, hyperparameters=hp, **options)
    scale = sel.chosen / gradient_scale(kernel, hp.to_dict())
    return dataclasses.replace(hp, sigma_f=hp.sigma_f * scale).to_dict(), sel
