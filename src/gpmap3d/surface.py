"""Surface extraction: marching cubes on the fused mean over all predicted blocks.

Cells of all blocks are written into dense tiles (with a one-cell overlap, so cubes
that straddle block and tile borders are included: no cracks), marching cubes runs
on each tile, and vertices shared by neighbouring tiles are merged. A cube is used
only when all eight of its corner cells are valid (predicted, and below the variance
threshold if one is given); faces of other cubes are dropped, so the mesh ends at
the border of the known region instead of inventing a surface there.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.ndimage
from skimage.measure import marching_cubes

from .blocks import BlockGrid

__all__ = ["Mesh", "marching_cubes_blocks"]


class Mesh(NamedTuple):
    """A triangle mesh with a variance per vertex.

    Attributes
    ----------
    vertices : (V, 3) float64 ndarray
        World coordinates, metres.
    faces : (F, 3) int64 ndarray
        Vertex indices, counter-clockwise seen from outside (normals point outwards,
        towards free space).
    vertex_variance : (V,) float64 ndarray
        Posterior variance of the signed distance at each vertex, m².
    """

    vertices: np.ndarray
    faces: np.ndarray
    vertex_variance: np.ndarray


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
    if len(keys) == 0:
        return _empty_mesh()
    m = grid.m
    tiles = np.floor_divide(keys, tile_blocks)
    valid = (
        np.ones(mean.shape, dtype=bool) if variance_threshold is None else var <= variance_threshold
    )
    local = np.stack(np.unravel_index(np.arange(m**3), (m, m, m)), axis=1)  # (m³, 3)
    prior_var = float(var.max())
    verts_all, faces_all, var_all = [], [], []
    n_verts = 0
    for t in np.unique(tiles, axis=0):
        lo_block = t * tile_blocks
        # The tile owns cubes whose lower corner is in its blocks, so it needs one more
        # layer of cells from the blocks above it.
        sel = np.all((keys >= lo_block) & (keys <= lo_block + tile_blocks), axis=1)
        lo = lo_block * m
        shape = (tile_blocks * m + 1,) * 3
        cells = keys[sel][:, None, :] * m + local[None] - lo  # (k, m³, 3)
        inside = np.all(cells < shape[0], axis=2)
        ijk = cells[inside]
        vol = np.ones(shape, dtype=np.float32)
        vvar = np.full(shape, prior_var, dtype=np.float64)
        ok = np.zeros(shape, dtype=bool)
        vol[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = mean[sel][inside]
        vvar[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = var[sel][inside]
        ok[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = valid[sel][inside]
        cube_ok = _valid_crossing_cubes(vol, ok, level)
        if not cube_ok.any():
            continue
        # 'ascent': with inside positive, this orients faces outwards.
        v, f, _, _ = marching_cubes(vol, level, gradient_direction="ascent")
        centroid_cube = np.floor(v[f].mean(axis=1)).astype(np.int64)
        centroid_cube = np.clip(centroid_cube, 0, shape[0] - 2)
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
    # Merge the copies of vertices on tile borders (bitwise equal up to round-off).
    q = np.round(v * 2**20).astype(np.int64)
    _, first, inverse = np.unique(q, axis=0, return_index=True, return_inverse=True)
    v, vv, f = v[first], vv[first], inverse.reshape(-1)[f]
    vertices = (v + 0.5) * grid.resolution  # cell centres sit at (ijk + 0.5) * resolution
    return Mesh(vertices, f.astype(np.int64), np.maximum(vv, 0.0))


def _valid_crossing_cubes(vol: np.ndarray, ok: np.ndarray, level: float) -> np.ndarray:
    """(n-1)³ bool: cubes whose 8 corners are all valid and lie on both sides of ``level``."""
    n = vol.shape[0] - 1
    corners = [(dx, dy, dz) for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)]
    valid = np.ones((n, n, n), dtype=bool)
    lo = np.full((n, n, n), np.inf, dtype=vol.dtype)
    hi = np.full((n, n, n), -np.inf, dtype=vol.dtype)
    for dx, dy, dz in corners:
        valid &= ok[dx : dx + n, dy : dy + n, dz : dz + n]
        c = vol[dx : dx + n, dy : dy + n, dz : dz + n]
        np.minimum(lo, c, out=lo)
        np.maximum(hi, c, out=hi)
    return valid & (lo <= level) & (hi >= level) & (lo < hi)
