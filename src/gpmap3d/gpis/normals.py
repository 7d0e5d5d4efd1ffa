"""Outward normals of an object cloud: local PCA, oriented by visibility, then by propagation.

Hoppe et al.'s (1992) orientation (propagate along a minimum spanning tree of the
k-nearest-neighbour graph) fails on thin walls: points on the two sides of a cup's or a
bowl's wall are neighbours with parallel normals, the tree joins them, and one whole side
ends up pointing into the wall. Measured on the four thin-walled scanned objects
(``../shared/data/scanned_objects/open__*``, 3,000 points with 1 mm noise), 42-57% of the
normals pointed inwards, which made their GPIS closed blobs.

So the orientation comes first from **visibility**: a point seen from a viewpoint outside
the object has its outward normal facing that viewpoint. Visibility from each of
``n_views`` viewpoints on a sphere around the cloud is the hidden-point-removal operator
of Katz, Tal & Basri (2007) (a spherical flip and one convex hull). Hidden-point removal
also passes points just behind a thin wall, so a view's vote also needs a depth test (a
z-buffer of the cloud seen from the viewpoint). Each point takes the majority of its
views' votes; points no view saw (deep in a cavity) or with a tied vote take the
orientation of their already oriented neighbours, and what is still undecided follows the
spanning tree (Hoppe), whose weight also penalises edges that leave the tangent planes
(the edges across a wall).
"""

from __future__ import annotations

import contextlib

import numpy as np

from .. import threads

__all__ = [
    "GRAZING_COS",
    "NORMAL_DEPTH_PIXEL",
    "NORMAL_DEPTH_TOLERANCE",
    "NORMAL_GAMMA",
    "NORMAL_VIEWS",
    "depth_visible",
    "estimate_noise",
    "estimate_normals",
    "fibonacci_directions",
    "visible_points",
]

#: Viewpoints and hidden-point-removal exponent of the visibility orientation. Measured
#: on the four tuning objects with thin walls or lids (``benchmarks/bench_gpis_real.py``,
#: 3,000 points, 1 mm noise), normals facing away from the true face normal with 26
#: views and γ = 1 / 62 views and γ = 2: red bowl 11.8% / 6.3%, ramekin 17.6% / 9.5%,
#: soup can 6.0% / 4.2%, milk carton 5.2% / 3.3%; γ = 3 broke (29-41%), γ = 0.5 too.
NORMAL_VIEWS = 62
NORMAL_GAMMA = 2.0

#: The depth test of each view (:func:`depth_visible`): pixels of this many median point
#: spacings, and points more than this many noise standard deviations behind their
#: pixels' nearest point hidden. Chosen on the same six tuning objects, normals facing
#: away from the true face normal without / with it: red bowl 6.3 / 4.6%, ramekin 9.5 /
#: 7.2%, soup can 4.2 / 3.8%, milk carton 3.3 / 3.3%, butter box 0.1 / 0.1%, ketchup 0.0 /
#: 0.0%. In a prototype, pixels of 1.0-1.5 spacings and tolerances of 1.5-3 σ gave
#: 4.6-5.7% on the bowl and 6.5-7.7% on the ramekin; 3 spacings, 13.9 and 11.3%.
NORMAL_DEPTH_PIXEL = 1.2
NORMAL_DEPTH_TOLERANCE = 2.0

#: With known viewpoints (:func:`estimate_normals`), normals closer than this cosine to
#: perpendicular to the line of sight are oriented from their neighbours instead (a
#: noisy plane fit at a grazing angle can point either way).
GRAZING_COS = 0.1

#: The depth test's pixel grid has at most this many pixels along each side.
_DEPTH_MAX_PIXELS = 2048


