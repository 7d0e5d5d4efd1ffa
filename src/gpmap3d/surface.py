"""Surface extraction: marching cubes on the fused mean over all predicted blocks.

Cells of all blocks are written into dense tiles (with a one-cell overlap, so cubes
that straddle block and tile borders are included: no cracks), marching cubes runs
on each tile, and vertices shared by neighbouring tiles are merged. A cube is used
only when all eight of its corner cells are valid (predicted, and below the variance
threshold if one is given); faces of other cubes are dropped, so the mesh ends at
the border of the known region instead of inventing a surface there.
"""

from __future__ import annotations

import numpy as np
import scipy.ndimage
from skimage.measure import marching_cubes

from .blocks import BlockGrid
from .types import Mesh

__all__ = ["marching_cubes_blocks", "marching_cubes_cells"]


def _empty_mesh() -> Mesh:
    return Mesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), np.zeros(0))


def marching_cubes_blocks(
    grid: BlockGrid,
    keys: np.ndarray,
    mean: np.ndarray,
    var: np.ndarray,
    *,
    level: float = 0.0,
    variance_threshold: float | None = None,
    tile_blocks: int = 16,
) -> Mesh:
    """Extract the ``level`` iso-surface of a block-structured field.

    Parameters
    ----------
    grid : BlockGrid
    keys : (K, 3) int64
        Block keys.
    mean, var : (K, m³) float arrays
        Mean and variance of every cell of each block (C order inside the block).
    level : float
        Iso-value, metres of signed distance.
    variance_threshold : float, optional
        Cells with a larger variance are treated as unknown.
    tile_blocks : int
        Tile edge in blocks; bounds memory to about (tile_blocks · m)³ cells.

    Returns
    -------
    Mesh
    """
    m = grid.m
    local = np.stack(np.unravel_index(np.arange(m**3), (m, m, m)), axis=1)  # (m³, 3)
    ijk = (np.asarray(keys, dtype=np.int64)[:, None, :] * m + local[None]).reshape(-1, 3)
    var = np.asarray(var).reshape(-1)
    valid = None if variance_threshold is None else var <= variance_threshold
    return marching_cubes_cells(
        grid.resolution,
        ijk,
        np.asarray(mean).reshape(-1),
        valid=valid,
        var=var,
        level=level,
        tile=tile_blocks * m,
    )


