"""Free-space evidence along the rays: how often rays crossed, or ended in, each place.

The field of Kim & Kim (2014) holds only hits (0) and one virtual point per hit (−gap),
so far from every wall it relaxes to its prior mean 0, the surface level, and free
space there reads "surface" (issue 12: on the la3dm world 99% of the held-out free
points lie in observed cells, yet their mean is a median −0.1 m where the truth is
metres). The whole ray says more: the space it crossed is free. OctoMap counts it per
cell; la3dm's Bayesian kernel maps pool it over a neighbourhood. :class:`RayEvidence`
keeps both counts on a lattice of cells of edge ``edge`` (two map cells by default):

- ``miss``: ray length crossed in the cell, in units of ``edge`` (about the number of
  rays that crossed it), up to ``margin`` metres before each hit, so that a ray never
  empties the cell it ends in;
- ``hit``: hits in the cell.

:meth:`RayEvidence.read` interpolates them trilinearly between lattice centres (a tent
kernel two lattice cells wide, the pooling). The occupancy combines them with the
field's PLSC (:func:`gpmap3d.occupancy.plsc`), with weights the map fits to the scans'
own labels. Counts are sparse: sorted int64 cell codes (:func:`gpmap3d.blocks.encode`)
and (N, 2) float64 counts.
"""

from __future__ import annotations

import numpy as np

from . import blocks as _blocks
from . import ckernel, memory
from .config import settings
from .exceptions import InputError

__all__ = ["EvidenceTable", "RayEvidence"]

#: Largest dense box (lattice cells, 16 bytes each) a scan's counts are accumulated in
#: before the sparse fallback (np.bincount over a box is several times faster than
#: np.unique).
_DENSE_MAX = 8_000_000
#: Samples processed at once (bounds the temporaries, about 64 bytes a sample).
_CHUNK = 4_000_000

# The 8 corners of a lattice cell, for trilinear reads.
_CORNERS = np.array([(i, j, k) for i in (0, 1) for j in (0, 1) for k in (0, 1)])


class EvidenceTable:
    """Sparse counts: sorted unique ``codes (N,)`` int64 and ``counts (N, 2)`` float64
    (columns: miss, hit)."""

    def __init__(self, codes: np.ndarray | None = None, counts: np.ndarray | None = None):
        self.codes = np.zeros(0, np.int64) if codes is None else np.asarray(codes, np.int64)
        self.counts = np.zeros((0, 2)) if counts is None else np.asarray(counts, np.float64)

    def __len__(self) -> int:
        return len(self.codes)

    def lookup(self, codes: np.ndarray) -> np.ndarray:
        """Counts (M, 2) at ``codes (M,)``; zero where the table has none."""
        if not len(self.codes):
            return np.zeros((len(codes), 2))
        i = np.minimum(np.searchsorted(self.codes, codes), len(self.codes) - 1)
        found = self.codes[i] == codes
        return np.where(found[:, None], self.counts[i], 0.0)

    def added(self, other: EvidenceTable, keep: float = 1.0) -> EvidenceTable:
        """A new table: this one's counts, × ``keep`` where ``other`` has counts, plus
        ``other``'s (exponential forgetting of the places ``other`` saw)."""
        if not len(self.codes):
            return EvidenceTable(other.codes.copy(), other.counts.copy())
        # Both are sorted and unique: a merge, not a sort of the union.
        at = np.searchsorted(self.codes, other.codes)
        found = at < len(self.codes)
        found[found] = self.codes[at[found]] == other.codes[found]
        counts = self.counts.copy()
        if keep != 1.0:
            counts[at[found]] *= keep
        counts[at[found]] += other.counts[found]
        new = ~found
        codes = np.insert(self.codes, at[new], other.codes[new])
        counts = np.insert(counts, at[new], other.counts[new], axis=0)
        return EvidenceTable(codes, counts)

    def inside(self, lo: np.ndarray, hi: np.ndarray) -> EvidenceTable:
        """The entries whose lattice index lies in ``[lo, hi]`` (int (3,), inclusive)."""
        idx = _blocks.decode(self.codes)
        keep = np.all((idx >= lo) & (idx <= hi), axis=1)
        return EvidenceTable(self.codes[keep], self.counts[keep])


