"""Principal curvatures at a stated physical scale, independent of the triangulation.

The mesh is treated as a surface, not as a set of vertices: points are drawn uniformly by
**area** (so a 2k-face and a 20k-face mesh of one object give the same distribution), and
the curvature at each query point is that of a weighted quadric fitted to the surface
samples in a Euclidean ball of radius ``r = relative_radius × d`` (d the bounding-box
diagonal; the default 5% was chosen by the drift study in ``docs/clustering/``):

1. the reference normal n is the mean face normal of the samples in the ball, after
   dropping samples whose face normal opposes the query's (cos < ``normal_cos``), so
   the far side of a thin wall (a bowl, a plate) never enters the fit;
2. in the frame (t₁, t₂, n) at the query point, ``h = a u² + b uv + c v² + d u + e v + f``
   is fitted by weighted least squares (Gaussian weights, σ = r / 2);
3. the shape operator ``I⁻¹ II`` of that graph at (0, 0) gives the principal curvatures.

Curvatures are reported times d (units 1 / diagonal), so objects of different sizes
are comparable; the density of samples is set so that a ball holds about
``per_ball`` of them whatever the mesh, which bounds the effect of scan noise: the
fit averages over ~``per_ball`` points spread over a disc of radius r rather than over
one ring of triangles.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .._validation import check_int, check_positive
from ..evaluation import _mesh_arrays
from ..exceptions import InputError
from .curvature import clean_mesh

__all__ = ["SurfaceCurvatures", "sample_surface", "surface_curvatures"]


@dataclasses.dataclass(frozen=True)
class SurfaceCurvatures:
    """Principal curvatures at area-uniform surface points.

    Attributes
    ----------
    points : (M, 3) float64
        Query points on the surface, input units.
    normals : (M, 3) float64
        Fitted outward unit normals.
    k1, k2 : (M,) float64
        Maximal and minimal curvature, k1 ≥ k2, units 1 / diagonal (1 / input units
        with ``normalise=False``); positive where the surface bends away from the
        outward normal (d / R on a sphere of radius R).
    radius : float
        Ball radius, input units.
    scale : float
        Factor the curvatures were multiplied by (the diagonal, or 1).
    good : (M,) bool
        Points whose ball held enough samples for a fit.
    """

    points: np.ndarray
    normals: np.ndarray
    k1: np.ndarray
    k2: np.ndarray
    radius: float
    scale: float
    good: np.ndarray

    @property
    def features(self) -> np.ndarray:
        """(M', 2) feature matrix ``[k1, k2]`` of the good points."""
        return np.stack([self.k1[self.good], self.k2[self.good]], axis=1)


def sample_surface(
    V: np.ndarray, F: np.ndarray, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points uniform by area on the mesh (V, F) and their unit face normals."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    cross = np.cross(b - a, c - a)
    area = 0.5 * np.linalg.norm(cross, axis=1)
    if not area.sum() > 0:
        raise InputError("the mesh has zero area")
    face = rng.choice(len(F), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w0, w1, w2 = 1 - s, s * (1 - r2), s * r2
    pts = w0[:, None] * a[face] + w1[:, None] * b[face] + w2[:, None] * c[face]
    nrm = cross[face] / np.maximum(2 * area[face], 1e-300)[:, None]
    return pts, nrm


def _frames(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents (M, 3) orthogonal to unit normals n (M, 3) and to each other."""
    helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return t1, np.cross(n, t1)


def _fit(
    q: np.ndarray,
    qn: np.ndarray,
    P: np.ndarray,
    N: np.ndarray,
    d: np.ndarray,
    r: float,
    normal_cos: float,
    min_points: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Quadric fits for M query points q with neighbours P (M, K, 3) at distances d (M, K)."""
    inside = np.isfinite(d)
    same_side = (N * qn[:, None, :]).sum(-1) > normal_cos
    w = np.where(inside & same_side, np.exp(-2.0 * (np.where(inside, d, 0.0) / r) ** 2), 0.0)
    n = (w[..., None] * N).sum(1)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    w = np.where((N * n[:, None, :]).sum(-1) > normal_cos, w, 0.0)
    good = (w > 0).sum(1) >= min_points
    t1, t2 = _frames(n)
    X = np.where(inside[..., None], P - q[:, None, :], 0.0) / r  # unit-free coordinates
    u = (X * t1[:, None]).sum(-1)
    v = (X * t2[:, None]).sum(-1)
    h = (X * n[:, None]).sum(-1)
    A = np.stack([u * u, u * v, v * v, u, v, np.ones_like(u)], -1)  # (M, K, 6)
    AtW = A * w[..., None]
    G = np.einsum("mki,mkj->mij", AtW, A) + 1e-9 * np.eye(6)
    coef = np.linalg.solve(G, np.einsum("mki,mk->mi", AtW, h)[..., None])[..., 0]
    a, b, c, du, dv = coef[:, 0], coef[:, 1], coef[:, 2], coef[:, 3], coef[:, 4]
    first = np.stack([1 + du * du, du * dv, du * dv, 1 + dv * dv], -1).reshape(-1, 2, 2)
    second = np.stack([2 * a, b, b, 2 * c], -1).reshape(-1, 2, 2)
    second /= np.sqrt(1 + du * du + dv * dv)[:, None, None]
    lam = np.linalg.eigvals(np.linalg.solve(first, second)).real  # (M, 2), units 1 / r
    k = -lam / r  # the normal points outwards: a sphere bends to −n
    good &= np.isfinite(k).all(1)
    k = np.where(good[:, None], k, 0.0)
    return k.max(1), k.min(1), n, good


def surface_curvatures(
    vertices,
    faces,
    *,
    relative_radius: float = 0.05,
    radius: float | None = None,
    n_points: int = 2000,
    per_ball: int = 150,
    normal_cos: float = -0.5,
    normalise: bool = True,
    seed: int = 0,
    chunk: int = 500,
) -> SurfaceCurvatures:
    """Principal curvatures of a triangle mesh at ``n_points`` area-uniform points.

    Parameters
    ----------
    vertices : (V, 3) array
    faces : (F, 3) int array
        Consistently oriented (outward) faces; duplicates and degenerate faces are fine.
    relative_radius : float
        Ball radius as a fraction of the bounding-box diagonal (the physical scale).
    radius : float, optional
        Ball radius in input units instead (overrides ``relative_radius``).
    n_points : int
        Query points (feature rows).
    per_ball : int
        Surface samples expected in one ball (sets the sampling density).
    normal_cos : float
        Samples whose face normal makes a cosine below this with the query's normal are
        left out (the other side of a thin wall); −1 keeps all.
    normalise : bool
        Report curvatures times the diagonal (else in 1 / input units).
    seed : int
        Seeds the surface samples.
    chunk : int
        Query points per batch (memory: chunk × 3 per_ball × 6 floats).

    Returns
    -------
    SurfaceCurvatures
    """
    from scipy.spatial import cKDTree

    V0, F0 = _mesh_arrays(vertices, faces)
    n_points = check_int(n_points, "n_points")
    per_ball = check_int(per_ball, "per_ball", minimum=10)
    V, F, _ = clean_mesh(V0, F0)
    if len(F) == 0:
        raise InputError("the mesh has no non-degenerate faces")
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    r = (
        check_positive(radius, "radius")
        if radius is not None
        else check_positive(relative_radius, "relative_radius") * diag
    )
    area = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    n_dense = int(np.clip(per_ball * area.sum() / (np.pi * r * r), 4 * per_ball, 400_000))
    rng = np.random.default_rng(seed)
    P, N = sample_surface(V, F, n_dense, rng)
    q, qn = sample_surface(V, F, n_points, rng)
    tree = cKDTree(P)
    K = min(3 * per_ball, n_dense)
    k1, k2 = np.zeros(n_points), np.zeros(n_points)
    normals, good = np.zeros((n_points, 3)), np.zeros(n_points, dtype=bool)
    for s in range(0, n_points, chunk):
        sl = slice(s, s + chunk)
        d, idx = tree.query(q[sl], k=K, distance_upper_bound=r)
        idx = np.minimum(idx, n_dense - 1)  # misses (d = inf) get weight 0
        k1[sl], k2[sl], normals[sl], good[sl] = _fit(
            q[sl], qn[sl], P[idx], N[idx], d, r, normal_cos, min_points=10
        )
    scale = diag if normalise else 1.0
    return SurfaceCurvatures(q, normals, k1 * scale, k2 * scale, r, scale, good)
