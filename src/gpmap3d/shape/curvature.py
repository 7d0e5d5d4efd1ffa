"""Principal curvatures per mesh vertex (Gandler 2017, Sec. 2.2.3.1).

libigl's quadric fitting (Panozzo et al. 2010) over a ball of ``radius`` around each
vertex. The radius is given in metres or, by default, scale-aware: 2.5% of the mesh's
bounding-box diagonal, and never less than three mean edge lengths (libigl rounds it to a
whole number of mean edge lengths), so noisy
reconstructions are smoothed over a fixed fraction of the object rather than a fixed
number of triangles. With ``normalise=True`` the mesh is first scaled to a unit
bounding-box diagonal, so curvatures of objects of different sizes are comparable
(units: 1 / diagonal).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .._validation import check_positive
from ..evaluation import _igl, _mesh_arrays
from ..exceptions import InputError

__all__ = ["Curvatures", "clean_mesh", "principal_curvatures"]


@dataclasses.dataclass(frozen=True)
class Curvatures:
    """Principal curvatures and directions of every vertex.

    Attributes
    ----------
    k1, k2 : (V,) float64
        Maximal and minimal curvature, k1 ≥ k2 (positive where the surface bends away
        from the outward normal, e.g. 1/r on a sphere of radius r).
    d1, d2 : (V, 3) float64
        Unit principal directions.
    radius : float
        Neighbourhood radius used, in the (possibly normalised) mesh units.
    scale : float
        Factor the mesh was multiplied by (1 without normalisation).
    bad : (B,) int64
        Vertices where the fit failed or that no face uses (their values are 0).
    unique : (U,) int64
        One input vertex per distinct position (duplicates are merged before fitting).
    """

    k1: np.ndarray
    k2: np.ndarray
    d1: np.ndarray
    d2: np.ndarray
    radius: float
    scale: float
    bad: np.ndarray
    unique: np.ndarray

    @property
    def features(self) -> np.ndarray:
        """(U', 2) feature matrix ``[k1, k2]``, one row per distinct good vertex."""
        keep = np.zeros(len(self.k1), dtype=bool)
        keep[self.unique] = True
        keep[self.bad] = False
        return np.stack([self.k1[keep], self.k2[keep]], axis=1)


def clean_mesh(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge duplicate vertices, drop degenerate and repeated faces and unused vertices.

    libigl's curvature fit crashes the process (a segmentation fault, which Python
    cannot catch) on polygon soups such as ModelNet's ``lamp_0001.off``; cleaned, it runs.

    Returns ``(V', F', vertex_map)`` with ``vertex_map[i]`` the cleaned index of input
    vertex i, or −1 if no face uses it.
    """
    scale = max(float(np.abs(V).max()), 1e-300)
    key = np.round(V / scale * 2**40).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    F = inverse[F]
    F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])]
    _, keep = np.unique(np.sort(F, axis=1), axis=0, return_index=True)
    F = F[np.sort(keep)]
    used = np.unique(F)
    compact = np.full(len(first), -1, dtype=np.int64)
    compact[used] = np.arange(len(used))
    return V[first][used], compact[F], compact[inverse]


def principal_curvatures(
    vertices,
    faces,
    *,
    radius: float | None = None,
    relative_radius: float = 0.025,
    normalise: bool = True,
) -> Curvatures:
    """Principal curvatures of a triangle mesh.

    Parameters
    ----------
    vertices : (V, 3) array
    faces : (F, 3) int array
        Consistently oriented (outward) faces.
    radius : float, optional
        Neighbourhood radius in mesh units (after normalisation, if any).
    relative_radius : float
        Default radius as a fraction of the bounding-box diagonal.
    normalise : bool
        Scale the mesh to a unit bounding-box diagonal first.
    """
    igl = _igl()
    V0, F0 = _mesh_arrays(vertices, faces)
    V, F, vmap = clean_mesh(V0, F0)
    if len(F) == 0:
        raise InputError("the mesh has no non-degenerate faces")
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    scale = 1.0 / diag if normalise else 1.0
    V = np.ascontiguousarray(V * scale)
    edges = np.linalg.norm(V[F[:, [1, 2, 0]]] - V[F], axis=2)
    mean_edge = float(edges.mean())
    r = (
        check_positive(radius, "radius")
        if radius is not None
        else max(relative_radius * diag * scale, 3.0 * mean_edge)
    )
    # libigl takes the ball radius as a whole number of mean edge lengths.
    rings = max(1, round(r / mean_edge))
    r = rings * mean_edge
    pd1, pd2, pv1, pv2, bad = igl.principal_curvature(V, F, radius=rings, useKring=False)
    k1, k2 = np.maximum(pv1, pv2), np.minimum(pv1, pv2)
    swap = pv2 > pv1
    d1 = np.where(swap[:, None], pd2, pd1)
    d2 = np.where(swap[:, None], pd1, pd2)
    # Back to the input vertices; unused ones and failed fits are "bad".
    failed = np.zeros(len(V), dtype=bool)
    failed[np.asarray(bad, dtype=np.int64)] = True
    failed |= ~np.isfinite(k1) | ~np.isfinite(k2)
    idx = np.maximum(vmap, 0)
    out_bad = (vmap < 0) | failed[idx]

    def back(a):
        a = a[idx].copy()
        a[out_bad] = 0.0
        return a

    _, unique = np.unique(np.where(vmap < 0, -1 - np.arange(len(vmap)), vmap), return_index=True)
    return Curvatures(
        back(k1), back(k2), back(d1), back(d2), r, scale, np.flatnonzero(out_bad), np.sort(unique)
    )