class RayEvidence:
    """Free-space (and hit) evidence of a map's scans (see the module notes).

    Parameters
    ----------
    edge : float
        Lattice cell edge, metres.
    margin : float
        Rays stop counting this far before their hit, metres.
    seed : int
        Seed of the per-ray jitter of the samples.
    """

    def __init__(self, edge: float, margin: float, *, seed: int = 0):
        self.edge = float(edge)
        self.margin = float(margin)
        self.rng = np.random.default_rng([int(seed), 13])
        self.table = EvidenceTable()

    def __len__(self) -> int:
        return len(self.table)

    # ------------------------------------------------------------------ counting
    def scan_table(self, points: np.ndarray, origins: np.ndarray, plan=None) -> EvidenceTable:
        """Counts of one scan: ``points (N, 3)`` hits and ``origins (N, 3)``, metres
        (``plan``: what :meth:`check` returned for them, so as not to plan them again).

        Each ray is sampled every ``edge`` from its origin to ``margin`` before its hit,
        from a random offset (so a sample count estimates the length crossed, without
        bias); each sample adds 1 to the miss count of its lattice cell, each hit 1 to
        the hit count of its own.

        Raises
        ------
        InputError
            A point beyond the lattice's range, or counts that would exceed the memory
            limit (:func:`gpmap3d.memory.check`; rays kilometres long, say).
        """
        plan = self.check(points, origins) if plan is None else plan
        points, origins, unit, n, lo, shape, box, dense = plan
        hits = self._flat(list((np.floor(points).astype(np.int64) - lo).T), lo, shape, dense)
        # Box-relative coordinates are small and positive: float32 places a sample in its
        # cell up to ~1e-5 of a cell (truncation is floor here), at half the cost.
        start = np.ascontiguousarray(origins - lo, dtype=np.float32)
        step = np.ascontiguousarray(unit, dtype=np.float32)
        phase = self.rng.random(len(n), dtype=np.float32)
        ends = np.cumsum(n)
        parts = []
        first = 0
        if dense and settings.compiled_kernel and ckernel.ray_counts_available():
            # The same samples in C, without materialising them (the bunny: 19 ms a scan
            # against 90 ms of numpy's).
            miss = ckernel.ray_counts(start, step, phase, n, shape)
            first = len(n)
        else:
            miss = np.zeros(int(box) if dense else 0, np.int64)
        while first < len(n):  # rays in groups of at most _CHUNK samples
            done = int(ends[first - 1]) if first else 0
            stop = max(int(np.searchsorted(ends, done + _CHUNK, side="right")), first + 1)
            r = slice(first, min(stop, len(n)))
            k = n[r]
            t = np.arange(int(k.sum()), dtype=np.float32)
            t -= np.repeat((np.cumsum(k) - k).astype(np.float32), k)
            t += np.repeat(phase[r], k)
            idx = [
                (np.repeat(start[r, a], k) + t * np.repeat(step[r, a], k)).astype(np.int64)
                for a in range(3)
            ]
            flat = self._flat(idx, lo, shape, dense)
            if dense:
                miss += np.bincount(flat, minlength=len(miss))
            else:
                parts.append(flat)
            first = r.stop
        if dense:
            hit = np.bincount(hits, minlength=len(miss))
            cells = np.flatnonzero((miss > 0) | (hit > 0))
            codes = _blocks.encode(np.stack(np.unravel_index(cells, shape), axis=1) + lo)
            order = np.argsort(codes)  # row-major box order is not code order
            counts = np.stack([miss[cells], hit[cells]], axis=1)[order].astype(np.float64)
            return EvidenceTable(codes[order], counts)
        miss = np.concatenate([*parts, np.zeros(0, np.int64)])
        codes, inverse = np.unique(np.concatenate([miss, hits]), return_inverse=True)
        value = np.zeros((len(codes), 2))
        np.add.at(value, (inverse, np.repeat([0, 1], [len(miss), len(hits)])), 1.0)
        return EvidenceTable(codes, value)

    def check(self, points: np.ndarray, origins: np.ndarray):
        """The plan :meth:`scan_table` takes, without counting: the scan in lattice units
        (hits, origins, unit rays, samples per ray) with its box (corner ``lo``,
        ``shape``, cells) and layout. Raises the InputError :meth:`scan_table` would
        (range or memory); an update calls it before it starts counting beside its local
        GPs (:func:`gpmap3d.threads.beside`), so that a refusal of the rays comes first,
        whatever the threads do."""
        points = np.asarray(points, np.float64) / self.edge  # lattice units from here on
        origins = np.asarray(origins, np.float64) / self.edge
        ray = points - origins
        length = np.linalg.norm(ray, axis=1)
        unit = ray / np.maximum(length, 1e-300)[:, None]
        n = np.maximum(np.floor(length - self.margin / self.edge), 0).astype(np.int64)
        # A segment lies in the box of its ends, so they bound every sample's index; one
        # cell of padding absorbs float32 rounding at the box's faces.
        lo, hi = self._index_range(np.floor(np.concatenate([points, origins])))
        lo, shape = lo - 1, hi - lo + 3
        box = float(np.prod(shape.astype(np.float64)))
        dense = box <= _DENSE_MAX
        samples = float(n.sum())
        # Dense: two count arrays over the box; sparse: a code and counts per sample at
        # worst. Plus one chunk's temporaries.
        need = (16 * box if dense else 40 * samples) + 64 * min(samples, _CHUNK)
        memory.check(
            need,
            f"the ray evidence of a scan of {len(n)} rays ({samples:.3g} samples of {self.edge} m)",
            "split the scan, drop its farthest hits, or use GPMap(..., ray_evidence=False)",
        )
        return points, origins, unit, n, lo, shape, box, dense

    def _index_range(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = idx.min(axis=0).astype(np.int64), idx.max(axis=0).astype(np.int64)
        if not _blocks.in_range(np.stack([lo - 1, hi + 1])).all():
            raise InputError(
                "a point lies outside the supported range of the ray evidence lattice "
                f"(±2^20 cells of {self.edge} m: {self.edge * 2**20:.4g} m from the origin "
                "along each axis)"
            )
        return lo, hi

    @staticmethod
    def _flat(idx: list, lo: np.ndarray, shape: np.ndarray, dense: bool) -> np.ndarray:
        """Indices (3 arrays) relative to the box corner ``lo`` → flat box index
        (``dense``) or lattice code."""
        i, j, k = idx
        if dense:
            return (i * shape[1] + j) * shape[2] + k
        return _blocks.encode(np.stack([i, j, k], axis=1) + lo)

    def add(self, table: EvidenceTable, keep: float = 1.0) -> None:
        """Fuse a scan's :meth:`scan_table`; earlier counts where it has counts are kept
        only ``keep`` times (the map's forgetting)."""
        self.table = self.table.added(table, keep)

    # ------------------------------------------------------------------ reading
    def read(self, xyz: np.ndarray, table: EvidenceTable | None = None) -> np.ndarray:
        """Trilinearly interpolated counts (M, 2) (miss, hit) at points ``xyz (M, 3)``,
        metres, from :attr:`table` or another ``table`` (a scan's own)."""
        table = self.table if table is None else table
        xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        out = np.zeros((len(xyz), 2))
        if not len(table) or not len(xyz):
            return out
        u = xyz / self.edge - 0.5
        base = np.floor(u)
        frac = u - base
        base = base.astype(np.int64)
        ok = _blocks.in_range(base) & _blocks.in_range(base + 1)
        for corner in _CORNERS:
            w = np.prod(np.where(corner == 1, frac, 1.0 - frac), axis=1)
            codes = _blocks.encode(np.where(ok[:, None], base + corner, 0))
            out += w[:, None] * table.lookup(codes)
        out[~ok] = 0.0
        return out

    # ------------------------------------------------------------------ state
    def merge(self, other: RayEvidence) -> None:
        """Add ``other``'s counts (same lattice) to this one's."""
        if other.edge != self.edge:
            raise InputError(f"ray evidence lattices differ: {self.edge} m vs {other.edge} m")
        self.table = self.table.added(other.table)

    def crop(self, lo, hi) -> None:
        """Drop the counts of lattice cells that do not overlap the box ``[lo, hi]`` (m)."""
        lo = np.floor(np.asarray(lo, np.float64) / self.edge).astype(np.int64)
        hi = np.floor(np.asarray(hi, np.float64) / self.edge).astype(np.int64)
        self.table = self.table.inside(lo, hi)

    def header(self) -> dict:
        """JSON-serialisable lattice, size and generator state (for map files)."""
        return {
            "edge": self.edge,
            "margin": self.margin,
            "n_cells": len(self.table),
            "rng_state": self.rng.bit_generator.state,
        }

    def restore(self, header: dict, codes: np.ndarray, counts: np.ndarray) -> None:
        """Set the state written as :meth:`header` and the arrays ``codes``, ``counts``.

        Raises
        ------
        ValueError
            Lattice not this one's, unsorted or repeated codes, or negative counts.
        """
        if float(header["edge"]) != self.edge or float(header["margin"]) != self.margin:
            raise ValueError("the ray evidence lattice does not match the map's parameters")
        codes = np.asarray(codes, np.int64)
        counts = np.asarray(counts, np.float64).reshape(-1, 2)
        if len(codes) != len(counts) or (len(codes) > 1 and np.any(np.diff(codes) <= 0)):
            raise ValueError("ray evidence codes must be sorted and unique, one per count row")
        if len(codes) and (codes.min() < 0 or counts.min() < 0):
            raise ValueError("ray evidence codes and counts must not be negative")
        self.rng.bit_generator.state = header["rng_state"]
        self.table = EvidenceTable(codes, counts)