def fibonacci_directions(n: int) -> np.ndarray:
    """``n`` nearly uniform unit vectors (n, 3)."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = np.pi * (1 + 5**0.5) * i
    return np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)


def visible_points(points: np.ndarray, eye: np.ndarray, gamma: float = 1.0) -> np.ndarray:
    """Mask (N,) of the points visible from ``eye``: hidden-point removal (Katz et al. 2007).

    Spherical flip of the points about ``eye`` with radius ``R = 10**gamma × max |p − eye|``;
    the points whose flipped image lies on the convex hull (with ``eye``) are visible.
    """
    from scipy.spatial import ConvexHull, QhullError

    p = points - eye
    norm = np.maximum(np.linalg.norm(p, axis=1, keepdims=True), 1e-12)
    R = norm.max() * 10.0**gamma
    flipped = p + 2.0 * (R - norm) * p / norm
    seen = np.zeros(len(points), dtype=bool)
    try:
        hull = ConvexHull(np.vstack([flipped, np.zeros((1, 3))]))
    except (QhullError, ValueError):
        return seen
    v = hull.vertices[hull.vertices < len(points)]
    seen[v] = True
    return seen


def depth_visible(
    points: np.ndarray, eye: np.ndarray, pixel: float, tolerance: float
) -> np.ndarray:
    """Mask (N,) of the points that no other point hides from ``eye``: a z-buffer.

    The points are projected through ``eye`` (perspective, the axis towards their
    centroid) onto square pixels of side ``pixel`` at their median depth (input units);
    a point is visible when its depth is at most ``tolerance`` behind the nearest point
    in its pixel and the eight around it. Written with numpy: the per-pixel minimum is
    ``np.minimum.at`` over at most 2,048² pixels.
    """
    rel = np.asarray(points, dtype=np.float64) - eye
    axis = rel.mean(axis=0)
    axis /= np.linalg.norm(axis)
    a = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(axis, a)
    depth = rel @ axis
    if not (depth > 0).all():
        raise ValueError("depth_visible needs every point in front of the eye")
    uv = np.stack([rel @ a, rel @ b], axis=1) / depth[:, None]
    lo, span = uv.min(axis=0), np.ptp(uv, axis=0).max()
    step = max(pixel / float(np.median(depth)), span / _DEPTH_MAX_PIXELS, 1e-300)
    ij = np.floor((uv - lo) / step).astype(np.int64) + 1  # one pixel of padding around
    shape = tuple(ij.max(axis=0) + 2)
    near = np.full(shape, np.inf)
    np.minimum.at(near, (ij[:, 0], ij[:, 1]), depth)
    front = near.copy()
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            shifted = near[1 + di : shape[0] - 1 + di, 1 + dj : shape[1] - 1 + dj]
            np.minimum(front[1:-1, 1:-1], shifted, out=front[1:-1, 1:-1])
    return depth <= front[ij[:, 0], ij[:, 1]] + tolerance


def _pca_normals(pts: np.ndarray, nbr: np.ndarray) -> np.ndarray:
    local = pts[nbr] - pts[nbr].mean(axis=1, keepdims=True)  # (N, k+1, 3)
    _, _, vt = np.linalg.svd(local, full_matrices=False)
    return vt[:, -1, :]


def _visibility_votes(
    pts: np.ndarray,
    normals: np.ndarray,
    n_views: int,
    gamma: float = 1.0,
    depth_test: tuple[float, float] | None = None,
) -> np.ndarray:
    """Votes (N,): views that see a point from the side of its normal, minus the others.

    ``depth_test`` ``(pixel, tolerance)``: a point counts as seen only where
    :func:`depth_visible` agrees with hidden-point removal (None: removal alone)."""
    centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    radius = float(np.linalg.norm(pts - centre, axis=1).max())
    eyes = centre + 3.0 * radius * fibonacci_directions(n_views)
    votes = np.zeros(len(pts))

    # Qhull releases the GIL: the views' hulls run on the map's worker threads (1.5x on
    # two). The votes are sums of ±1, exact in any order.
    def hull(eye: np.ndarray) -> np.ndarray:
        seen = visible_points(pts, eye, gamma)
        if depth_test is not None:
            seen &= depth_visible(pts, eye, *depth_test)
        return seen

    with contextlib.closing(threads.ordered(hull, eyes, threads.worker_count())) as hulls:
        for eye, seen in zip(eyes, hulls, strict=True):
            facing = np.einsum("ij,ij->i", normals[seen], eye - pts[seen])
            votes[seen] += np.sign(facing)
    return votes


def _tree_orientation(pts, normals, nbr, fixed) -> np.ndarray:
    """Orient the normals not ``fixed`` by propagation along a minimum spanning tree."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import (
        breadth_first_order,
        connected_components,
        minimum_spanning_tree,
    )

    n, k = nbr.shape[0], nbr.shape[1] - 1
    rows = np.repeat(np.arange(n), k)
    cols = nbr[:, 1:].reshape(-1)
    edge = pts[cols] - pts[rows]
    edge /= np.maximum(np.linalg.norm(edge, axis=1, keepdims=True), 1e-12)
    off_plane = 0.5 * (
        np.abs((edge * normals[rows]).sum(1)) + np.abs((edge * normals[cols]).sum(1))
    )
    w = 1.0 - np.abs((normals[rows] * normals[cols]).sum(1)) + off_plane + 1e-9
    graph = coo_matrix((w, (rows, cols)), shape=(n, n)).tocsr()
    graph = graph.maximum(graph.T)
    tree = minimum_spanning_tree(graph)
    tree = tree.maximum(tree.T)
    centroid = pts.mean(axis=0)
    _, comp = connected_components(tree, directed=False)
    for c in np.unique(comp):
        members = np.flatnonzero(comp == c)
        if fixed[members].any():
            seed = members[np.flatnonzero(fixed[members])[0]]
        else:
            seed = members[np.argmax(np.linalg.norm(pts[members] - centroid, axis=1))]
            if normals[seed] @ (pts[seed] - centroid) < 0:
                normals[seed] = -normals[seed]
        order, parent = breadth_first_order(tree, seed, directed=False, return_predecessors=True)
        for i in order[1:]:
            if not fixed[i] and normals[i] @ normals[parent[i]] < 0:
                normals[i] = -normals[i]
    return normals


