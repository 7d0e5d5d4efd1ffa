"""One entry point for the curvature features of a mesh, by method.

``"quadric"`` (default): :func:`gpmap3d.shape.quadric.surface_curvatures`, quadric fits in a
Euclidean ball of ``relative_radius`` × the diagonal (default 10%) around area-uniform
surface points; does not depend on the triangulation (``docs/clustering/drift.md``).
:func:`compress` maps curvatures to ``arcsinh(k / c)`` before the MMD kernel.
``"vertex"``: :func:`gpmap3d.shape.curvature.principal_curvatures`, libigl's fit at every
vertex (the thesis's feature; its distribution follows the vertex density, so the same
object remeshed from 15k to 2k faces moves further than the distance between classes).
"""

from __future__ import annotations

import numpy as np

from .._validation import check_choice, check_positive

__all__ = [
    "DEFAULT_COMPRESSION",
    "DEFAULT_RADIUS",
    "FEATURE_METHODS",
    "compress",
    "curvature_features",
]

FEATURE_METHODS = ("quadric", "vertex")
#: Default ball radius of the "quadric" features, fraction of the bounding-box diagonal
#: (chosen by the drift study: 0.025 and 0.05 let 0.5 mm scan noise move real objects
#: by more than the distance to the nearest other class; 0.1 does not).
DEFAULT_RADIUS = 0.1
#: Default scale c of :func:`compress`, units 1 / diagonal.
DEFAULT_COMPRESSION = 1.0


def compress(features: np.ndarray, scale: float | None = DEFAULT_COMPRESSION) -> np.ndarray:
    """``arcsinh(k / scale)``: linear for |k| ≪ scale, logarithmic above (None: ``k``).

    Scale-normalised curvatures span two orders of magnitude (a box's edges reach
    ~40 / diagonal at 5% radius, a bowl's walls ±3); under a Gaussian kernel with the
    median bandwidth the large values set the bandwidth and the sign of the small ones
    (convex or concave walls) is lost. On the real objects held for tuning this changed
    the ARI from 0.42 to 1.0 (``docs/clustering/drift.md``).
    """
    if scale is None:
        return features
    return np.arcsinh(np.asarray(features, dtype=np.float64) / check_positive(scale, "scale"))


def curvature_features(
    vertices,
    faces,
    *,
    method: str = "quadric",
    relative_radius: float | None = None,
    n_points: int = 2000,
    seed: int = 0,
) -> np.ndarray:
    """(n, 2) scale-normalised principal curvatures ``[k1, k2]`` (units 1 / diagonal).

    Parameters
    ----------
    vertices : (V, 3) array
    faces : (F, 3) int array
        Outward-oriented faces.
    method : {"quadric", "vertex"}
    relative_radius : float, optional
        Neighbourhood radius, fraction of the bounding-box diagonal; default
        :data:`DEFAULT_RADIUS` for "quadric", 0.025 for "vertex".
    n_points : int
        Feature rows of "quadric" ("vertex" gives one per distinct vertex).
    seed : int
        Seeds the surface samples of "quadric".
    """
    method = check_choice(method, "method", FEATURE_METHODS)
    if method == "vertex":
        from .curvature import principal_curvatures

        rr = 0.025 if relative_radius is None else relative_radius
        return principal_curvatures(vertices, faces, relative_radius=rr).features
    from .quadric import surface_curvatures

    rr = DEFAULT_RADIUS if relative_radius is None else relative_radius
    return surface_curvatures(
        vertices, faces, relative_radius=rr, n_points=n_points, seed=seed
    ).features