def marching_cubes_cells(
    resolution: float,
    ijk: np.ndarray,
    values: np.ndarray,
    *,
    valid: np.ndarray | None = None,
    var: np.ndarray | None = None,
    level: float = 0.0,
    tile: int = 160,
) -> Mesh:
    """Iso-surface of values given on a sparse set of lattice cells.

    Parameters
    ----------
    resolution : float
        Cell edge, metres; cell ``ijk`` is centred at ``(ijk + 0.5) * resolution``.
    ijk : (C, 3) int
        Distinct cell indices.
    values : (C,) float
        Field at each cell; larger is inside (faces are oriented towards smaller values).
    valid : (C,) bool, optional
        Cells to use (default all); missing cells are never valid.
    var : (C,) float, optional
        Variance to interpolate to the vertices (zeros if None).
    level : float
    tile : int
        Tile edge in cells.

    Returns
    -------
    Mesh
    """
    ijk = np.asarray(ijk, dtype=np.int64)
    values = np.asarray(values)
    if len(ijk) == 0:
        return _empty_mesh()
    var = np.zeros(len(ijk)) if var is None else np.asarray(var, dtype=np.float64)
    valid = np.ones(len(ijk), dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    fill_var = float(var.max())
    tiles = np.floor_divide(ijk, tile)
    verts_all, faces_all, var_all = [], [], []
    n_verts = 0
    for t in np.unique(tiles, axis=0):
        # The tile owns cubes whose lower corner lies in it, so it needs one more layer
        # of cells from its upper neighbours: that overlap is what prevents cracks.
        sel = np.all((ijk >= t * tile) & (ijk <= t * tile + tile), axis=1)
        lo = np.maximum(t * tile, ijk[sel].min(axis=0))  # clip the tile to its cells
        c = ijk[sel] - lo
        shape = tuple(int(v) for v in c.max(axis=0) + 1)
        if min(shape) < 2:
            continue
        vol = np.ones(shape, dtype=np.float32)
        vvar = np.full(shape, fill_var, dtype=np.float64)
        ok = np.zeros(shape, dtype=bool)
        vol[c[:, 0], c[:, 1], c[:, 2]] = values[sel]
        vvar[c[:, 0], c[:, 1], c[:, 2]] = var[sel]
        ok[c[:, 0], c[:, 1], c[:, 2]] = valid[sel]
        cube_ok = _valid_crossing_cubes(vol, ok, level)
        if not cube_ok.any():
            continue
        # 'ascent': with inside positive, this orients faces outwards.
        v, f, _, _ = marching_cubes(vol, level, gradient_direction="ascent")
        centroid_cube = np.floor(v[f].mean(axis=1)).astype(np.int64)
        centroid_cube = np.clip(centroid_cube, 0, np.array(shape) - 2)
        f = f[cube_ok[centroid_cube[:, 0], centroid_cube[:, 1], centroid_cube[:, 2]]]
        if len(f) == 0:
            continue
        used, f = np.unique(f, return_inverse=True)
        v = v[used].astype(np.float64)
        vv = scipy.ndimage.map_coordinates(vvar, v.T, order=1, mode="nearest")
        verts_all.append(v + lo)
        faces_all.append(f.reshape(-1, 3) + n_verts)
        var_all.append(vv)
        n_verts += len(v)
    if not verts_all:
        return _empty_mesh()
    v = np.concatenate(verts_all)
    f = np.concatenate(faces_all)
    vv = np.concatenate(var_all)
    # Merge the copies of vertices on tile borders: both tiles interpolate the same edge
    # from the same two values, so the copies are equal; a fine quantum keeps distinct
    # vertices near a shared corner apart.
    first, inverse = _unique_rows(np.round(v * 2**20).astype(np.int64))
    v, vv, f = v[first], vv[first], inverse[f]
    vertices = (v + 0.5) * resolution  # cell centres sit at (ijk + 0.5) * resolution
    return Mesh(vertices, f.astype(np.int64), np.maximum(vv, 0.0))


def _unique_rows(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(q, axis=0, return_index=True, return_inverse=True)[1:]`` for int (N, 3).

    The same first indices and inverse (rows in the same lexicographic order), by a
    stable ``lexsort``: ``np.unique`` with ``axis`` sorts the rows as opaque bytes,
    2-3x slower on a mesh's vertices.
    """
    order = np.lexsort((q[:, 2], q[:, 1], q[:, 0]))
    qs = q[order]
    new = np.ones(len(q), dtype=bool)
    new[1:] = (qs[1:] != qs[:-1]).any(axis=1)
    inverse = np.empty(len(q), dtype=np.int64)
    inverse[order] = np.cumsum(new) - 1
    return order[new], inverse


def _valid_crossing_cubes(vol: np.ndarray, ok: np.ndarray, level: float) -> np.ndarray:
    """Cubes (shape − 1) whose 8 corners are all valid and lie on both sides of ``level``."""
    n = tuple(d - 1 for d in vol.shape)
    valid = np.ones(n, dtype=bool)
    lo = np.full(n, np.inf, dtype=vol.dtype)
    hi = np.full(n, -np.inf, dtype=vol.dtype)
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                cut = (slice(dx, dx + n[0]), slice(dy, dy + n[1]), slice(dz, dz + n[2]))
                valid &= ok[cut]
                np.minimum(lo, vol[cut], out=lo)
                np.maximum(hi, vol[cut], out=hi)
    return valid & (lo <= level) & (hi >= level) & (lo < hi)
