"""Depth views of a mesh: a small ray caster, for partial-view GPIS studies and tests.

A robot sees an object from one side (or a few): :func:`depth_view` renders the points a
pinhole depth camera at ``eye`` looking at ``target`` would measure on a mesh, by casting
one ray per pixel (:func:`cast_rays`, Möller–Trumbore against every triangle, vectorised
in NumPy and chunked). Written here because trimesh's ray module needs ``rtree`` or
Embree, which the stack does not have, and libigl casts one ray per call. Fit such a
view with its camera, ``GPIS().fit(points, viewpoints=eye)``: the normals then face it.
"""

from __future__ import annotations

import numpy as np

from .._validation import as_points, check_int, check_positive
from ..exceptions import InputError

__all__ = ["cast_rays", "depth_view", "view_eyes"]


def cast_rays(
    vertices, faces, origins, directions, *, chunk: int = 2_000_000
) -> tuple[np.ndarray, np.ndarray]:
    """First hit of each ray on a mesh.

    Parameters
    ----------
    vertices : (V, 3) array
    faces : (F, 3) int array
    origins : (R, 3) array
    directions : (R, 3) array
        Need not be unit length; the distance is in units of its length.
    chunk : int
        Ray-triangle pairs per NumPy batch (memory).

    Returns
    -------
    t : (R,) float64
        Ray parameter of the first hit (``origin + t · direction``), ``inf`` if none.
    face : (R,) int64
        Index of the face hit, −1 if none.
    """
    V = as_points(vertices, "vertices")
    F = np.asarray(faces, dtype=np.int64)
    org = as_points(origins, "origins")
    D = as_points(directions, "directions")
    if org.shape != D.shape:
        raise InputError(f"origins {org.shape} and directions {D.shape} differ in shape")
    v0 = V[F[:, 0]]
    e1, e2 = V[F[:, 1]] - v0, V[F[:, 2]] - v0
    t_best = np.full(len(org), np.inf)
    f_best = np.full(len(org), -1, dtype=np.int64)
    step = max(1, chunk // max(1, len(F)))
    eps = 1e-12
    for i in range(0, len(org), step):
        o, d = org[i : i + step, None, :], D[i : i + step, None, :]  # (r, 1, 3)
        p = np.cross(d, e2[None])  # (r, F, 3)
        det = np.einsum("fk,rfk->rf", e1, p)
        ok = np.abs(det) > eps
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = o - v0[None]
        u = np.einsum("rfk,rfk->rf", s, p) * inv
        q = np.cross(s, e1[None])
        v = np.einsum("rk,rfk->rf", d[:, 0], q) * inv
        t = np.einsum("fk,rfk->rf", e2, q) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)
        t = np.where(hit, t, np.inf)
        j = np.argmin(t, axis=1)
        tj = t[np.arange(len(t)), j]
        t_best[i : i + step] = tj
        f_best[i : i + step] = np.where(np.isfinite(tj), j, -1)
    return t_best, f_best


def view_eyes(centre, distance: float, n: int, *, elevation: float = 0.5) -> np.ndarray:
    """``n`` camera positions (n, 3) on a circle around ``centre``, ``distance`` away.

    Azimuths are evenly spread (the first along +x); ``elevation`` is the angle above the
    x-y plane, radians.
    """
    c = np.asarray(centre, dtype=np.float64).reshape(3)
    az = 2 * np.pi * np.arange(n) / max(n, 1)
    d = np.stack(
        [
            np.cos(az) * np.cos(elevation),
            np.sin(az) * np.cos(elevation),
            np.full(n, np.sin(elevation)),
        ],
        axis=1,
    )
    return c + distance * d


def depth_view(
    vertices,
    faces,
    eye,
    target,
    *,
    pixels: int = 64,
    fov_deg: float = 40.0,
    noise: float = 0.0,
    seed: int = 0,
) -> np.ndarray:
    """The points (K, 3) a pinhole depth camera at ``eye`` looking at ``target`` measures.

    Parameters
    ----------
    vertices, faces : arrays
        The mesh (input units).
    eye, target : (3,) arrays
    pixels : int
        Image side (``pixels × pixels`` rays).
    fov_deg : float
        Field of view, degrees.
    noise : float
        Standard deviation of Gaussian noise added along each ray (depth noise), input
        units.
    seed : int

    Returns
    -------
    (K, 3) float64
        Hits of the rays that meet the mesh.
    """
    pixels = check_int(pixels, "pixels", minimum=2)
    check_positive(fov_deg, "fov_deg")
    eye = np.asarray(eye, dtype=np.float64).reshape(3)
    fwd = np.asarray(target, dtype=np.float64).reshape(3) - eye
    fwd /= np.linalg.norm(fwd)
    up = np.array([0.0, 0.0, 1.0]) if abs(fwd[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    right = np.cross(fwd, up)
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    half = np.tan(np.radians(fov_deg) / 2)
    s = np.linspace(-half, half, pixels)
    a, b = np.meshgrid(s, s, indexing="ij")
    d = fwd + a.reshape(-1, 1) * right + b.reshape(-1, 1) * up
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t, _ = cast_rays(vertices, faces, np.broadcast_to(eye, d.shape), d)
    hit = np.isfinite(t)
    depth = t[hit]
    if noise > 0:
        depth = depth + noise * np.random.default_rng(seed).normal(size=depth.shape)
    return eye + depth[:, None] * d[hit]
