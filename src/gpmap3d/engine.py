"""Predict every block a scan touches, batched over its chunks (the hot path).

The map code calls these with the scan's training points, its :class:`~gpmap3d.blocks.Chunks`
and the block origins; they return the BCM increments per block. They are pure
functions of their arguments, so they can run anywhere (a worker, a GPU).

Coordinates are shifted to each chunk's block origin before any kernel is evaluated:
the test cells are then the same ``offsets (m³, 3)`` for every block, so ``K**`` and
its factor are shared, and the numbers stay small.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Iterator, Mapping

import numpy as np
import torch

from . import localgp
from .blocks import Chunks
from .kernels import Grid, Kernel

__all__ = ["ScanProblem", "block_increments", "cell_increments"]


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

    def _note_jitter(self, j: torch.Tensor) -> None:
        if j.numel():
            self.jitter = max(self.jitter, float(j.max()))


def cell_increments(p: ScanProblem) -> tuple[torch.Tensor, torch.Tensor]:
    """Independent prediction of every chunk, summed per block as BCM increments.

    Returns
    -------
    dxi : (K, m³) tensor
        ``Σ_chunks μ/σ²`` per block of ``p.chunks.block_codes``.
    dlam : (K, m³) tensor
        ``Σ_chunks (1/σ² − λ0)``.
    """
    K, Q = p.chunks.n_blocks, p.offsets.shape[0]
    dtype, dev = p.X.dtype, p.X.device
    dxi = torch.zeros((K, Q), dtype=dtype, device=dev)
    dlam = torch.zeros((K, Q), dtype=dtype, device=dev)
    lam0 = 1.0 / p.kernel.variance(p.theta)
    item = torch.finfo(dtype).bits // 8

    def nbytes(n: int) -> int:
        return item * (3 * n * n + 4 * n * Q + 4 * Q)

    t0 = time.perf_counter()
    for idx in localgp.batch_plan(p.chunks.sizes, nbytes):
        Xb, yb, valid, block = p.gather(idx)
        gps = localgp.fit(Xb, yb, valid, p.kernel, p.theta)
        mean, var = localgp.predict(gps, p.cells)
        p._note_jitter(gps.jitter)
        dxi.index_add_(0, block, mean / var)
        dlam.index_add_(0, block, 1.0 / var - lam0)
    p.seconds["predict"] += time.perf_counter() - t0
    return dxi, dlam


def block_increments(
    p: ScanProblem, L0: torch.Tensor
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

    Yields
    ------
    blocks : (B,) int64 ndarray
        Index into ``p.chunks.block_codes`` of each chunk of the batch.
    Ut : (B, m³, n) tensor
        Chunk ``b`` adds ``Ut[b] Ut[b]ᵀ = L0ᵀ (Σ_b⁻¹ − K**⁻¹) L0`` to its block's Λ̃.
    xi_w : (B, m³) tensor
        ``L0ᵀ Σ_b⁻¹ μ_b``.
    """
    c = p.chunks
    Q = p.offsets.shape[0]
    item = torch.finfo(p.X.dtype).bits // 8

    def nbytes(n: int) -> int:
        return item * (4 * n * n + 4 * n * Q)

    for idx in localgp.batch_plan(c.sizes, nbytes):
        t0 = time.perf_counter()
        Xb, yb, valid, _ = p.gather(idx)
        gps = localgp.fit(Xb, yb, valid, p.kernel, p.theta, factorize=False)
        Ut, xi, jitter = localgp.whitened_information(gps, p.cells, L0)
        p._note_jitter(jitter)
        p.seconds["predict"] += time.perf_counter() - t0
        yield c.chunk_block[idx], Ut, xi
