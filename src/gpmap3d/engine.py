"""Predict every block a scan touches, batched over its chunks (the hot path).

A :class:`ScanProblem` holds the scan's training points, its
:class:`~gpmap3d.blocks.Chunks` and the block origins; :func:`cell_increments` and
:func:`block_increments` (called by the BCM state that needs them,
:meth:`gpmap3d.bcm.InformationState.increments`) turn it into BCM increments per
block. The batches are pure functions of their arguments, so they can run anywhere (a
Dask worker through :mod:`gpmap3d.distributed`, a GPU).

Coordinates are shifted to each chunk's block origin before any kernel is evaluated:
the test cells are then the same ``offsets (m³, 3)`` for every block, so ``K**`` and
its factor are shared, and the numbers stay small.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import time
from collections.abc import Iterator, Mapping

import numpy as np
import torch

from . import localgp, threads
from .blocks import BlockGrid, Chunks, decode
from .distributed import run_in_order
from .kernels import Grid, Kernel

__all__ = [
    "FUSIONS",
    "ScanProblem",
    "block_increments",
    "cell_increments",
    "expert_increments",
    "expert_weights",
    "gpoe_normaliser",
]

#: Fusion rules of independent (cell) predictions: the BCM of Kim & Kim (2014), the
#: robust BCM (Deisenroth & Ng 2015) and the generalised product of experts (Cao &
#: Fleet 2014), normalised over the chunks of one block in one scan.
FUSIONS = ("bcm", "rbcm", "gpoe")


def expert_weights(var: torch.Tensor, prior_var: torch.Tensor, fusion: str) -> torch.Tensor | None:
    """Weight β of each expert's prediction of each cell; None for the BCM (β = 1).

    Robust BCM and gPoE weigh an expert by the information it has about the cell, the
    entropy it removes from the prior: ``β = ½ log(σ0² / σ²)`` (≥ 0). A chunk far from a
    cell says nothing about it and gets β ≈ 0 instead of one vote.
    """
    if fusion == "bcm":
        return None
    return 0.5 * torch.log(prior_var / var).clamp_min_(0.0)


def expert_increments(
    mean: torch.Tensor, var: torch.Tensor, prior_var: torch.Tensor, fusion: str
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Each expert's weighted information increments of its cells, and its weights.

    Returns ``β μ/σ²``, ``β (1/σ² − 1/σ0²)`` (shapes of ``mean``) and β
    (:func:`expert_weights`; None for the BCM, where β = 1).
    """
    a, b = mean / var, 1.0 / var - 1.0 / prior_var
    beta = expert_weights(var, prior_var, fusion)
    if beta is not None:
        a, b = beta * a, beta * b
    return a, b, beta


def gpoe_normaliser(weight_sum: torch.Tensor) -> torch.Tensor:
    """1 / Σβ per cell for the gPoE; 0 where no expert knows anything (Σβ = 0), so those
    cells keep the prior: no increment."""
    return torch.where(weight_sum > 0, 1.0 / weight_sum, torch.zeros_like(weight_sum))


