"""Training data of hyperparameter training: scans validated, grouped by block and chunked
as the map chunks them, padded into one batch of local GPs (used by
:mod:`gpmap3d.training`)."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from . import blocks as _blocks
from .blocks import BlockGrid
from .exceptions import InputError
from .scans import Scan, training_data

__all__ = ["prepare_scans", "training_gps"]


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
    rank = np.full(n_terms, -1)
    rank[chosen] = np.arange(len(chosen))
    terms = rank[np.asarray(blocks_of_gp)]
    keep = terms >= 0
    xs = [x for x, k in zip(xs, keep, strict=True) if k]
    ys = [v for v, k in zip(ys, keep, strict=True) if k]
    return (*_pad(xs, ys), terms[keep])


def _pad(xs: list, ys: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = max(len(v) for v in ys)
    Xp = np.zeros((len(xs), n, 3))
    yp = np.zeros((len(xs), n))
    valid = np.zeros((len(xs), n), dtype=bool)
    for i, (x, v) in enumerate(zip(xs, ys, strict=True)):
        Xp[i, : len(v)], yp[i, : len(v)], valid[i, : len(v)] = x, v, True
    return Xp, yp, valid
