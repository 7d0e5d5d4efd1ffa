"""Training data of hyperparameter training: scans validated, grouped by block and chunked
as the map chunks them, padded into one batch of local GPs (used by
:mod:`gpmap3d.training`); and the cells held-out rays label, with the chunks that predict
them (used by :mod:`gpmap3d.gradientselect`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence

import numpy as np

from . import blocks as _blocks
from .blocks import BlockGrid
from .exceptions import InputError
from .occupancy import ray_samples
from .scans import Scan, training_data

__all__ = ["SampleProblem", "labelled_rays", "prepare_scans", "sample_problem", "training_gps"]

#: Share of each scan's rays held out to label cells (at most ``rays_per_scan``).
HELDOUT_RAYS = 0.05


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


def training_gps(
    scans: Sequence[Scan],
    grid: BlockGrid,
    gap: float,
    cap: int | None,
    max_blocks: int,
    neighbourhood: str,
    chunking: str,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Padded inputs (G, n, 3) relative to their block, targets (G, n), mask and the
    (scan, block) term (G,) of each GP, numbered 0 .. n_terms − 1 in a random order."""
    xs, ys, blocks_of_gp = [], [], []
    n_terms = 0
    for scan in scans:
        X, y = training_data(scan, gap)
        cells = grid.cells_of(X)
        pb = grid.blocks_of_cells(cells)
        if neighbourhood == "block":
            codes, members = _blocks.encode(pb), np.arange(len(X))
        else:
            codes, members = _blocks.extended_members(pb)
        # Chunked as the map chunks (random or spatially compact split).
        point_cells = cells if chunking == "compact" else None
        chunks = _blocks.make_chunks(codes, members, cap, rng, point_cells=point_cells)
        for x, v, b in _chunk_data(chunks, grid, X, y):
            xs.append(x)
            ys.append(v)
            blocks_of_gp.append(n_terms + b)
        n_terms += chunks.n_blocks
    # A random subset of (scan, block) terms, with all their chunks.
    chosen = rng.permutation(n_terms)[:max_blocks]
    rank = np.full(n_terms, -1)
    rank[chosen] = np.arange(len(chosen))
    terms = rank[np.asarray(blocks_of_gp)]
    keep = terms >= 0
    xs = [x for x, k in zip(xs, keep, strict=True) if k]
    ys = [v for v, k in zip(ys, keep, strict=True) if k]
    return (*_pad(xs, ys), terms[keep])


def _chunk_data(chunks: _blocks.Chunks, grid: BlockGrid, X: np.ndarray, y: np.ndarray):
    """For each chunk: its inputs relative to its block's corner (n, 3), its targets (n,)
    and the index of its block in ``chunks.block_codes``."""
    origins = grid.block_origins(_blocks.decode(chunks.block_codes))
    for c in range(chunks.n_chunks):
        idx = chunks.members[c, : chunks.sizes[c]]
        b = chunks.chunk_block[c]
        yield X[idx] - origins[b], y[idx], b