def estimate_normals(
    points: np.ndarray,
    k: int = 16,
    *,
    n_views: int = NORMAL_VIEWS,
    gamma: float = NORMAL_GAMMA,
    noise: float | None = None,
    depth_test: bool = True,
    viewpoints: np.ndarray | None = None,
) -> np.ndarray:
    """Unit normals (N, 3) of a cloud, oriented outwards.

    Each normal is the smallest principal direction of the point's ``k`` nearest
    neighbours. Orientation: by visibility from ``n_views`` viewpoints (0: none), then
    from oriented neighbours, then along a minimum spanning tree (see the module notes).
    Visibility is hidden-point removal and (``depth_test``) a depth test with pixels of
    :data:`NORMAL_DEPTH_PIXEL` median spacings and a tolerance of
    :data:`NORMAL_DEPTH_TOLERANCE` × ``noise`` (the points' noise standard deviation;
    None: :func:`estimate_noise`).

    ``viewpoints`` ((3,) or (N, 3)): the sensor position each point was measured from.
    A measured point's outward normal faces its sensor, so the normals are turned
    towards it and the guessed viewpoints are not used; normals within
    :data:`GRAZING_COS` of the line of sight take their neighbours' orientation. This is
    what a partial view needs: seen from one side, an open shell is also seen whole from
    its hollow side, and the guessed viewpoints there outvote the true ones (single
    views of the generated benchmark, seeds 8-23: 28% of the normals inwards without,
    0.6% with; ``benchmarks/bench_normals_views.py``).

    Written here because no library of our runtime stack provides it (Open3D does, but
    is a benchmark dependency only).
    """
    from scipy.spatial import cKDTree

    pts = np.asarray(points, dtype=np.float64)
    k = min(k, len(pts) - 1)
    dist, nbr = cKDTree(pts).query(pts, k=k + 1)
    normals = _pca_normals(pts, nbr)
    if viewpoints is not None:
        sight = np.asarray(viewpoints, dtype=np.float64) - pts
        cos = np.einsum("ij,ij->i", normals, sight) / np.linalg.norm(sight, axis=1)
        sign = np.where(np.abs(cos) >= GRAZING_COS, np.sign(cos), 0.0)
    elif n_views > 0:
        test = None
        if depth_test:
            sigma = estimate_noise(pts, k) if noise is None else float(noise)
            spacing = float(np.median(dist[:, 1]))
            test = (NORMAL_DEPTH_PIXEL * spacing, NORMAL_DEPTH_TOLERANCE * sigma)
        votes = _visibility_votes(pts, normals, n_views, gamma, test)
        sign = np.where(np.abs(votes) >= 2, np.sign(votes), 0.0)
    else:
        sign = np.zeros(len(pts))
    normals[sign < 0] *= -1.0
    fixed = sign != 0
    if not fixed.all():
        normals = _tree_orientation(pts, normals, nbr, fixed)
    return _clear_majority(pts, normals, nbr)


