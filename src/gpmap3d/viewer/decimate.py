"""Fit a mesh and a point set into the viewer's budgets.

A browser draws a few million triangles and points smoothly; larger maps are reduced
before they are embedded: the mesh by vertex clustering (:func:`decimate_mesh`), the
points by a seeded uniform subset (:func:`subsample`). Both say what they did, so the
page can show it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..types import Mesh

__all__ = ["Decimation", "decimate_mesh", "subsample"]

#: Bisection steps of the clustering cell size after bracketing (each halves the bracket).
_STEPS = 8

#: Stop once the decimated mesh has at least this fraction of the budget.
_CLOSE_ENOUGH = 0.95


class Decimation(NamedTuple):
    """A mesh within the budget, and how it was obtained.

    Attributes
    ----------
    mesh : Mesh
        The mesh to draw (the input itself when it fits the budget).
    n_faces_in : int
        Triangles of the input mesh.
    cell : float or None
        Edge of the clustering cells, metres; None when the mesh was not decimated.
    """

    mesh: Mesh
    n_faces_in: int
    cell: float | None

    @property
    def decimated(self) -> bool:
        """Whether the mesh was reduced."""
        return self.cell is not None


def _cluster(mesh: Mesh, cell: float) -> Mesh:
    """Merge the vertices in each cube of edge ``cell`` into their mean (variance: mean
    too) and keep each distinct triangle whose three corners fell in different cubes."""
    v = mesh.vertices
    ijk = np.floor((v - v.min(axis=0)) / cell).astype(np.int64)  # (V, 3)
    dims = ijk.max(axis=0) + 1
    code = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]  # (V,) one int per cube
    _, inverse = np.unique(code, return_inverse=True)
    inverse = inverse.reshape(-1)
    n = int(inverse.max()) + 1
    counts = np.bincount(inverse, minlength=n).astype(np.float64)
    verts = np.stack([np.bincount(inverse, v[:, k], n) for k in range(3)], axis=1) / counts[:, None]
    var = np.bincount(inverse, mesh.vertex_variance, n) / counts
    f = inverse[mesh.faces]  # (F, 3)
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    # The same triangle from several merged ones, whatever its orientation: keep the first.
    s = np.sort(f, axis=1)
    order = np.lexsort((s[:, 2], s[:, 1], s[:, 0]))
    s = s[order]
    first = np.ones(len(s), bool)
    first[1:] = np.any(s[1:] != s[:-1], axis=1)
    f = f[np.sort(order[first])]
    used = np.zeros(n, bool)
    used[f.reshape(-1)] = True
    renumber = np.cumsum(used) - 1
    return Mesh(verts[used], renumber[f].astype(np.int64), var[used])


def decimate_mesh(mesh: Mesh, max_triangles: int) -> Decimation:
    """Reduce ``mesh`` to at most ``max_triangles`` triangles by vertex clustering.

    The cell edge starts from the surface area (a clustered surface has about
    ``2 * area / cell**2`` triangles), grows until the mesh fits, then is bisected
    towards the finest clustering within the budget, so the shape is kept as well as
    the budget allows (each vertex moves by at most a cell diagonal). Should clustering
    fail to get under the budget (a degenerate mesh), the lowest-variance triangles are
    kept.

    Parameters
    ----------
    mesh : Mesh
        ``vertices (V, 3)`` metres, ``faces (F, 3)``, ``vertex_variance (V,)`` m².
    max_triangles : int
        The budget, at least 1.

    Returns
    -------
    Decimation
        The mesh (the input if ``F <= max_triangles``) and what was done.
    """
    n_in = len(mesh.faces)
    if n_in <= max_triangles:
        return Decimation(mesh, n_in, None)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    mesh = Mesh(v, np.asarray(mesh.faces, np.int64), np.asarray(mesh.vertex_variance, np.float64))
    t = v[mesh.faces]  # (F, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum()
    extent = float((v.max(axis=0) - v.min(axis=0)).max())
    # Finer than extent / 2**20 the cube codes could overflow int64; no budget needs it.
    floor = extent / 2.0**20
    cell = max(np.sqrt(2.0 * area / max_triangles), floor)
    best, over = None, None
    while best is None and cell <= 4.0 * extent + floor:
        out = _cluster(mesh, cell)
        if len(out.faces) <= max_triangles:
            best = (out, cell)
        else:
            over, cell = cell, 1.5 * cell
    if best is not None and over is None:  # the guess fitted at once: bracket below it
        over = best[1] / 1.5
    for _ in range(_STEPS if best is not None else 0):
        if len(best[0].faces) >= _CLOSE_ENOUGH * max_triangles or best[1] - over <= floor:
            break
        mid = 0.5 * (over + best[1])
        out = _cluster(mesh, mid)
        if len(out.faces) <= max_triangles:
            best = (out, mid)
        else:
            over = mid
    if best is None or not len(best[0].faces):
        # No clustering within the budget kept a triangle: keep the most certain ones.
        key = mesh.vertex_variance[mesh.faces].max(axis=1)
        keep = np.sort(np.argsort(key, kind="stable")[:max_triangles])
        return Decimation(Mesh(v, mesh.faces[keep], mesh.vertex_variance), n_in, 0.0)
    return Decimation(best[0], n_in, best[1])


def subsample(n: int, max_points: int, *, seed: int = 0) -> np.ndarray:
    """Indices (K,) int64, increasing, of at most ``max_points`` of ``n`` items: all of
    them when they fit, else a uniform random subset without replacement (seeded)."""
    if n <= max_points:
        return np.arange(n, dtype=np.int64)
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(n, size=max_points, replace=False)).astype(np.int64)
