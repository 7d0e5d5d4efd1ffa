"""Spatial partitioning into blocks and cells (Kim & Kim 2014, Sec. 3).

Conventions: world coordinates ``xyz`` in metres; integer cell indices ``ijk`` with
cell ``ijk`` covering ``[ijk, ijk + 1) * resolution`` and centred at
``(ijk + 0.5) * resolution``; block key ``floor(ijk / m)`` with ``m`` cells per block
edge, i.e. ``floor(xyz / block_size)`` up to round-off at the borders. Inside a block,
cells are stored in C order of the local index (i, j, k) along (x, y, z):
``flat = (i * m + j) * m + k``.

Block keys are packed into one int64 *code* (21 bits per axis), which sorts and
hashes fast in NumPy.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ._validation import check_int, check_positive
from .exceptions import InputError

__all__ = [
    "CHUNKINGS",
    "NEIGHBOURS",
    "BlockGrid",
    "BlockIndex",
    "Chunks",
    "decode",
    "encode",
    "extended_members",
    "make_chunks",
    "morton",
]

_BITS = 21
_OFFSET = 1 << (_BITS - 1)
_MASK = (1 << _BITS) - 1
KEY_MIN, KEY_MAX = -_OFFSET, _OFFSET - 1

# The 27 offsets of a block and its neighbours; (0, 0, 0) is number 13.
NEIGHBOURS = np.stack(
    np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1], indexing="ij"), axis=-1
).reshape(-1, 3)


def in_range(keys: np.ndarray) -> np.ndarray:
    """(N,) bool: whether each block key (N, 3) can be encoded."""
    return np.all((keys >= KEY_MIN) & (keys <= KEY_MAX), axis=1)


def encode(keys: np.ndarray) -> np.ndarray:
    """Pack block keys (N, 3) int into codes (N,) int64.

    Raises
    ------
    InputError
        If a key is outside ±2^20 blocks per axis.
    """
    keys = np.asarray(keys, dtype=np.int64)
    ok = in_range(keys)
    if not ok.all():
        i = int(np.flatnonzero(~ok)[0])
        raise InputError(
            f"block key {keys[i].tolist()} is outside the supported range "
            f"[{KEY_MIN}, {KEY_MAX}] per axis; the point is too far from the origin "
            "for this block size"
        )
    k = keys + _OFFSET
    return (k[:, 0] << (2 * _BITS)) | (k[:, 1] << _BITS) | k[:, 2]


def decode(codes: np.ndarray) -> np.ndarray:
    """Unpack codes (N,) int64 into block keys (N, 3) int64."""
    codes = np.asarray(codes, dtype=np.int64)
    return (
        np.stack([(codes >> (2 * _BITS)) & _MASK, (codes >> _BITS) & _MASK, codes & _MASK], axis=1)
        - _OFFSET
    )


@dataclasses.dataclass(frozen=True)
class BlockGrid:
    """The cell and block lattice.

    Parameters
    ----------
    resolution : float
        Cell edge, metres.
    block_size : float
        Block edge, metres; a whole multiple of ``resolution``.
    """

    resolution: float
    block_size: float

    def __post_init__(self) -> None:
        res = check_positive(self.resolution, "resolution")
        bs = check_positive(self.block_size, "block_size")
        m = round(bs / res)
        if m < 1 or abs(m * res - bs) > 1e-9 * bs:
            raise InputError(
                f"`block_size` ({bs}) must be a whole multiple of `resolution` ({res}); "
                f"the ratio is {bs / res:.6g}"
            )
        object.__setattr__(self, "resolution", res)
        object.__setattr__(self, "block_size", m * res)

    @property
    def m(self) -> int:
        """Cells per block edge."""
        return round(self.block_size / self.resolution)

    @property
    def cells_per_block(self) -> int:
        """Cells per block, m³."""
        return self.m**3

    def cells_of(self, xyz: np.ndarray) -> np.ndarray:
        """Cell indices ``floor(xyz / resolution)`` (N, 3) int64 of points (N, 3)."""
        return np.floor(xyz / self.resolution).astype(np.int64)

    def blocks_of_cells(self, ijk: np.ndarray) -> np.ndarray:
        """Block keys (N, 3) int64 of cell indices (N, 3)."""
        return np.floor_divide(ijk, self.m)

    def local_index(self, ijk: np.ndarray) -> np.ndarray:
        """Flat index (N,) in [0, m³) of each cell inside its block."""
        loc = np.mod(ijk, self.m)
        return (loc[:, 0] * self.m + loc[:, 1]) * self.m + loc[:, 2]

    def cell_offsets(self) -> np.ndarray:
        """Cell centres (m³, 3) relative to the block origin ``key * block_size``, metres."""
        r = np.arange(self.m)
        ijk = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
        return (ijk + 0.5) * self.resolution

    def block_origins(self, keys: np.ndarray) -> np.ndarray:
        """Corner (N, 3) float64 of each block key (N, 3), metres."""
        return np.asarray(keys, dtype=np.float64) * self.block_size

    def cell_centres(self, keys: np.ndarray) -> np.ndarray:
        """All cell centres (N, m³, 3) of blocks (N, 3), metres."""
        return self.block_origins(keys)[:, None, :] + self.cell_offsets()[None, :, :]


class BlockIndex:
    """Maps block codes to storage rows, in insertion order, with vectorised lookup."""

    def __init__(self) -> None:
        self.codes = np.empty(0, dtype=np.int64)
        self._sorted = self.codes
        self._perm = np.empty(0, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.codes)

    @property
    def nbytes(self) -> int:
        """Memory of the index, bytes (24 per block)."""
        return self.codes.nbytes + self._sorted.nbytes + self._perm.nbytes

    def snapshot(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The index's arrays, for :meth:`restore` (:meth:`insert` replaces them, never
        changes them in place, so no copy is needed)."""
        return self.codes, self._sorted, self._perm

    def restore(self, snapshot: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
        """Go back to the state of :meth:`snapshot`."""
        self.codes, self._sorted, self._perm = snapshot

    def lookup(self, codes: np.ndarray) -> np.ndarray:
        """Rows (N,) int64 of ``codes`` (N,), −1 where a code is absent."""
        codes = np.asarray(codes, dtype=np.int64)
        if len(self.codes) == 0:
            return np.full(len(codes), -1, dtype=np.int64)
        pos = np.searchsorted(self._sorted, codes)
        pos = np.minimum(pos, len(self._sorted) - 1)
        found = self._sorted[pos] == codes
        return np.where(found, self._perm[pos], -1)

    def insert(self, codes: np.ndarray) -> tuple[np.ndarray, int]:
        """Rows of ``codes`` (unique), appending the absent ones.

        Returns
        -------
        rows : (N,) int64 ndarray
        n_new : int
            How many codes were appended (they get rows ``len(self) - n_new ...``).
        """
        rows = self.lookup(codes)
        new = rows < 0
        n_new = int(new.sum())
        if n_new:
            start = len(self.codes)
            rows[new] = np.arange(start, start + n_new)
            self.codes = np.concatenate([self.codes, codes[new]])
            self._perm = np.argsort(self.codes, kind="stable")
            self._sorted = self.codes[self._perm]
        return rows, n_new


def extended_members(point_blocks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which extended blocks each point belongs to.

    A point in block b lies in the extended block (b and its 26 neighbours) of every
    block b − o for the 27 offsets o.

    Parameters
    ----------
    point_blocks : (N, 3) int64
        Block key of each training point.

    Returns
    -------
    target_codes : (27 N,) int64
        Code of the block being predicted.
    point_index : (27 N,) int64
        Index of the training point.
    """
    n = len(point_blocks)
    targets = point_blocks[None, :, :] - NEIGHBOURS[:, None, :]  # (27, N, 3)
    codes = encode(targets.reshape(-1, 3))
    return codes, np.tile(np.arange(n, dtype=np.int64), 27)


@dataclasses.dataclass(frozen=True)
class Chunks:
    """Local GPs of one scan: each chunk is one GP predicting one block.

    Attributes
    ----------
    block_codes : (K,) int64
        Distinct blocks to predict, sorted.
    chunk_block : (C,) int64
        Index into ``block_codes`` of each chunk's block.
    members : (C, n_max) int64
        Training-point indices of each chunk, padded with −1.
    sizes : (C,) int64
        Number of points in each chunk.
    """

    block_codes: np.ndarray
    chunk_block: np.ndarray
    members: np.ndarray
    sizes: np.ndarray

    @property
    def n_chunks(self) -> int:
        return len(self.chunk_block)

    @property
    def n_blocks(self) -> int:
        return len(self.block_codes)


#: Chunking rules of :func:`make_chunks`.
CHUNKINGS = ("random", "compact")


def morton(ijk: np.ndarray) -> np.ndarray:
    """Morton (Z-order) code (N,) int64 of integer cell indices ``ijk (N, 3)``.

    Interleaves the low 21 bits of each axis (offset to be non-negative), so that
    nearby cells get nearby codes: sorting by it walks space along a Z curve.
    """
    code = np.zeros(len(ijk), dtype=np.uint64)
    v = (np.asarray(ijk, dtype=np.int64) + _OFFSET) & _MASK
    for axis in range(3):
        x = v[:, axis].astype(np.uint64)
        # Spread 21 bits to every third bit (the usual "part1by2" bit trick).
        x = (x | (x << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
        x = (x | (x << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
        x = (x | (x << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
        x = (x | (x << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
        x = (x | (x << np.uint64(2))) & np.uint64(0x1249249249249249)
        code |= x << np.uint64(axis)
    return code.astype(np.int64)


def make_chunks(
    group_codes: np.ndarray,
    point_index: np.ndarray,
    cap: int | None,
    rng: np.random.Generator,
    *,
    point_cells: np.ndarray | None = None,
) -> Chunks:
    """Split each group of points into balanced chunks of at most ``cap``.

    A group of G points becomes ceil(G / cap) chunks whose sizes differ by at most one
    (Kim & Kim's code caps a local GP at 100 points; balanced chunks waste no GP on a
    small remainder). The split is random (the paper's, when ``point_cells`` is None)
    or spatially compact: consecutive runs of the group's points in Morton order of
    their cells, so that each chunk covers a small region and the chunks of a block
    are nearly independent given the field, as the BCM assumes.

    Parameters
    ----------
    group_codes : (P,) int64
        Block code of each (block, point) membership.
    point_index : (P,) int64
        Training-point index of each membership.
    cap : int or None
        Largest chunk; None keeps each group whole.
    rng : numpy.random.Generator
        Source of the random split (seeded by the caller); unused by compact chunks.
    point_cells : (N, 3) int64, optional
        Cell index of every training point: split each group into compact chunks.
    """
    if cap is not None:
        cap = check_int(cap, "max_points_per_gp")
    # Sort by block; inside each block at random, or along the Morton curve.
    inner = (
        rng.random(len(group_codes)) if point_cells is None else morton(point_cells)[point_index]
    )
    order = np.lexsort((inner, group_codes))
    codes = group_codes[order]
    points = point_index[order]
    block_codes, start, counts = np.unique(codes, return_index=True, return_counts=True)
    rank = np.arange(len(codes)) - np.repeat(start, counts)
    n_chunks = np.ones_like(counts) if cap is None else -(-counts // cap)
    first_chunk = np.cumsum(n_chunks) - n_chunks
    n_rep, c_rep = np.repeat(n_chunks, counts), np.repeat(counts, counts)
    # Random: deal the shuffled points round-robin; compact: cut the curve into runs.
    within = rank % n_rep if point_cells is None else rank * n_rep // c_rep
    chunk_id = np.repeat(first_chunk, counts) + within
    # Regroup by chunk; a stable sort keeps the random order inside each chunk.
    by_chunk = np.argsort(chunk_id, kind="stable")
    chunk_id = chunk_id[by_chunk]
    points = points[by_chunk]
    sizes = np.bincount(chunk_id, minlength=int(n_chunks.sum()))
    chunk_start = np.cumsum(sizes) - sizes
    slot = np.arange(len(chunk_id)) - chunk_start[chunk_id]
    members = np.full((len(sizes), int(sizes.max(initial=0))), -1, dtype=np.int64)
    members[chunk_id, slot] = points
    chunk_block = np.repeat(np.arange(len(block_codes)), n_chunks)
    return Chunks(block_codes, chunk_block, members, sizes)
