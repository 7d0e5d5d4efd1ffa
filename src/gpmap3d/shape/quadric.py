"""Principal curvatures at a stated physical scale, independent of the triangulation.

The mesh is treated as a surface, not as a set of vertices: points are drawn uniformly by
**area** (so a 2k-face and a 20k-face mesh of one object give the same distribution), and
the curvature at each query point is that of a weighted quadric fitted to the surface
samples in a Euclidean ball of radius ``r = relative_radius × d`` (d the bounding-box
diagonal; the pipeline's default, 10%, was chosen by the drift study in
``docs/clustering/``):

0. the faces are rewound outwards (:func:`~gpmap3d.shape.orient.orient_faces`; a sheet
   seen from both sides, such as a single-walled cup, counts as two surfaces), so the
   result does not depend on the input's winding;
1. the reference normal n is the mean face normal of the samples in the ball, after
   dropping samples whose face normal opposes the query's (cos < ``normal_cos``), so
   the far side of a thin wall (a bowl, a plate) never enters the fit;
2. in the frame (t₁, t₂, n) at the query point, ``h = a u² + b uv + c v² + d u + e v + f``
   is fitted by weighted least squares (Gaussian weights, σ = r / 2);
3. the shape operator ``I⁻¹ II`` of that graph at (0, 0) gives the principal curvatures.

With ``vertex_weights`` (which parts of a reconstruction were seen), query points lie on
the seen part only, neighbours count with their weight, and a point whose ball is less
than ``min_coverage`` seen is dropped (the rim where a single view's surface meets the
guessed one).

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
from .orient import orient_faces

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
    V: np.ndarray,
    F: np.ndarray,
    n: int,
    rng: np.random.Generator,
    face_weights: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` points uniform by area (times ``face_weights``, if given) on the mesh (V, F),
    their unit face normals and their face indices."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    cross = np.cross(b - a, c - a)
    area = 0.5 * np.linalg.norm(cross, axis=1)
    p = area if face_weights is None else area * face_weights
    if not p.sum() > 0:
        raise InputError("the mesh has zero area" if face_weights is None else "no seen surface")
    face = rng.choice(len(F), size=n, p=p / p.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w0, w1, w2 = 1 - s, s * (1 - r2), s * r2
    pts = w0[:, None] * a[face] + w1[:, None] * b[face] + w2[:, None] * c[face]
    nrm = cross[face] / np.maximum(2 * area[face], 1e-300)[:, None]
    return pts, nrm, face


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
    seen: np.ndarray | None = None,
    min_coverage: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Quadric fits for M query points q with neighbours P (M, K, 3) at distances d (M, K).

    ``seen`` (M, K) in [0, 1] weights the neighbours (None: all 1); a fit is good only
    where the seen share of its Gaussian weight is at least ``min_coverage``.
    """
    inside = np.isfinite(d)
    same_side = (N * qn[:, None, :]).sum(-1) > normal_cos
    w = np.where(inside & same_side, np.exp(-2.0 * (np.where(inside, d, 0.0) / r) ** 2), 0.0)
    if seen is not None:
        total = w.sum(1)
        w = w * seen
        coverage = w.sum(1) / np.maximum(total, 1e-300)
    n = (w[..., None] * N).sum(1)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(norm > 0, n / np.maximum(norm, 1e-300), qn)  # no weight: the query's own
    w = np.where((N * n[:, None, :]).sum(-1) > normal_cos, w, 0.0)
    good = (w > 0).sum(1) >= min_points
    if seen is not None:
        good &= coverage >= min_coverage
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
    vertex_weights=None,
    min_coverage: float = 0.7,
    orient: bool = True,
    sheets: bool = False,
    seed: int = 0,
    chunk: int = 500,
) -> SurfaceCurvatures:
    """Principal curvatures of a triangle mesh at ``n_points`` area-uniform points.

    Parameters
    ----------
    vertices : (V, 3) array
    faces : (F, 3) int array
        Faces, wound either way (see ``orient``); duplicates and degenerate faces are fine.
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
    vertex_weights : (V,) array in [0, 1], optional
        How far each vertex is seen (1: observed, 0: not; e.g. from a GPIS variance):
        query points are drawn by area times the faces' mean weight, neighbours count
        with their face's weight, and a point is good only where the seen share of its
        ball's weight is at least ``min_coverage`` (so the rim where the seen part meets
        the unseen one does not count). None: every vertex is seen.
    min_coverage : float
        See ``vertex_weights``.
    orient : bool
        Rewind the faces outwards first (:func:`~gpmap3d.shape.orient.orient_faces`), so
        polygon soups wound either way give the same curvatures; False trusts the input.
    sheets : bool
        With ``orient``: count both sides of the open patches seen from both sides
        (a single-walled cup); False (default): only their outer side. Off by default:
        both sides gave the six older meshes ARI 1.000 instead of 0.444, but the real
        scans 0.753 instead of 0.835 (the plate joins the can) and the 3-per-class
        generated benchmark 0.643 instead of 1.000 (a partial view's hole reads as a
        sheet).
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
    V, F, vmap = clean_mesh(V0, F0)
    if len(F) == 0:
        raise InputError("the mesh has no non-degenerate faces")
    face_w = None
    sheet = None
    if orient:
        F, sheet = orient_faces(V, F, seed=seed)
    if vertex_weights is not None:
        vw = np.asarray(vertex_weights, dtype=np.float64)
        if vw.shape != (len(V0),) or not np.isfinite(vw).all() or (vw < 0).any() or (vw > 1).any():
            raise InputError(f"`vertex_weights` must be {len(V0)} values in [0, 1]")
        clean_w = np.zeros(len(V))
        clean_w[vmap[vmap >= 0]] = vw[vmap >= 0]
        face_w = clean_w[F].mean(axis=1)
    if sheets and sheet is not None and sheet.any():  # both sides of a sheet are surface
        F = np.concatenate([F, F[sheet][:, [0, 2, 1]]])
        face_w = None if face_w is None else np.concatenate([face_w, face_w[sheet]])
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    r = (
        check_positive(radius, "radius")
        if radius is not None
        else check_positive(relative_radius, "relative_radius") * diag
    )
    area = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    n_dense = int(np.clip(per_ball * area.sum() / (np.pi * r * r), 4 * per_ball, 400_000))
    rng = np.random.default_rng(seed)
    P, N, P_face = sample_surface(V, F, n_dense, rng)
    q, qn, _ = sample_surface(V, F, n_points, rng, face_w)
    seen = None if face_w is None else face_w[P_face]
    tree = cKDTree(P)
    K = min(3 * per_ball, n_dense)
    k1, k2 = np.zeros(n_points), np.zeros(n_points)
    normals, good = np.zeros((n_points, 3)), np.zeros(n_points, dtype=bool)
    for s in range(0, n_points, chunk):
        sl = slice(s, s + chunk)
        d, idx = tree.query(q[sl], k=K, distance_upper_bound=r)
        idx = np.minimum(idx, n_dense - 1)  # misses (d = inf) get weight 0
        k1[sl], k2[sl], normals[sl], good[sl] = _fit(
            q[sl],
            qn[sl],
            P[idx],
            N[idx],
            d,
            r,
            normal_cos,
            min_points=10,
            seen=None if seen is None else seen[idx],
            min_coverage=min_coverage,
        )
    scale = diag if normalise else 1.0
    return SurfaceCurvatures(q, normals, k1 * scale, k2 * scale, r, scale, good)