def _clear_majority(pts: np.ndarray, normals: np.ndarray, nbr: np.ndarray) -> np.ndarray:
    """Flip the normals that a clear majority of their tangent-plane neighbours oppose.

    Neighbours are weighted by ``(1 − |ê·n|)⁴`` (``ê`` the unit edge), so those across a
    thin wall (along the normal) hardly count; a normal flips when the weighted agreement
    is below −½ of the total weight. This removes the isolated wrong votes of hidden-point
    removal that otherwise make bumps (the butter box: 7% of the vertices 2% of the
    diagonal away), without the wholesale flips a plain majority makes on thin walls.
    """
    nb = nbr[:, 1:]
    edge = pts[nb] - pts[:, None, :]
    edge /= np.maximum(np.linalg.norm(edge, axis=2, keepdims=True), 1e-12)
    weight = (1.0 - np.abs(np.einsum("ikj,ij->ik", edge, normals))) ** 4
    total = weight.sum(axis=1)
    for _ in range(5):
        agree = (weight * np.einsum("ij,ikj->ik", normals, normals[nb])).sum(axis=1)
        flip = agree < -0.5 * total
        if not flip.any():
            break
        normals[flip] *= -1.0
    return normals


def estimate_noise(points: np.ndarray, k: int = 16, *, normals: np.ndarray | None = None) -> float:
    """Standard deviation of the points' noise across the surface, from local plane fits.

    The median over points of ``√(λ_min / (k' − 5))``, with ``λ_min`` the smallest
    eigenvalue of the scatter matrix of the point's ``k' ≤ k + 1`` centred neighbours
    (itself included). A plane fit leaves ``k' − 3`` degrees of freedom, but the smallest
    principal direction is also the one that fits the noise best, so ``λ_min`` is biased
    low; ``k' − 5`` was calibrated on noisy planes (``tests/test_gpis_real.py``: 2% noise
    recovered within 10%). Curvature inflates it, and so do thin walls, whose two sides
    fall in one neighbourhood: with ``normals`` (oriented), only the neighbours whose
    normal is on the point's side (``nᵢ·nⱼ > 0``) count, and points with fewer than 8 of
    them are left out. Measured on the scanned objects (1 mm noise): red bowl 2.74 mm
    without normals, 1.19 mm with; ramekin 1.93 / 1.29 mm; butter box 1.08 / 1.04 mm.
    :class:`~gpmap3d.gpis.GPIS` does not pass normals: with the closer estimate (as the
    GP's noise and the offsets' wall tolerance) the tuning objects' meshes were slightly
    worse (mean accuracy, % of the diagonal: red bowl 0.231 → 0.240, ramekin 0.339 →
    0.351, soup can 0.333 → 0.335; boxes and bottle unchanged).
    """
    from scipy.spatial import cKDTree

    pts = np.asarray(points, dtype=np.float64)
    k = min(k, len(pts) - 1)
    _, nbr = cKDTree(pts).query(pts, k=k + 1)
    if normals is None:
        w = np.ones(nbr.shape)
    else:
        nrm = np.asarray(normals, dtype=np.float64)
        w = (np.einsum("ikj,ij->ik", nrm[nbr], nrm) > 0).astype(np.float64)
    count = w.sum(axis=1)
    local = pts[nbr]
    centre = (w[:, :, None] * local).sum(axis=1) / count[:, None]
    d = (local - centre[:, None, :]) * np.sqrt(w)[:, :, None]
    lam = np.linalg.eigvalsh(np.einsum("ikj,ikl->ijl", d, d))[:, 0]
    ok = count >= min(8, k + 1)
    dof = np.maximum(count[ok] - 5.0, 1.0)
    return float(np.median(np.sqrt(np.maximum(lam[ok], 0.0) / dof)))