def _pad(xs: list, ys: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = max(len(v) for v in ys)
    Xp = np.zeros((len(xs), n, 3))
    yp = np.zeros((len(xs), n))
    valid = np.zeros((len(xs), n), dtype=bool)
    for i, (x, v) in enumerate(zip(xs, ys, strict=True)):
        Xp[i, : len(v)], yp[i, : len(v)], valid[i, : len(v)] = x, v, True
    return Xp, yp, valid


@dataclasses.dataclass(frozen=True)
class SampleProblem:
    """The local GPs that predict the labelled cells, padded into one batch.

    Attributes
    ----------
    X : (C, n, 3) float64 ndarray
        Training inputs of each chunk, relative to its block's corner, metres.
    y : (C, n) float64 ndarray
        Targets, metres (0 at hits, −gap at virtual points, 0 on padding).
    valid : (C, n) bool ndarray
    Xq : (C, q, 3) float64 ndarray
        The labelled cells of the chunk's block, relative to its corner, metres.
    sample : (C, q) int64 ndarray
        Index of each query in the labelled cells, −1 on padding.
    group : (C,) int64 ndarray
        (scan, block) group of each chunk (the gPoE normalises its weights per group).
    xyz : (M, 3) float64 ndarray
        Labelled cell centres, metres.
    occupied : (M,) bool ndarray
    """

    X: np.ndarray
    y: np.ndarray
    valid: np.ndarray
    Xq: np.ndarray
    sample: np.ndarray
    group: np.ndarray
    xyz: np.ndarray
    occupied: np.ndarray

    @property
    def n_gps(self) -> int:
        return len(self.X)


def labelled_rays(
    scans: Sequence[Scan],
    resolution: float,
    rays_per_scan: int,
    rng: np.random.Generator,
    *,
    depth: float,
) -> tuple[list[Scan], np.ndarray, np.ndarray]:
    """Hold out rays of each scan and label cells on them (:func:`~gpmap3d.occupancy.ray_samples`).

    Parameters
    ----------
    scans : sequence of Scan
    resolution : float
        Cell edge, metres.
    rays_per_scan : int
        Most rays held out per scan (:data:`HELDOUT_RAYS` of a scan's rays, at least one).
    rng : numpy.random.Generator
    depth : float
        Deepest free cell in front of a hit, cells.

    Returns
    -------
    kept : list of Scan
        Each scan without its held-out rays.
    xyz : (M, 3) float64 ndarray
        Labelled cell centres, metres (a free and an occupied one per held-out ray).
    occupied : (M,) bool ndarray
    """
    kept, xyz, occupied = [], [], []
    for scan in scans:
        n = len(scan)
        k = min(rays_per_scan, max(1, round(HELDOUT_RAYS * n)), n - 1)
        held = np.zeros(n, dtype=bool)
        if k > 0:
            held[rng.choice(n, size=k, replace=False)] = True
            x, lab = ray_samples(
                scan.points[held], scan.origins[held], resolution, k, rng, depth=depth, far=False
            )
            xyz.append(x)
            occupied.append(lab)
        kept.append(Scan(scan.points[~held], scan.origins[~held]))
    if not xyz:
        return kept, np.zeros((0, 3)), np.zeros(0, dtype=bool)
    return kept, np.concatenate(xyz), np.concatenate(occupied)


def sample_problem(
    scans: Sequence[Scan],
    xyz: np.ndarray,
    occupied: np.ndarray,
    *,
    grid: BlockGrid,
    gap: float,
    cap: int | None,
    chunking: str,
    max_blocks: int,
    max_gps: int | None = None,
    rng: np.random.Generator,
) -> SampleProblem:
    """The chunks of every scan that predict the blocks of a seeded subset of labelled cells.

    Blocks are taken in the order of a random permutation of the cells (so a block's
    chance follows its number of labelled cells) until ``max_blocks``, or until their
    local GPs would exceed ``max_gps`` (at least one block); cells in blocks no scan's
    extended block reaches keep the prior in the map (p = 0.5 whatever G) and are
    dropped. Each scan's points are grouped by extended block and chunked as the map
    does (:func:`~gpmap3d.blocks.make_chunks`).

    Parameters
    ----------
    scans : sequence of Scan
        The field's scans (held-out rays removed).
    xyz : (M, 3) array
        Labelled cell centres, metres.
    occupied : (M,) bool array
    grid, gap, cap, chunking
        As the map's ``grid``, ``gap``, ``max_points_per_gp`` and ``chunking``.
    max_blocks : int
        Most blocks predicted.
    max_gps : int, optional
        Most local GPs (chunks over all scans), the cost of a candidate.
    rng : numpy.random.Generator

    Returns
    -------
    SampleProblem
    """
    codes = _blocks.encode(grid.blocks_of_cells(grid.cells_of(xyz)))
    order = rng.permutation(len(xyz))
    _, first = np.unique(codes[order], return_index=True)
    candidates = codes[order[np.sort(first)[:max_blocks]]]
    data = []
    n_gps = np.zeros(len(candidates), dtype=np.int64)  # local GPs of each candidate block
    for scan in scans:
        X, y = training_data(scan, gap)
        cells = grid.cells_of(X)
        targets, members = _blocks.extended_members(grid.blocks_of_cells(cells))
        data.append((X, y, cells, targets, members))
        found, counts = np.unique(targets, return_counts=True)
        at = np.minimum(np.searchsorted(found, candidates), len(found) - 1)
        hit = found[at] == candidates
        n_gps[hit] += 1 if cap is None else -(-counts[at[hit]] // cap)
    if max_gps is not None:
        # Whole blocks in order while the budget lasts (the first one always).
        within = np.cumsum(n_gps) <= max_gps
        within[0] = True
        candidates = candidates[np.logical_and.accumulate(within)]
    chosen = candidates
    chunk_x, chunk_y, chunk_block, chunk_group = [], [], [], []
    n_groups = 0
    for X, y, cells, targets, members in data:
        keep = np.isin(targets, chosen)
        if not keep.any():
            continue
        chunks = _blocks.make_chunks(
            targets[keep],
            members[keep],
            cap,
            rng,
            point_cells=cells if chunking == "compact" else None,
        )
        for x, v, b in _chunk_data(chunks, grid, X, y):
            chunk_x.append(x)
            chunk_y.append(v)
            chunk_block.append(chunks.block_codes[b])
            chunk_group.append(n_groups + b)
        n_groups += chunks.n_blocks
    reached = np.isin(codes, np.asarray(chunk_block, dtype=np.int64))
    in_chosen = np.isin(codes, chosen) & reached
    if not chunk_x or not in_chosen.any():
        raise InputError("no labelled cell lies in a block the scans predict")
    sample_idx = np.flatnonzero(in_chosen)
    xyz, occupied, codes = xyz[sample_idx], occupied[sample_idx], codes[sample_idx]
    # Queries of each block: its labelled cells.
    blocks_u, inverse = np.unique(codes, return_inverse=True)
    per_block = [np.flatnonzero(inverse == i) for i in range(len(blocks_u))]
    q = max(len(p) for p in per_block)
    n = max(len(v) for v in chunk_y)
    C = len(chunk_x)
    Xp, yp = np.zeros((C, n, 3)), np.zeros((C, n))
    valid = np.zeros((C, n), dtype=bool)
    Xq, sample = np.zeros((C, q, 3)), np.full((C, q), -1, dtype=np.int64)
    corner = grid.block_origins(_blocks.decode(blocks_u))
    for c in range(C):
        k = len(chunk_y[c])
        Xp[c, :k], yp[c, :k], valid[c, :k] = chunk_x[c], chunk_y[c], True
        b = int(np.searchsorted(blocks_u, chunk_block[c]))
        members = per_block[b]
        Xq[c, : len(members)] = xyz[members] - corner[b]
        sample[c, : len(members)] = members
    return SampleProblem(Xp, yp, valid, Xq, sample, np.asarray(chunk_group), xyz, occupied)
