"""Normal offsets that never cross a wall, nor reach the middle of one (issue 16, item 2).

The "normals" topology (:mod:`~gpmap3d.gpis.preprocess`) puts a point ``d`` outside and
one ``d`` inside every surface point, with targets ∓d: the signed distance there, *if*
the surface point is the nearest one. With one ``d`` for the whole object (0.1 of its
radius) that fails in three ways, measured on the scanned objects of
``benchmarks/bench_gpis_real.py`` (3,000 points, 1 mm noise, true signed distance of
every offset point by winding number):

1. through a thin wall, the inner offset lands in the air beyond it with a target that
   says "inside" (a blob);
2. near an edge or a rim the nearest surface is another face, closer than ``d``: the
   target overstates the depth (by construction never understates it);
3. at the middle of a wall (its medial axis) the distance is a ridge: noise of the
   point moves the offset point off the ridge, where the distance is only smaller.

(2) and (3) bias every inner target upwards (red bowl +1.0 mm, ramekin +0.9 mm, butter
box +0.6 mm on average) and the fit inflates: the mesh lay about 1 mm outside the red
bowl's and the mug's walls.

So each offset is bounded by the **shrinking ball** (Ma, Bae & Schaefer 2012): the ball
tangent to the surface at the point, on that side, with no other point inside, has
radius ``t = min |pⱼ − pᵢ|² / (2 |(pⱼ − pᵢ)·nᵢ|)`` over the points ``j`` on that side
(its centre lies on the medial axis). Points within ``tolerance`` of the tangent plane
are the same surface seen through noise and do not bound it; a point with an opposite
normal (``nᵢ·nⱼ < cos_opposite``) always does, at half its distance, so that a wall
thinner than the noise still bounds. The offset is then ``min(d, fraction × t)``: the
offset point stays in the part of the wall (or of the cavity) nearest to its own surface
point, away from the ridge.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "CELL_FACTORS",
    "CELL_FACTOR_POINTS",
    "DENSE_MAX",
    "THIN_WALL_SHARE",
    "WALL_FRACTION",
    "mesh_cell_factor",
    "wall_offsets",
]

#: Clouds up to this many points test every pair; larger ones their neighbours (k-d tree).
DENSE_MAX = 20_000

#: Offsets reach at most this fraction of the way to the medial axis. Chosen on the six
#: tuning objects of ``benchmarks/bench_gpis_real.py`` (3,000 points, 1 mm noise), mean
#: accuracy in % of the diagonal with the fraction 1 / 0.75 / 0.5 / 0.35 / 0.25: red bowl
#: 0.46 / 0.32 / 0.23 / 0.21 / 0.21, ramekin 0.57 / 0.45 / 0.38 / 0.34 / 0.33, soup can
#: 0.42 / 0.37 / 0.35 / 0.34 / 0.33 (milk carton 0.236 at 0.35, 0.232 at 0.25); the mean
#: error of the inner targets against the true signed distance fell from +0.9-1.1 mm
#: (fraction 1) to +0.1-0.3 mm (0.5) on the open objects. Those runs bounded the balls by
#: the neighbours within 2 × offset; with the exact bound (here) at 0.25: red bowl 0.23,
#: ramekin 0.34, can 0.33, milk 0.24, butter 0.25, ketchup 0.18.
WALL_FRACTION = 0.25


def wall_offsets(
    points: np.ndarray,
    normals: np.ndarray,
    offset: float,
    *,
    tolerance: float = 0.0,
    fraction: float = WALL_FRACTION,
    cos_opposite: float = -0.5,
    block: int = 1024,
) -> tuple[np.ndarray, np.ndarray]:
    """Outer and inner offset (N,) of each point, at most ``offset``.

    Parameters
    ----------
    points : (N, 3) array
    normals : (N, 3) array
        Unit normals, outwards.
    offset : float
        The largest offset (same units as ``points``).
    tolerance : float
        Points closer than this to a point's tangent plane (and without an opposite
        normal) do not bound its offsets: about twice the noise standard deviation.
    fraction : float
        Offsets are at most this fraction of the shrinking-ball radius, in (0, 1].
    cos_opposite : float
        Two normals are opposite when their dot product is below this.
    block : int
        Points handled at a time (memory: ``block × N`` pairs, or their neighbours
        within ``2 × offset / fraction`` for clouds over :data:`DENSE_MAX` points).

    Returns
    -------
    d_out, d_in : (N,) float64
        Offsets along ``+n`` and ``−n``, in ``(0, offset]``.
    """
    pts = np.ascontiguousarray(points, dtype=np.float64)
    nrm = np.ascontiguousarray(normals, dtype=np.float64)
    d_out = np.full(len(pts), float(offset))
    d_in = np.full(len(pts), float(offset))
    # A ball of radius t ≤ offset / fraction tangent at p lies within 2t of p.
    reach = 2.0 * offset / fraction
    tree = None
    if len(pts) > DENSE_MAX:
        from scipy.spatial import cKDTree

        tree = cKDTree(pts)
    for s in range(0, len(pts), block):
        rows = np.arange(s, min(s + block, len(pts)))
        cols = None  # every other point
        if tree is not None:  # the neighbours within reach, padded with the row itself (ignored)
            near = tree.query_ball_point(pts[rows], reach)
            width = max(len(v) for v in near)
            cols = np.tile(rows[:, None], (1, width))
            for k, v in enumerate(near):
                cols[k, : len(v)] = v
        out, inn = _bounds(pts, nrm, rows, cols, tolerance, cos_opposite)
        d_out[rows] = np.minimum(d_out[rows], fraction * out)
        d_in[rows] = np.minimum(d_in[rows], fraction * inn)
    return d_out, d_in


def _bounds(pts, nrm, rows, cols, tolerance, cos_opposite) -> tuple[np.ndarray, np.ndarray]:
    """Shrinking-ball radius (R,) of each row's point on its outer and inner side.

    ``cols`` (R, K) are the candidate points of each row; None means every point (then
    the distances, heights and normal products are matrix products).
    """
    p, n = pts[rows], nrm[rows]
    if cols is None:
        r2 = np.maximum((p * p).sum(1)[:, None] + (pts * pts).sum(1)[None, :] - 2 * p @ pts.T, 0)
        a = n @ pts.T - (p * n).sum(1)[:, None]  # height above the tangent plane
        cos = n @ nrm.T
        other = np.ones(r2.shape, dtype=bool)
        other[np.arange(len(rows)), rows] = False
    else:
        delta = pts[cols] - p[:, None, :]  # (R, K, 3)
        r2 = np.einsum("rkj,rkj->rk", delta, delta)
        a = np.einsum("rkj,rj->rk", delta, n)
        cos = np.einsum("rkj,rj->rk", nrm[cols], n)
        other = cols != rows[:, None]
    opposite = cos < cos_opposite
    # |δ|² / (2|a|) ≥ |δ| / 2: an opposite point bounds at half its distance.
    with np.errstate(divide="ignore", invalid="ignore"):
        ball = np.where(opposite, 0.5 * np.sqrt(r2), r2 / (2.0 * np.abs(a)))
    ahead = other & ((a > tolerance) | (opposite & (a > 0)))
    behind = other & ((a < -tolerance) | (opposite & (a <= 0)))
    return (
        np.where(ahead, ball, np.inf).min(axis=1),
        np.where(behind, ball, np.inf).min(axis=1),
    )


#: Marching cubes sees a wall only where the field changes sign between two lattice
#: nodes, so a wall thinner than a cell leaves holes. An object's walls count as thinner
#: than a cell ``c`` when more than this share of its points lie on a wall thinner than
#: ``c`` (:func:`mesh_cell_factor`). Measured on the 15 objects of
#: ``benchmarks/bench_gpis_real.py`` (3,000 points, 1 mm noise, estimated normals) at the
#: default cell: 0 to 0.14 on the closed objects, the ramekin and the mug; the red bowl
#: 0.42; the plate 0.89 and the frypan 0.94. The thickness is a minimum over noisy
#: distances and reads low: the red bowl's walls are 4.4-9.7 mm (true mesh, 5th to 95th
#: percentile) under a 2.7 mm cell. The frypan's (2.5 mm at the median) lie under a
#: 5.6 mm cell, the plate's (4.7 mm) under 4.3 mm. Since the GP's smoothing makes a
#: noisy wall's positive part thinner than the wall, the low reading errs the right way.
#: The red bowl is left at its cell on purpose: half the cell gave it 0.223 → 0.205% of
#: the diagonal in accuracy, but 9.7 s instead of 3.2 s. The ramekin gained nothing at
#: any finer cell.
THIN_WALL_SHARE = 0.5

#: Cell sizes :func:`mesh_cell_factor` tries, as factors of the default cell, coarsest
#: first. The finest bounds the meshing time: half the cell is about 4 × the surface
#: cells.
CELL_FACTORS = (1.0, 0.7, 0.5)

#: Points :func:`mesh_cell_factor` looks at (a seeded subsample of larger clouds).
CELL_FACTOR_POINTS = 5000


def mesh_cell_factor(
    points: np.ndarray,
    normals: np.ndarray,
    cell: float,
    *,
    share: float = THIN_WALL_SHARE,
    factors: tuple[float, ...] = CELL_FACTORS,
    cos_opposite: float = -0.5,
    tolerance: float = 0.0,
    seed: int = 0,
) -> float:
    """The largest of ``factors`` whose cell ``f × cell`` the object's walls are not
    thinner than; the last factor when every one is.

    A point's wall thickness is its smallest distance, along the mean of the two normals,
    to a point with an opposite normal within three default cells (the point spacing
    does not enter, as long as it is below that), leaving out distances up to
    ``tolerance``: those are one sheet whose normals' orientation flipped, as on partial
    views. The walls are thinner than a cell when more than ``share`` of the points have
    a thickness below it.

    Parameters
    ----------
    points : (N, 3) array
    normals : (N, 3) array
        Unit normals, oriented (a wall's two faces point apart).
    cell : float
        The default mesh cell, same units as ``points``.
    share : float
        :data:`THIN_WALL_SHARE`.
    factors : tuple of float
        Decreasing cell factors to try, at most 1.
    cos_opposite : float
        Two normals are opposite when their dot product is below this.
    tolerance : float
        Smallest distance across a wall (about twice the noise on one side of it).
    seed : int
        Seeds the subsample of clouds over :data:`CELL_FACTOR_POINTS` points.

    Returns
    -------
    float
    """
    from scipy.spatial import cKDTree

    pts = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    if len(pts) > CELL_FACTOR_POINTS:
        keep = np.random.default_rng(seed).choice(len(pts), CELL_FACTOR_POINTS, replace=False)
        pts, nrm = pts[keep], nrm[keep]
    i, j = cKDTree(pts).query_pairs(3.0 * cell, output_type="ndarray").T
    opposite = np.einsum("ij,ij->i", nrm[i], nrm[j]) < cos_opposite
    i, j = i[opposite], j[opposite]
    across = np.abs(np.einsum("ij,ij->i", pts[j] - pts[i], 0.5 * (nrm[i] - nrm[j])))
    wall = across > tolerance
    i, j, across = i[wall], j[wall], across[wall]
    thickness = np.full(len(pts), np.inf)
    np.minimum.at(thickness, i, across)
    np.minimum.at(thickness, j, across)
    for f in factors:
        if np.mean(thickness < f * cell) <= share:
            return float(f)
    return float(factors[-1])