@dataclasses.dataclass
class ScanProblem:
    """The local GPs of one scan.

    Attributes
    ----------
    X : (N, 3) tensor
        Training inputs (hits and empty points), metres.
    y : (N,) tensor
        Targets.
    chunks : Chunks
        Which points each local GP uses and which block it predicts.
    origins : (K, 3) tensor
        Corner of each block in ``chunks.block_codes``.
    offsets : (m³, 3) tensor
        Cell centres relative to a block corner.
    kernel, theta
        Covariance function and hyperparameters.
    """

    X: torch.Tensor
    y: torch.Tensor
    chunks: Chunks
    origins: torch.Tensor
    offsets: torch.Tensor
    kernel: Kernel
    theta: Mapping[str, torch.Tensor]
    seconds: dict[str, float] = dataclasses.field(
        default_factory=lambda: {"predict": 0.0, "update": 0.0}
    )
    jitter: float = 0.0
    #: For a :meth:`subset`: the index of each of its blocks in the full problem.
    block_ids: np.ndarray | None = None
    #: How the chunks of one block are combined (:data:`FUSIONS`).
    fusion: str = "bcm"

    @classmethod
    def of_scan(
        cls,
        X: np.ndarray,
        y: np.ndarray,
        chunks: Chunks,
        grid: BlockGrid,
        offsets: torch.Tensor,
        kernel: Kernel,
        theta: Mapping[str, torch.Tensor],
        fusion: str = "bcm",
    ) -> ScanProblem:
        """The problem of a scan's training points ``X (N, 3)``, ``y (N,)`` and its chunks,
        as tensors of the dtype and on the device of ``offsets``."""

        def tensor(a: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(a, dtype=offsets.dtype, device=offsets.device)

        origins = grid.block_origins(decode(chunks.block_codes))
        return cls(
            tensor(X), tensor(y), chunks, tensor(origins), offsets, kernel, theta, fusion=fusion
        )

    def block_index(self, chunk_idx: np.ndarray) -> np.ndarray:
        """Index in the full problem's ``chunks.block_codes`` of each chunk's block."""
        local = self.chunks.chunk_block[chunk_idx]
        return local if self.block_ids is None else self.block_ids[local]

    @functools.cached_property
    def cells(self) -> Grid:
        """The block's cells as a :class:`~gpmap3d.kernels.Grid` (fast kernel evaluation)."""
        return Grid.from_points(self.offsets)

    def gather(self, idx: np.ndarray):
        """Padded inputs (B, n, 3), targets (B, n), mask and block index of chunks ``idx``."""
        c = self.chunks
        n = int(c.sizes[idx].max())
        dev = self.X.device
        mem = torch.as_tensor(c.members[idx, :n], device=dev)
        valid = mem >= 0
        mem = mem.clamp_min(0)
        block = torch.as_tensor(c.chunk_block[idx], device=dev)
        Xb = self.X[mem] - self.origins[block][:, None, :]
        return Xb, self.y[mem], valid, block

    def subset(self, idx: np.ndarray) -> ScanProblem:
        """The problem of chunks ``idx`` alone, with only the points and blocks they use.

        This is what a distributed task receives: its chunks' training points, their
        block origins and the shared cell offsets, not the whole scan or map.
        ``sub.block_ids`` maps its blocks back to this problem's.
        """
        c = self.chunks
        members = c.members[idx, : int(c.sizes[idx].max())]
        used = np.unique(members[members >= 0])
        local = np.where(members >= 0, np.searchsorted(used, members), -1)
        blocks, chunk_block = np.unique(c.chunk_block[idx], return_inverse=True)
        sub = Chunks(
            block_codes=c.block_codes[blocks],
            chunk_block=chunk_block,
            members=local,
            sizes=c.sizes[idx],
        )
        used_t = torch.as_tensor(used, device=self.X.device)
        return ScanProblem(
            X=self.X[used_t],
            y=self.y[used_t],
            chunks=sub,
            origins=self.origins[torch.as_tensor(blocks, device=self.X.device)],
            offsets=self.offsets,
            kernel=self.kernel,
            theta=self.theta,
            block_ids=blocks if self.block_ids is None else self.block_ids[blocks],
            fusion=self.fusion,
        )


def _cell_batch(
    p: ScanProblem, idx: np.ndarray
) -> tuple[np.ndarray, torch.Tensor, torch.Tensor, float, float]:
    """Independent prediction of chunks ``idx`` of ``p`` (one batch).

    Returns the block index of each chunk (in the full problem), ``β μ/σ²`` and
    ``β (1/σ² − λ0)`` (C, m³) with the weights β of ``p.fusion``
    (:func:`expert_weights`), β itself for the gPoE (else None), the largest jitter
    and the seconds taken. A pure function of its arguments, so it runs the same
    locally or on a worker.
    """
    t0 = time.perf_counter()
    Xb, yb, valid, _ = p.gather(idx)
    gps = localgp.fit(Xb, yb, valid, p.kernel, p.theta)
    mean, var = localgp.predict(gps, p.cells)
    a, b, beta = expert_increments(mean, var, p.kernel.variance(p.theta), p.fusion)
    if p.fusion != "gpoe":  # the gPoE's weights are normalised per block later
        beta = None
    jitter = float(gps.jitter.max()) if gps.jitter.numel() else 0.0
    return p.block_index(idx), a, b, beta, jitter, time.perf_counter() - t0


def _block_batch(p: ScanProblem, idx: np.ndarray, L0: torch.Tensor):
    """Dependent prediction of chunks ``idx`` of ``p``: block index, ``Ut``, ``ξ̃`` per chunk."""
    t0 = time.perf_counter()
    Xb, yb, valid, _ = p.gather(idx)
    gps = localgp.fit(Xb, yb, valid, p.kernel, p.theta, factorize=False)
    Ut, xi, jitter = localgp.whitened_information(gps, p.cells, L0)
    j = float(jitter.max()) if jitter.numel() else 0.0
    return p.block_index(idx), Ut, xi, j, time.perf_counter() - t0


def _run_batches(p: ScanProblem, nbytes, fn, *args, executor=None) -> Iterator:
    """Apply ``fn(problem, chunk_idx, *args)`` to every batch of ``p``'s chunks, in order.

    On the CPU, the batches run on :func:`~gpmap3d.threads.worker_count` threads with
    one torch intra-op thread each, and come back in plan order
    (:func:`gpmap3d.threads.ordered`): the caller sums them in the same order for any
    thread count, so the map is bit-identical. The calling thread also computes with
    one intra-op thread until the generator ends (:func:`gpmap3d.threads.intra_op`;
    the sums over the results run there). At most a few batches are in flight
    (bounded memory). The last element of ``fn``'s result, its seconds, becomes the
    time the caller waited for that batch, so the seconds add up to wall time. With
    a Dask client, the batches go to tasks that hold only their own chunks' data
    (:meth:`ScanProblem.subset`, which gathers the same values), through
    :func:`~gpmap3d.distributed.run_in_order`.
    """
    plan = list(localgp.batch_plan(p.chunks.sizes, nbytes))
    if executor is not None:
        subs = [p.subset(idx) for idx in plan]
        yield from run_in_order(executor, _whole, subs, (fn, *args))
        return
    cpu = p.X.device.type == "cpu"
    workers = threads.worker_count() if cpu else 1
    p.cells  # noqa: B018 - the shared cached property, built once before the threads start
    with (
        threads.intra_op(1) if cpu else contextlib.nullcontext(),
        contextlib.closing(threads.ordered(lambda i: fn(p, i, *args), plan, workers)) as results,
    ):
        t0 = time.perf_counter()
        for result in results:
            yield (*result[:-1], time.perf_counter() - t0)
            t0 = time.perf_counter()


def _whole(sub: ScanProblem, fn, *args):
    """``fn`` on every chunk of a sub-problem (what one distributed batch runs)."""
    return fn(sub, np.arange(sub.chunks.n_chunks), *args)


def cell_increments(p: ScanProblem, executor=None) -> tuple[torch.Tensor, torch.Tensor]:
    """Independent prediction of every chunk, summed per block as BCM increments.

    With ``p.fusion`` "bcm" every chunk is one expert; "rbcm" weighs each by β
    (:func:`expert_weights`); "gpoe" first combines the scan's chunks of a block into
    one prediction with weights β normalised to sum to one per cell, which the BCM then
    fuses with earlier scans (the chunks of one scan share their region and are not
    independent; successive scans are).

    Parameters
    ----------
    p : ScanProblem
    executor : dask.distributed.Client, optional
        Run the batches as tasks on its cluster.

    Returns
    -------
    dxi : (K, m³) tensor
        ``Σ_chunks β μ/σ²`` per block of ``p.chunks.block_codes``.
    dlam : (K, m³) tensor
        ``Σ_chunks β (1/σ² − λ0)``.
    """
    K, Q = p.chunks.n_blocks, p.offsets.shape[0]
    dtype, dev = p.X.dtype, p.X.device
    dxi = torch.zeros((K, Q), dtype=dtype, device=dev)
    dlam = torch.zeros((K, Q), dtype=dtype, device=dev)

    def nbytes(n: int) -> int:
        return localgp.predict_bytes(n, Q, p.kernel, dtype, dev)

    wsum = torch.zeros((K, Q), dtype=dtype, device=dev) if p.fusion == "gpoe" else None
    batches = _run_batches(p, nbytes, _cell_batch, executor=executor)
    for blocks, a, b, beta, jitter, seconds in batches:
        block = torch.as_tensor(blocks, device=dev)
        dxi.index_add_(0, block, a.to(dev))
        dlam.index_add_(0, block, b.to(dev))
        if wsum is not None:
            wsum.index_add_(0, block, beta.to(dev))
        p.jitter = max(p.jitter, jitter)
        p.seconds["predict"] += seconds
    if wsum is not None:
        scale = gpoe_normaliser(wsum)
        dxi.mul_(scale)
        dlam.mul_(scale)
    return dxi, dlam


def block_increments(
    p: ScanProblem, L0: torch.Tensor, executor=None
) -> Iterator[tuple[np.ndarray, torch.Tensor, torch.Tensor]]:
    """Dependent prediction of every chunk, as whitened BCM information (Eqs. 17-18).

    Chunks are processed in batches under the memory budget; each batch yields the
    low-rank factors of its information increments, which
    :meth:`~gpmap3d.bcm.BlockState.add` applies in place (a Q×Q increment per chunk is
    never formed).

    Parameters
    ----------
    p : ScanProblem
    L0 : (m³, m³) tensor
        Cholesky factor of the prior covariance of a block's cells.
    executor : dask.distributed.Client, optional
        Run the batches as tasks on its cluster.

    Yields
    ------
    blocks : (B,) int64 ndarray
        Index into ``p.chunks.block_codes`` of each chunk of the batch.
    Ut : (B, m³, n) tensor
        Chunk ``b`` adds ``Ut[b] Ut[b]ᵀ = L0ᵀ (Σ_b⁻¹ − K**⁻¹) L0`` to its block's Λ̃.
    xi_w : (B, m³) tensor
        ``L0ᵀ Σ_b⁻¹ μ_b``.
    """
    Q = p.offsets.shape[0]
    item = torch.finfo(p.X.dtype).bits // 8

    def nbytes(n: int) -> int:
        return item * (4 * n * n + 4 * n * Q)

    dev = p.X.device
    for blocks, Ut, xi, jitter, seconds in _run_batches(
        p, nbytes, _block_batch, L0, executor=executor
    ):
        p.jitter = max(p.jitter, jitter)
        p.seconds["predict"] += seconds
        yield blocks, Ut.to(dev), xi.to(dev)
