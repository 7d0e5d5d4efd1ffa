"""Cells near the zero level set of a GPIS, found coarse to fine (what :meth:`GPIS.mesh` reads).

Evaluating the posterior mean on every cell of the object's box costs O(m) kernel values
per cell and was most of a mesh's time (3,000 points, 1,000 inducing inputs: 11 of 15 s on
a 2-core machine). Marching cubes only reads the cells next to a crossing of the level,
a thin shell, so:

1. evaluate the mean on a lattice ``stride`` times coarser (every ``stride``-th cell);
2. keep the coarse nodes that have a 26-neighbour across the level, or whose value is
   within ``slope`` × half the block's diagonal of it (a crossing inside a block whose
   corners do not change sign is a fold thinner than the block, and leaves a small
   ``|f|`` at the nearest corner);
3. repeat on the kept blocks, halved, down to single cells;
4. the variance is then computed at the mesh's vertices only (:meth:`GPIS.mesh`).

A level-set feature thinner than a block whose corner values all stay beyond that margin
could be missed (a bump or a wall thinner than the block with a steep field).
The test suite compares this against the full grid (same mesh).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..types import Mesh
from .grid import lattice_bounds

__all__ = [
    "SurfaceCells",
    "keep_faces",
    "relative_threshold",
    "supported_components",
    "surface_cells",
]


class SurfaceCells:
    """The evaluated cells of :func:`surface_cells`.

    Attributes
    ----------
    ijk : (C, 3) int64
        Lattice indices of the evaluated cells; centres at ``(ijk + 0.5) * resolution``.
    mean : (C,) float64
        Posterior mean, input units.
    crossing : (C,) bool
        The corners of the cubes the level crosses (what marching cubes reads).
    resolution : float
    n_box : int
        Cells of the full box (what a dense grid would have evaluated).
    """

    def __init__(self, ijk, mean, crossing, resolution, n_box):
        self.ijk, self.mean, self.crossing = ijk, mean, crossing
        self.resolution, self.n_box = resolution, n_box


def surface_cells(
    points: np.ndarray,
    resolution: float,
    padding: float,
    mean_fn: Callable[[np.ndarray], np.ndarray],
    *,
    level: float = 0.0,
    stride: int = 8,
    slope: float = 0.6,
) -> SurfaceCells:
    """The cells marching cubes needs, found by subdividing the blocks that may hold the level.

    Parameters
    ----------
    points : (N, 3) array
        The object's points, input units (the box is theirs plus ``padding``).
    resolution : float
        Fine cell edge, input units.
    padding : float
        Margin, fraction of the box's longest side.
    mean_fn : callable
        ``(Q, 3) xyz -> (Q,)`` posterior mean, input units.
    level : float
    stride : int
        Edge of the coarsest blocks, in cells (a power of two).
    slope : float
        Largest |gradient| of the mean assumed near the level: a block is subdivided when
        its corners change sign, or one of them is within ``slope`` × half its diagonal of
        the level. 0.6 (not the signed distance's 1): on the six tuning objects of
        ``benchmarks/bench_gpis_real.py`` the meshes were identical (vertices and faces)
        to those of 1.2, with 20-35% fewer mean evaluations; 0.4 was identical too, and
        0 (sign changes only) lost vertices on the butter box.
    """
    a, _, shape = lattice_bounds(points, resolution, padding)
    nb = -(-(np.array(shape) - 1) // stride)  # blocks per axis, covering the box
    dense = np.full(tuple(int(v) for v in nb * stride + 1), np.nan)
    corners = np.stack(np.meshgrid(*[np.arange(2)] * 3, indexing="ij"), -1).reshape(-1, 3)
    blocks = stride * np.stack(np.meshgrid(*[np.arange(n) for n in nb], indexing="ij"), -1).reshape(
        -1, 3
    )
    s = stride
    while True:
        node = (blocks[:, None, :] + s * corners[None]).reshape(-1, 3)
        todo = np.zeros(dense.shape, dtype=bool)
        todo[node[:, 0], node[:, 1], node[:, 2]] = True
        new = np.argwhere(todo & np.isnan(dense))
        if len(new):
            dense[new[:, 0], new[:, 1], new[:, 2]] = mean_fn((a + new + 0.5) * resolution)
        vals = dense[node[:, 0], node[:, 1], node[:, 2]].reshape(-1, 8) - level
        cross = (vals.max(axis=1) > 0) & (vals.min(axis=1) <= 0)
        if s == 1:
            blocks = blocks[cross]
            break
        close = np.abs(vals).min(axis=1) <= slope * 0.5 * np.sqrt(3.0) * s * resolution
        blocks = blocks[cross | close]
        s //= 2
        blocks = (blocks[:, None, :] + s * corners[None]).reshape(-1, 3)
    # The evaluated cells, and the variance at the corners of the crossing cubes.
    done = np.argwhere(np.isfinite(dense))
    mean = dense[done[:, 0], done[:, 1], done[:, 2]]
    need = np.zeros(dense.shape, dtype=bool)
    node = (blocks[:, None, :] + corners[None]).reshape(-1, 3)
    need[node[:, 0], node[:, 1], node[:, 2]] = True
    crossing = need[done[:, 0], done[:, 1], done[:, 2]]
    return SurfaceCells(a + done, mean, crossing, resolution, int(np.prod(shape)))


def relative_threshold(var: np.ndarray, base: float, cap: float, *, ratio: float = 3.0) -> float:
    """``min(cap, max(base, (ratio × median std)²))`` for vertex variances ``var`` (V,).

    The default mesh threshold of a GPIS: ``base`` (an absolute std in cells) removes
    the uncertain sheets far from the data when the surface itself is well known, and
    the relative part keeps a coarse model's surface (on a noisy unit sphere with 300
    inducing inputs the vertices' median std is 1.2 default cells, and the absolute
    bound alone cut 23% of them).
    """
    if len(var) == 0:
        return base
    return float(min(cap, max(base, ratio * ratio * float(np.median(var)))))


def keep_faces(vertices: np.ndarray, faces: np.ndarray, var: np.ndarray, threshold) -> Mesh:
    """The mesh without the faces that have a vertex whose variance exceeds ``threshold``.

    ``threshold`` None keeps every face. Vertices no kept face uses are dropped.
    """
    if threshold is None or len(faces) == 0:
        return Mesh(vertices, faces, var)
    ok = np.all(var[faces] <= threshold, axis=1)
    faces = faces[ok]
    used = np.zeros(len(vertices), dtype=bool)
    used[faces.reshape(-1)] = True
    index = np.cumsum(used) - 1
    return Mesh(vertices[used], index[faces].astype(faces.dtype), var[used])


def supported_components(
    mesh: Mesh, points: np.ndarray, radius: float, *, min_fraction: float = 0.05
) -> Mesh:
    """The connected components of ``mesh`` that the data support.

    A component is kept when at least ``min_fraction`` of its vertices lie within
    ``radius`` of a data point. Far from the data (deep inside a thick object, or in the
    air beside it) the posterior mean returns to the prior mean 0, which is the level: it
    may cross it there and give closed "ghost" sheets that no point is near (measured on
    the scanned soup can, 3,000 points with 1 mm noise: 15% of the vertices, up to 13% of
    the diagonal away). A surface closed over an unseen side stays, since it is one
    component with the seen part.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    V, F = mesh.vertices, mesh.faces
    if len(F) == 0:
        return mesh
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(V), len(V)))
    n_comp, comp = connected_components(graph, directed=False)
    if n_comp == 1:
        return mesh
    near = cKDTree(points).query(V, distance_upper_bound=radius)[0] <= radius
    frac = np.bincount(comp, weights=near, minlength=n_comp) / np.bincount(comp, minlength=n_comp)
    keep_v = frac[comp] >= min_fraction
    faces = F[keep_v[F[:, 0]]]
    used = np.zeros(len(V), dtype=bool)
    used[faces.reshape(-1)] = True
    index = np.cumsum(used) - 1
    return Mesh(V[used], index[faces].astype(F.dtype), mesh.vertex_variance[used])
