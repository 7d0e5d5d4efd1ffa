"""Screened Poisson surface reconstruction (Open3D), the surface peer of the GP mesh.

Given the same hits the GP map gets, with each hit's sensor origin: normals are
estimated by Open3D (principal axis of each point's ``knn`` nearest neighbours, Open3D's
default of 30), then each normal is flipped to point towards its own sensor origin
(out of the surface, into the free space the ray crossed), and Open3D's
``create_from_point_cloud_poisson`` (Kazhdan & Hoppe 2013) meshes the oriented points
at octree ``depth`` (default 8) with Open3D's other defaults (``scale`` 1.1, no linear
fit). Poisson closes the surface everywhere, also where no ray looked; trimming the
vertices of lowest density (``density_quantile``) is off by default.

Open3D is an optional benchmark dependency: ``pip install 'gpmap3d[bench]'``.
"""

from __future__ import annotations

import time

import numpy as np

from .._validation import as_origins, as_points, check_int
from ..exceptions import InputError, MissingDependencyError
from ..types import Mesh

__all__ = ["poisson_mesh"]


def _open3d():
    try:
        import open3d
    except ImportError as exc:  # optional dependency: fail on use, naming the extra
        raise MissingDependencyError(
            "the Poisson baseline needs Open3D: pip install 'gpmap3d[bench]'"
        ) from exc
    return open3d


def poisson_mesh(
    points,
    origin,
    *,
    depth: int = 8,
    knn: int = 30,
    density_quantile: float = 0.0,
    n_threads: int = -1,
) -> tuple[Mesh, float]:
    """Poisson mesh of hits oriented towards their sensor origins.

    Parameters
    ----------
    points : (N, 3) array_like
        Hits, metres (e.g. all scans' points concatenated).
    origin : (3,) or (N, 3) array_like
        Sensor origin of every hit (one for all, or one per hit), metres.
    depth : int
        Octree depth of the reconstruction (default 8).
    knn : int
        Neighbours of each point for its normal (default 30, Open3D's).
    density_quantile : float
        Remove the vertices whose Poisson density (the number of points that support
        them) lies below this quantile, in [0, 1) (default 0: no trimming).
    n_threads : int
        Open3D's threads (-1: all).

    Returns
    -------
    mesh : Mesh
        Faces counter-clockwise seen from outside; ``vertex_variance`` is NaN (Poisson
        has no posterior).
    seconds : float
        Wall time of the normals, their orientation and the reconstruction.
    """
    o3d = _open3d()
    pts = as_points(points, "points")
    origins = as_origins(origin, len(pts), "origin")
    depth = check_int(depth, "depth")
    knn = check_int(knn, "knn", minimum=3)
    if not 0.0 <= density_quantile < 1.0:
        raise InputError(f"`density_quantile` must lie in [0, 1), got {density_quantile}")
    if len(pts) < knn:
        raise InputError(f"Poisson needs at least knn={knn} points, got {len(pts)}")
    t0 = time.perf_counter()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn))
    normals = np.asarray(pcd.normals)
    flip = np.einsum("ij,ij->i", normals, origins - pts) < 0
    normals[flip] *= -1.0
    pcd.normals = o3d.utility.Vector3dVector(normals)
    tri, density = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
        pcd, depth=depth, n_threads=n_threads
    )
    if density_quantile > 0:
        density = np.asarray(density)
        tri.remove_vertices_by_mask(density < np.quantile(density, density_quantile))
    seconds = time.perf_counter() - t0
    V = np.asarray(tri.vertices, dtype=np.float64)
    F = np.asarray(tri.triangles, dtype=np.int64)
    return Mesh(V, F, np.full(len(V), np.nan)), seconds
