"""The predicted blocks of a map: block codes → state rows, and their fused BCM state.

A :class:`BlockMap` is the data of a :class:`~gpmap3d.GPMap` (besides its parameters
and counters): queries read it, :meth:`~gpmap3d.GPMap.crop` cuts it, and
:mod:`gpmap3d.io.mapfile` writes and rebuilds it. Row ``r`` of the state holds block
``codes[r]``; a cell of a block never predicted has the prior, mean 0 and variance
k(x, x).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterable, Iterator, Mapping

import numpy as np

from . import blocks as _blocks
from . import memory
from .bcm import Increments, InformationState
from .blocks import BlockGrid, BlockIndex
from .exceptions import InputError
from .types import CellTable

__all__ = ["BlockMap"]

#: Undo logs larger than this (bytes) are handed back to the OS when freed
#: (:func:`gpmap3d.memory.release_freed`).
RELEASE_AFTER = 64 * 2**20


class BlockMap:
    """Predicted blocks on ``grid`` and their information ``state``.

    Parameters
    ----------
    grid : BlockGrid
    state : InformationState
        Row ``r`` holds block ``codes[r]``.
    codes : (K,) int64 ndarray, optional
        Unique block codes of the state's rows (default: none, for an empty state).
    """

    def __init__(
        self, grid: BlockGrid, state: InformationState, codes: np.ndarray | None = None
    ) -> None:
        codes = np.zeros(0, dtype=np.int64) if codes is None else np.asarray(codes, np.int64)
        self.grid = grid
        self.state = state
        if len(np.unique(codes)) != len(codes) or len(codes) != len(state):
            raise ValueError("a BlockMap needs unique codes, one per row of its state")
        self.index = BlockIndex()
        self.index.insert(codes)

    def __len__(self) -> int:
        return len(self.index)

    @property
    def nbytes(self) -> int:
        """Memory of the state and the index, bytes."""
        return self.state.nbytes + self.index.nbytes

    @property
    def codes(self) -> np.ndarray:
        """(K,) int64 block codes, in row order."""
        return self.index.codes

    @property
    def keys(self) -> np.ndarray:
        """(K, 3) int64 block keys, in row order."""
        return _blocks.decode(self.index.codes)

    def insert(self, codes: np.ndarray) -> tuple[np.ndarray, int]:
        """Rows of blocks ``codes (N,)`` (unique), appending the absent ones at the prior.

        Returns the rows (N,) and how many blocks were new.
        """
        rows, n_new = self.index.insert(codes)
        self.state.extend(n_new)
        return rows, n_new

    @contextlib.contextmanager
    def _transaction(self) -> Iterator[Callable[[np.ndarray], None]]:
        """All or nothing: changes inside either stay whole or are undone exactly.

        Yields ``touch(rows)``, to call before changing rows that existed before: the
        first time, it copies them aside (the undo log holds each old block once). On
        any exception (a numerical error in a later batch, ``MemoryError``,
        ``KeyboardInterrupt``, a lost Dask worker) the copies go back, the blocks
        appended meanwhile are dropped, the index is restored, and the exception goes on.
        """
        n0, index0 = len(self), self.index.snapshot()
        undo: list[tuple[np.ndarray, InformationState]] = []
        saved = np.zeros(n0, dtype=bool)

        def touch(rows: np.ndarray) -> None:
            old = np.unique(rows[rows < n0])
            old = old[~saved[old]]
            if len(old):
                # Pages sized to the copy: a few rows touched per batch would otherwise
                # each hold whole pages (2.4 GB more peak memory on the bunny's block map).
                undo.append((old, self.state.take(old, page=len(old))))
                saved[old] = True

        try:
            yield touch
        except BaseException:
            for old, copy in reversed(undo):
                self.state.put(old, copy)
            self.state.truncate(n0)
            self.index.restore(index0)
            raise
        finally:
            if sum(copy.nbytes for _, copy in undo) > RELEASE_AFTER:
                undo.clear()
                memory.release_freed()

    def apply(
        self, codes: np.ndarray, increments: Iterable[Increments], keep: float = 1.0
    ) -> tuple[int, float]:
        """Fuse one scan, all or nothing (:meth:`_transaction`): insert blocks ``codes
        (K,)`` (unique; new ones at the prior) and add every batch of ``increments``
        (block index into ``codes``, then the state's tensors) to their rows.

        ``keep`` < 1 first pulls the scan's old blocks toward the prior
        (:meth:`InformationState.forget <gpmap3d.bcm.InformationState.forget>`).

        Returns
        -------
        n_new : int
            Blocks appended.
        seconds : float
            Time spent fusing (not computing the increments), seconds.
        """
        # Closing a streamed batch generator at once (not when the traceback that holds
        # it dies) stops the engine's worker threads right after a failure.
        stream = iter(increments)
        closing = (
            contextlib.closing(stream) if hasattr(stream, "close") else contextlib.nullcontext()
        )
        with closing, self._transaction() as touch:
            t0 = time.perf_counter()
            n0 = len(self)
            rows, n_new = self.insert(codes)
            if keep < 1.0:
                old = rows[rows < n0]
                touch(old)
                self.state.forget(old, keep)
            seconds = time.perf_counter() - t0
            for blocks, a, b in stream:
                t0 = time.perf_counter()
                touch(rows[blocks])
                self.state.add(rows[blocks], a, b)
                seconds += time.perf_counter() - t0
        return n_new, seconds

    def merge(self, other: BlockMap) -> int:
        """Add what the scans of ``other`` (same grid and state kind) added to its blocks,
        all or nothing; returns how many of its blocks were new here."""
        with self._transaction() as touch:
            rows, n_new = self.insert(other.codes)
            touch(rows)
            self.state.absorb(rows, other.state, np.arange(len(other)))
        return n_new

    def take(self, rows: np.ndarray) -> BlockMap:
        """A new map holding blocks ``rows`` of this one, in that order."""
        return BlockMap(self.grid, self.state.take(rows), self.index.codes[rows])

    def predict(self, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fused mean and variance (M,) of the cell containing each point ``xyz (M, 3)``."""
        mean = np.zeros(len(xyz))
        var = np.full(len(xyz), self.state.prior_var)
        if len(xyz) == 0 or len(self) == 0:
            return mean, var
        cells = self.grid.cells_of(xyz)
        keys = self.grid.blocks_of_cells(cells)
        ok = _blocks.in_range(keys)
        codes = np.full(len(xyz), -1, dtype=np.int64)
        codes[ok] = _blocks.encode(keys[ok])
        rows, local = self.index.lookup(codes), self.grid.local_index(cells)
        found = rows >= 0
        if found.any():
            mu, s2 = self.state.cell_mean_var(rows[found], local[found])
            mean[found] = mu.cpu().numpy()
            var[found] = s2.cpu().numpy()
        return mean, var

    def fields(self) -> tuple[np.ndarray, np.ndarray]:
        """Fused mean and variance (K, m³) of every cell of every block, in row order."""
        mean, var = self.state.mean_var(np.arange(len(self)))
        return mean.cpu().numpy(), var.cpu().numpy()

    def cells(self) -> CellTable:
        """Centres, means and variances of all predicted cells, block by block."""
        if not len(self):
            return CellTable(np.zeros((0, 3)), np.zeros(0), np.zeros(0))
        mean, var = self.fields()
        xyz = self.grid.cell_centres(self.keys).reshape(-1, 3)
        return CellTable(xyz, mean.reshape(-1), var.reshape(-1))

    def overlapping(self, lo, hi) -> np.ndarray:
        """(K,) bool: which blocks overlap the box ``[lo, hi]`` (corners (3,), metres)."""
        lo = np.asarray(lo, dtype=np.float64).reshape(3)
        hi = np.asarray(hi, dtype=np.float64).reshape(3)
        if not (np.isfinite(lo).all() and np.isfinite(hi).all() and (lo <= hi).all()):
            raise InputError(f"crop box must be finite with lo <= hi, got {lo}, {hi}")
        corner = self.keys * self.grid.block_size
        return np.all((corner + self.grid.block_size > lo) & (corner < hi), axis=1)

    def information(self, key) -> tuple[np.ndarray, np.ndarray]:
        """ξ (m³,) and Λ (m³, m³) of block ``key`` (block states only)."""
        row = self.index.lookup(_blocks.encode(np.asarray(key).reshape(1, 3)))
        if row[0] < 0:
            raise InputError(f"block {list(key)} has not been predicted")
        xi, lam = self.state.information(row)
        return xi[0].cpu().numpy(), lam[0].cpu().numpy()

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The state's arrays, then ``codes``: the map file's arrays."""
        return {**self.state.to_arrays(), "codes": self.index.codes}

    def append_arrays(self, arrays: Mapping[str, np.ndarray]) -> None:
        """Append the blocks of ``arrays`` (as from :meth:`to_arrays`; codes new and unique)."""
        codes = np.asarray(arrays["codes"], dtype=np.int64)
        if len(np.unique(codes)) != len(codes) or (self.index.lookup(codes) >= 0).any():
            raise ValueError("appended block codes must be new and unique")
        self.index.insert(codes)
        self.state.append_arrays(arrays)
