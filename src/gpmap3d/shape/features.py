"""One entry point for the curvature features of a mesh, by method.

``"quadric"`` (default): :func:`gpmap3d.shape.quadric.surface_curvatures`, quadric fits in a
Euclidean ball of ``relative_radius`` × the diagonal (default 10%, larger for noisy
scans: :func:`noise_radius`) around area-uniform surface points, with the faces rewound
outwards first (:mod:`gpmap3d.shape.orient`) and, for a reconstruction, only where it
was seen (:func:`seen_weights`); does not depend on the triangulation
(``docs/clustering/drift.md``) nor on the faces' winding.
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
    "NOISE_RADIUS",
    "SEEN_VARIANCE_RATIO",
    "compress",
    "curvature_features",
    "noise_radius",
    "seen_weights",
]

FEATURE_METHODS = ("quadric", "vertex")
#: Default ball radius of the "quadric" features, fraction of the bounding-box diagonal
#: (chosen by the drift study: 0.025 and 0.05 let 0.5 mm scan noise move real objects
#: by more than the distance to the nearest other class; 0.1 does not).
DEFAULT_RADIUS = 0.1
#: Default scale c of :func:`compress`, units 1 / diagonal.
DEFAULT_COMPRESSION = 1.0
#: :func:`noise_radius`: the ball radius is at least this × sqrt(σ / d) × d for scan
#: noise σ (d the diagonal): 0.13 d at 1% noise, 0.1 d (the default) up to 0.59%. Chosen
#: once GPIS had the partial views' cameras, on seeds 8-23 of the realistic generated
#: benchmark (mean ARI 1.000 for 0.8-1.2, 0.967 at 1.3, 0.885 at 1.5) and the six tuning
#: scans through GPIS (ARI 0.762 for 1.3-1.5, 0.423 at 1.2 and 1.0): the smallest value
#: that keeps the latter. The earlier 1.5 (seeds 0, 1 and 3) made up for single views
#: whose normals pointed inwards.
NOISE_RADIUS = 1.3
#: :func:`seen_weights`: a reconstruction's vertex counts as seen where its variance is
#: at most this × the GPIS's surface variance (vertices near the points: ≤ 2-4 × it at
#: the 95th percentile; unseen sides of single views: ≥ 12 ×).
SEEN_VARIANCE_RATIO = 2.0


def noise_radius(relative_radius: float, noise_std: float | None, diagonal: float) -> float:
    """``max(relative_radius, NOISE_RADIUS × sqrt(noise_std / diagonal))``.

    A quadric fitted in a ball of radius r to points with noise σ has curvature errors of
    order σ / r², so keeping them below a fixed fraction of 1 / d needs r² ∝ σ d.
    """
    if noise_std is None or not noise_std > 0:
        return relative_radius
    return max(relative_radius, NOISE_RADIUS * float(np.sqrt(noise_std / diagonal)))


def seen_weights(
    vertex_variance: np.ndarray, surface_variance: float, ratio: float = SEEN_VARIANCE_RATIO
) -> np.ndarray:
    """(V,) 1.0 where a reconstruction's vertex variance is ≤ ``ratio × surface_variance``
    (the surface seen by the sensor), else 0.0."""
    var = np.asarray(vertex_variance, dtype=np.float64)
    return (var <= ratio * check_positive(surface_variance, "surface_variance")).astype(float)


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
    vertex_weights=None,
    noise_std: float | None = None,
    orient: bool = True,
    seed: int = 0,
) -> np.ndarray:
    """(n, 2) scale-normalised principal curvatures ``[k1, k2]`` (units 1 / diagonal).

    Parameters
    ----------
    vertices : (V, 3) array
    faces : (F, 3) int array
        Faces ("quadric": wound either way; "vertex": outward).
    method : {"quadric", "vertex"}
    relative_radius : float, optional
        Neighbourhood radius, fraction of the bounding-box diagonal; default
        :data:`DEFAULT_RADIUS` for "quadric", 0.025 for "vertex".
    n_points : int
        Feature rows of "quadric" ("vertex" gives one per distinct vertex).
    vertex_weights : (V,) array in [0, 1], optional
        "quadric": how far each vertex was seen (:func:`seen_weights`); unseen parts of
        a reconstruction then do not count.
    noise_std : float, optional
        "quadric": noise standard deviation of the scan the mesh was reconstructed from,
        mesh units; the radius grows with it (:func:`noise_radius`).
    orient : bool
        "quadric": rewind the faces outwards first (:mod:`gpmap3d.shape.orient`); False
        trusts the input's winding.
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
    V = np.asarray(vertices, dtype=np.float64)
    rr = noise_radius(rr, noise_std, float(np.linalg.norm(np.ptp(V, axis=0))) if len(V) else 1.0)
    return surface_curvatures(
        vertices,
        faces,
        relative_radius=rr,
        n_points=n_points,
        vertex_weights=vertex_weights,
        orient=orient,
        seed=seed,
    ).features
