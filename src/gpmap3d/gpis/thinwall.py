"""Normal offsets that never cross a wall (issue 16, item 2).

The "normals" topology (:mod:`~gpmap3d.gpis.preprocess`) puts a point ``d`` outside and
one ``d`` inside every surface point, with targets ∓d. With one ``d`` for the whole object
(0.1 of its radius), the inner offset of a point on a cup's or a bowl's wall lands beyond
the wall's other side, in the air, with a target that says "inside": the fit closes the
cavity (a blob). Here each point's offsets are bounded by half the distance to the
nearest point whose normal is opposite (``nᵢ·nⱼ < cos_opposite``) on that side:
``d_in = min(d, ½ min |pⱼ − pᵢ|)`` over such ``j`` behind the point (``(pⱼ − pᵢ)·nᵢ < 0``),
``d_out`` the same in front of it (the far wall of a narrow cavity). The offset points
then stay in the half of the wall (or cavity) that belongs to their own surface.
"""

from __future__ import annotations

import numpy as np

__all__ = ["wall_offsets"]


def wall_offsets(
    points: np.ndarray,
    normals: np.ndarray,
    offset: float,
    *,
    cos_opposite: float = -0.5,
) -> tuple[np.ndarray, np.ndarray]:
    """Outer and inner offset (N,) of each point, at most ``offset``.

    Parameters
    ----------
    points : (N, 3) array
    normals : (N, 3) array
        Unit normals, outwards.
    offset : float
        The largest offset (same units as ``points``).
    cos_opposite : float
        Two normals are opposite when their dot product is below this.

    Returns
    -------
    d_out, d_in : (N,) float64
        Offsets along ``+n`` and ``−n``, in ``(0, offset]``.
    """
    from scipy.spatial import cKDTree

    pts = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    d_out = np.full(len(pts), float(offset))
    d_in = np.full(len(pts), float(offset))
    # Only points closer than 2 × offset can bound an offset.
    pairs = cKDTree(pts).query_pairs(2.0 * offset, output_type="ndarray")
    if len(pairs) == 0:
        return d_out, d_in
    i, j = np.concatenate([pairs[:, 0], pairs[:, 1]]), np.concatenate([pairs[:, 1], pairs[:, 0]])
    opposite = np.einsum("ij,ij->i", nrm[i], nrm[j]) < cos_opposite
    i, j = i[opposite], j[opposite]
    delta = pts[j] - pts[i]
    half = 0.5 * np.linalg.norm(delta, axis=1)
    ahead = np.einsum("ij,ij->i", delta, nrm[i]) > 0
    np.minimum.at(d_out, i[ahead], half[ahead])
    np.minimum.at(d_in, i[~ahead], half[~ahead])
    return d_out, d_in
