"""Outward face orientation of triangle soups, so that curvature signs do not depend on it.

Scanned and CAD meshes (ModelNet's cup and lamp) come as polygon soups whose faces are
wound either way; a quadric fit reads the sign of a curvature from the face normals, so a
flipped patch turns a convex wall concave. :func:`orient_faces` makes the winding
outward without trusting the input's:

1. **patches**: faces joined across edges used by exactly two faces, with the winding
   made consistent inside each patch by a breadth-first walk (a face is flipped when it
   runs a shared edge in the same direction as its neighbour);
2. **closed patches** (every edge shared by two faces): positive signed volume, then
   reversed if nested inside an odd number of other closed patches (winding numbers), so
   a hollow shell's inner surface faces its cavity;
3. **open patches**: rays from up to ``rays_per_patch`` points (area-weighted) on both
   sides, in a cone around the normal, march through a voxel grid of the surface
   (:data:`GRID_CELLS` along the longest side); the side from which more escape the box
   without meeting the surface is the outside (a cup's inner wall escapes only through
   the opening, less than its outer wall). An open patch from whose *both* sides at least
   :data:`SHEET_ESCAPE` escape is a **sheet** (a single-walled cup, a plate, a lamp
   shade): its other side is surface too, and the curvature features count both. A solid
   with a hole its inside sees out of (a GPIS mesh of a single view, cut at the edge of
   its lattice) can pass for a sheet too.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph

__all__ = ["orient_faces", "patches"]

#: Voxels along the longest side of the grid the rays march through.
GRID_CELLS = 96
#: A patch from whose both sides at least this mean fraction of rays escapes is a sheet
#: (a single-walled cup, a lamp shade): seen from both sides. Measured: single-sheet
#: cups 0.19 and 0.24 on their inner side, a lamp shade 0.43, solids' inner sides ≤ 0.02.
SHEET_ESCAPE = 0.1


def patches(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Consistently wound patches of faces (F, 3).

    Returns
    -------
    label : (F,) int64
        Patch of each face.
    flip : (F,) bool
        Faces to reverse so that every patch has one winding.
    """
    nf = len(F)
    half = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])  # directed edges
    face = np.tile(np.arange(nf), 3)
    key = np.sort(half, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    manifold = counts[inv] == 2
    order = np.argsort(inv[manifold], kind="stable")
    e = np.flatnonzero(manifold)[order].reshape(-1, 2)  # the two half-edges of each edge
    fa, fb = face[e[:, 0]], face[e[:, 1]]
    same_dir = (half[e[:, 0], 0] == half[e[:, 1], 0]).astype(np.int8)  # consistent: opposite
    ok = fa != fb
    fa, fb, same_dir = fa[ok], fb[ok], same_dir[ok]
    # Weights 1 (consistent) / 2 (one of the two must flip); a spanning forest prefers 1s.
    n = np.r_[same_dir, same_dir].astype(np.float64) + 1.0
    A = sparse.coo_matrix((n, (np.r_[fa, fb], np.r_[fb, fa])), (nf, nf)).tocsr()
    _, label = csgraph.connected_components(A, directed=False)
    T = csgraph.minimum_spanning_tree(A)
    T = T + T.T
    # Flips along the tree path from each patch's root: weight 1 + 1e-9 per flip edge,
    # 1e-9 per other edge, so floor(distance) counts the flips.
    T.data = (T.data > 1.5) + 1e-9
    roots = np.unique(label, return_index=True)[1]
    dist = csgraph.dijkstra(T, directed=False, indices=roots, min_only=True)
    flip = np.floor(np.where(np.isfinite(dist), dist, 0.0)).astype(np.int64) % 2 == 1
    return label.astype(np.int64), flip


def _signed_volume(V: np.ndarray, F: np.ndarray) -> float:
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def _winding_numbers(V: np.ndarray, F: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Winding numbers (M,) of the closed oriented surface (V, F) at points x (M, 3)
    (solid angles of the triangles, Van Oosterom & Strackee 1983).

    Written here because libigl's ``winding_number`` (the same values, to 4e-15 on a
    sphere) is in the optional ``eval`` extra, and the default features need only the
    base install; it runs on one probe point per closed patch, so speed does not matter.
    """
    out = np.zeros(len(x))
    for i, p in enumerate(x):
        a, b, c = V[F[:, 0]] - p, V[F[:, 1]] - p, V[F[:, 2]] - p
        la, lb, lc = (np.linalg.norm(t, axis=1) for t in (a, b, c))
        num = np.einsum("ij,ij->i", a, np.cross(b, c))
        den = (
            la * lb * lc
            + np.einsum("ij,ij->i", a, b) * lc
            + np.einsum("ij,ij->i", b, c) * la
            + np.einsum("ij,ij->i", c, a) * lb
        )
        out[i] = 2.0 * np.arctan2(num, den).sum() / (4 * np.pi)
    return out


def _cone(n: np.ndarray, cos: float = 0.8) -> np.ndarray:
    """(M, 9, 3) unit directions: n and 8 around it at angle arccos(cos)."""
    helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)
    s = np.sqrt(1 - cos * cos)
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    ring = (
        cos * n[:, None, :]
        + s * np.cos(ang)[None, :, None] * t1[:, None, :]
        + s * np.sin(ang)[None, :, None] * t2[:, None, :]
    )
    return np.concatenate([n[:, None, :], ring], axis=1)


def _escapes(occ: np.ndarray, lo: np.ndarray, h: float, p: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Fraction (M,) of the rays p + t d (d: (M, R, 3)) leaving the grid unblocked."""
    shape = np.array(occ.shape)
    M, R, _ = d.shape
    x = np.repeat(p[:, None, :], R, axis=1).reshape(-1, 3) + 2.0 * h * d.reshape(-1, 3)
    step = 0.5 * h * d.reshape(-1, 3)
    alive = np.ones(len(x), dtype=bool)
    free = np.zeros(len(x), dtype=bool)
    for _ in range(int(4 * shape.max()) + 4):
        idx = np.flatnonzero(alive)
        if not len(idx):
            break
        ijk = np.floor((x[idx] - lo) / h).astype(np.int64)
        out = ((ijk < 0) | (ijk >= shape)).any(axis=1)
        free[idx[out]] = True
        alive[idx[out]] = False
        inside = idx[~out]
        hit = occ[tuple(ijk[~out].T)]
        alive[inside[hit]] = False
        x[idx] += step[idx]
    return free.reshape(M, R).mean(axis=1)


def orient_faces(
    V: np.ndarray, F: np.ndarray, *, rays_per_patch: int = 24, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Faces (F, 3) rewound so that their normals point out of the object.

    Parameters
    ----------
    V : (V, 3) float array
    F : (F, 3) int array
        A cleaned mesh (:func:`~gpmap3d.shape.curvature.clean_mesh`), any winding.
    rays_per_patch : int
        Most sample points per patch for the outside vote (each casts 9 rays a side).
    seed : int
        Seeds the sample points.

    Returns
    -------
    faces : (F, 3) int array
        The faces, some with two indices swapped.
    sheet : (F,) bool
        Faces of open patches seen from both sides (a single-walled cup): their other
        side is surface too.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F)
    label, flip = patches(F)
    F = np.where(flip[:, None], F[:, [0, 2, 1]], F)
    n_patch = int(label.max()) + 1 if len(label) else 0
    half = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, inv, counts = np.unique(half, axis=0, return_inverse=True, return_counts=True)
    boundary = (counts[inv.reshape(-1)] != 2).reshape(3, -1).any(axis=0)
    closed = np.bincount(label, boundary, n_patch) == 0
    reverse = np.zeros(n_patch, dtype=bool)
    for p in np.flatnonzero(closed):  # positive volume: outward for a solid's boundary
        reverse[p] = _signed_volume(V, F[label == p]) < 0
    Fo = np.where(reverse[label][:, None], F[:, [0, 2, 1]], F)
    # A closed patch inside an odd number of other closed patches bounds a cavity (the
    # inner side of a shell): its outside is towards the cavity.
    cp = np.flatnonzero(closed)
    if len(cp) > 1:
        probe = np.array([V[Fo[label == p][0]].mean(axis=0) for p in cp])
        depth = np.zeros(len(cp), dtype=np.int64)
        for j, p in enumerate(cp):
            wn = _winding_numbers(V, Fo[label == p], probe)
            wn[j] = 0.0
            depth += np.abs(wn) > 0.5
        reverse[cp[depth % 2 == 1]] ^= True
    if closed.all():
        return np.where(reverse[label][:, None], F[:, [0, 2, 1]], F), np.zeros(len(F), bool)
    cross = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    normal = cross / np.maximum(2 * area, 1e-300)[:, None]
    lo = V.min(axis=0)
    h = float((V.max(axis=0) - lo).max()) / GRID_CELLS
    lo = lo - 3 * h
    shape = np.ceil((V.max(axis=0) - lo + 3 * h) / h).astype(np.int64)
    rng = np.random.default_rng(seed)
    # Surface voxels: about four samples per voxel face of area.
    n_occ = int(np.clip(4 * area.sum() / (h * h), 1000, 2_000_000))
    pts = _sample(V, F, area, rng.choice(len(F), n_occ, p=area / area.sum()), rng)
    occ = np.zeros(tuple(shape), dtype=bool)
    occ[tuple(np.floor((pts - lo) / h).astype(np.int64).T)] = True
    occ[tuple(np.floor((V - lo) / h).astype(np.int64).T)] = True
    # Sample points per patch, by area.
    patch_area = np.bincount(label, area, n_patch)
    share = patch_area / patch_area.sum()
    n_per = np.clip(np.round(4000 * share), 1, rays_per_patch).astype(np.int64)
    faces = []
    for p in range(n_patch):
        members = np.flatnonzero(label == p)
        a = area[members]
        if not a.sum() > 0:
            continue
        faces.append(rng.choice(members, n_per[p], p=a / a.sum()))
    fs = np.concatenate(faces)
    q = _sample(V, F, area, fs, rng)
    n = normal[fs]
    plus, minus = _escapes(occ, lo, h, q, _cone(n)), _escapes(occ, lo, h, q, _cone(-n))
    cnt = np.maximum(np.bincount(label[fs], None, n_patch), 1)
    plus = np.bincount(label[fs], plus, n_patch) / cnt
    minus = np.bincount(label[fs], minus, n_patch) / cnt
    sheet = ~closed & (np.minimum(plus, minus) >= SHEET_ESCAPE)
    reverse = np.where(closed, reverse, minus > plus)
    return np.where(reverse[label][:, None], F[:, [0, 2, 1]], F), sheet[label]


def _sample(V, F, area, face, rng) -> np.ndarray:
    """Uniform points on the given faces (one per entry of ``face``)."""
    r1, r2 = rng.random(len(face)), rng.random(len(face))
    s = np.sqrt(r1)
    a, b, c = V[F[face, 0]], V[F[face, 1]], V[F[face, 2]]
    return (1 - s)[:, None] * a + (s * (1 - r2))[:, None] * b + (s * r2)[:, None] * c
