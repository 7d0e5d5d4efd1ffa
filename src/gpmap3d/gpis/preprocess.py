"""Pre-processing of object point clouds for GPIS (Gandler 2017, Sec. 3.2.1).

Two steps, in the order :meth:`gpmap3d.gpis.GPIS.fit` runs them:

1. :func:`check_object` validates the points, normals, sensor labels and interior
   points (cheap; before any work);
2. :func:`training_set` centres the cloud on its bounding-box centre and scales it into
   the unit ball (the transform is recorded and undone on every output), estimates
   normals where needed and adds the "topology" points that give the implicit function
   an inside and an outside.

Sign convention: **positive inside**, as :class:`gpmap3d.GPMap` and
:class:`gpmap3d.types.Prediction`: f > 0 inside, f = 0 on the surface, f < 0 outside
(the thesis's Eq. 2.14 has the opposite sign; the GP is linear in its targets, so the
flip changes nothing but the sign of the mean).

Topology modes (combine with ``+``):

``centre``   target +1 at the centre (right for star-shaped objects)
``interior`` target +1 at user-given interior points
``sphere``   target −1 on an enclosing sphere of radius ``sphere_radius`` (normalised units)
``normals``  points offset by up to ±``normal_offset`` along the normals, targets
             ∓offset (outside negative), with the noise of the point they come from (right
             for any shape, cavities included; fixes the slope of the function at the
             surface); each offset reaches at most a quarter of the way to the medial
             axis on that side (shrinking balls), so it never crosses a thin wall
             (:mod:`~gpmap3d.gpis.thinwall`)
``auto``     ``normals+sphere``, with normals estimated from the cloud
             (:func:`estimate_normals`) when none are given

Without normal offsets the fit tends to cross zero with a flat slope (targets are 0
on the surface and ±1 far from it), which the likelihood rewards with tiny noise and
which marching cubes then places poorly; measured on a noisy unit sphere, Chamfer-L1
0.015 (centre+sphere) against 0.0016 (normals+sphere).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from .._validation import as_points
from ..exceptions import InputError
from .grid import CELLS_PER_SIDE
from .normals import estimate_noise, estimate_normals
from .thinwall import mesh_cell_factor, wall_offsets

#: Points nearer than this many noise standard deviations to a point's tangent plane are
#: its own surface, not a wall behind it (:func:`~gpmap3d.gpis.thinwall.wall_offsets`).
WALL_TOLERANCE_NOISE = 2.0

__all__ = [
    "Normalisation",
    "ObjectInput",
    "TrainingSet",
    "check_cloud",
    "check_object",
    "check_viewpoints",
    "count_training_inputs",
    "estimate_normals",
    "fibonacci_sphere",
    "parse_topology",
    "topology_points",
    "training_set",
]

MODES = ("centre", "interior", "sphere", "normals")


@dataclasses.dataclass(frozen=True)
class Normalisation:
    """``u = (x - centre) / scale``: the cloud in the unit ball."""

    centre: np.ndarray
    scale: float

    @classmethod
    def of(cls, points: np.ndarray) -> Normalisation:
        centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
        scale = float(np.linalg.norm(points - centre, axis=1).max())
        return cls(centre, scale)

    def forward(self, x: np.ndarray) -> np.ndarray:
        return (np.asarray(x, dtype=np.float64) - self.centre) / self.scale

    def inverse(self, u: np.ndarray) -> np.ndarray:
        return np.asarray(u) * self.scale + self.centre


def check_cloud(points, *, min_points: int = 4) -> np.ndarray:
    """Validate an object cloud (N, 3): finite, enough points, not identical, not coplanar.

    Raises
    ------
    InputError
        Naming the problem, before any work.
    """
    pts = as_points(points, "points")
    if len(pts) < min_points:
        raise InputError(f"an object needs at least {min_points} points, got {len(pts)}")
    spread = pts - pts.mean(axis=0)
    sv = np.linalg.svd(spread, compute_uv=False)
    if sv[0] <= 1e-12 * max(1.0, float(np.abs(pts).max())):
        raise InputError("all points are identical: there is no surface to reconstruct")
    if sv[2] <= 1e-6 * sv[0]:
        raise InputError(
            "the points are coplanar (or collinear): a surface enclosing a volume cannot be "
            f"inferred (singular values of the centred cloud: {sv.tolist()})"
        )
    return pts


def fibonacci_sphere(n: int, radius: float) -> np.ndarray:
    """``n`` nearly uniform points (n, 3) on a sphere."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = np.pi * (1 + 5**0.5) * i
    return radius * np.stack(
        [np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1
    )


def parse_topology(mode: str, has_normals: bool, has_interior: bool) -> tuple[str, ...]:
    """The list of topology modes a spec asks for."""
    if mode == "auto":
        parts = ["normals", "sphere"]
        if has_interior:
            parts.append("interior")
        return tuple(parts)
    parts = tuple(p.strip() for p in str(mode).split("+") if p.strip())
    bad = [p for p in parts if p not in MODES]
    if bad or not parts:
        raise InputError(f"unknown topology {mode!r}; combine {list(MODES)} with '+', or 'auto'")
    if "normals" in parts and not has_normals:
        raise InputError("topology 'normals' needs normals: pass normals= to fit()")
    if "interior" in parts and not has_interior:
        raise InputError("topology 'interior' needs interior points: pass interior= to fit()")
    return parts


def topology_points(
    u: np.ndarray,
    normals: np.ndarray | None,
    modes: tuple[str, ...],
    *,
    sphere_radius: float = 2.0,
    n_sphere: int = 64,
    normal_offset: float = 0.05,
    interior: np.ndarray | None = None,
    noise: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Extra inputs (K, 3), targets (K,) (positive inside) and sources (K,), normalised.

    ``sources[k]`` is the index of the surface point an offset point was made from
    (it shares that point's noise: it inherits its position error), or −1 for the
    centre, interior and sphere points (which get the fixed topology noise). ``noise`` is
    the points' noise standard deviation (normalised), for the wall test of the offsets.
    """
    xs, ys, src = [], [], []
    if "centre" in modes:
        xs.append(np.zeros((1, 3)))
        ys.append(np.array([1.0]))
        src.append(np.array([-1]))
    if "interior" in modes:
        xs.append(interior)
        ys.append(np.full(len(interior), 1.0))
        src.append(np.full(len(interior), -1))
    if "sphere" in modes:
        xs.append(fibonacci_sphere(n_sphere, sphere_radius))
        ys.append(np.full(n_sphere, -1.0))
        src.append(np.full(n_sphere, -1))
    if "normals" in modes:
        # Per point, a quarter of the way to the medial axis at most (never across a wall).
        tol = WALL_TOLERANCE_NOISE * noise
        d_out, d_in = wall_offsets(u, normals, normal_offset, tolerance=tol)
        xs += [u + d_out[:, None] * normals, u - d_in[:, None] * normals]
        ys += [-d_out, d_in]  # outside < 0
        src += [np.arange(len(u)), np.arange(len(u))]
    return np.concatenate(xs), np.concatenate(ys), np.concatenate(src).astype(np.int64)


@dataclasses.dataclass(frozen=True)
class ObjectInput:
    """A validated object, in input units (the output of :func:`check_object`).

    Attributes
    ----------
    points : (N, 3) float64
        Surface points.
    normals : (N, 3) float64 or None
        Unit normals, outwards.
    group : (N,) int64
        Index into ``labels`` of each point's sensor.
    labels : list of str
        Sensor labels, sorted (``["points"]`` when none were given).
    interior : (K, 3) float64 or None
        Points known to be inside.
    viewpoints : (N, 3) float64 or None
        The sensor position each point was measured from.
    """

    points: np.ndarray
    normals: np.ndarray | None
    group: np.ndarray
    labels: list[str]
    interior: np.ndarray | None
    viewpoints: np.ndarray | None = None


def check_object(
    points, normals=None, *, labels: Sequence | None = None, interior=None, viewpoints=None
) -> ObjectInput:
    """Validate the inputs of :meth:`GPIS.fit <gpmap3d.gpis.GPIS.fit>`; normalise the normals.

    Raises
    ------
    InputError
        Naming the argument and the problem (see :func:`check_cloud`; normals of another
        shape or of zero length; labels of another length; viewpoints of another shape,
        not finite, at a point, or given with normals).
    """
    pts = check_cloud(points)
    n = len(pts)
    nrm = None
    if normals is not None:
        nrm = as_points(normals, "normals")
        if nrm.shape != pts.shape:
            raise InputError(f"`normals` must have shape {pts.shape}, got {nrm.shape}")
        length = np.linalg.norm(nrm, axis=1)
        if np.any(length == 0):
            raise InputError(f"normal {int(np.flatnonzero(length == 0)[0])} has zero length")
        nrm = nrm / length[:, None]
    if labels is None:
        names, group = ["points"], np.zeros(n, dtype=np.int64)
    else:
        lab = np.asarray(labels)
        if lab.shape != (n,):
            raise InputError(f"`labels` must have shape ({n},), got {lab.shape}")
        values, group = np.unique(lab, return_inverse=True)
        names, group = [str(v) for v in values], np.asarray(group, dtype=np.int64).reshape(-1)
    inner = None if interior is None else as_points(interior, "interior")
    return ObjectInput(pts, nrm, group, names, inner, check_viewpoints(viewpoints, pts, nrm))


def check_viewpoints(viewpoints, pts: np.ndarray, normals: np.ndarray | None) -> np.ndarray | None:
    """The sensor position of every point (N, 3), from one (3,) or one per point (N, 3)."""
    if viewpoints is None:
        return None
    if normals is not None:
        raise InputError("give normals or viewpoints, not both (viewpoints orient estimated ones)")
    vp = np.asarray(viewpoints, dtype=np.float64)
    if vp.shape == (3,):
        vp = np.broadcast_to(vp, pts.shape)
    if vp.shape != pts.shape:
        raise InputError(f"`viewpoints` must have shape (3,) or {pts.shape}, got {vp.shape}")
    if not np.isfinite(vp).all():
        raise InputError("`viewpoints` must be finite")
    dist = np.linalg.norm(pts - vp, axis=1)
    at = dist <= 1e-9 * max(1.0, float(np.ptp(pts, axis=0).max()))
    if at.any():
        raise InputError(f"point {int(np.flatnonzero(at)[0])} is at its viewpoint (the sensor)")
    return np.array(vp)


def count_training_inputs(
    n: int, modes: tuple[str, ...], *, n_sphere: int, n_interior: int = 0
) -> int:
    """Training inputs of :func:`training_set` for ``n`` points, without building them."""
    return (
        n
        + ("centre" in modes)
        + n_interior * ("interior" in modes)
        + n_sphere * ("sphere" in modes)
        + 2 * n * ("normals" in modes)
    )


@dataclasses.dataclass(frozen=True)
class TrainingSet:
    """The regression problem of one object, normalised (output of :func:`training_set`).

    Attributes
    ----------
    X : (T, 3) float64
        Inputs: the ``n_points`` surface points first, then the topology points.
    y : (T,) float64
        Targets, positive inside (0 on the surface).
    group : (T,) int64
        Noise group of each input: ``0 .. len(labels) - 1`` a sensor label (offset points
        share the label of their surface point), ``len(labels)`` the fixed topology noise.
    labels : list of str
    n_points : int
    normalisation : Normalisation
    modes : tuple of str
        Topology modes used.
    normals_estimated : bool
        Whether the normal offsets come from :func:`estimate_normals`.
    noise : float
        Noise standard deviation of the points measured by local plane fits
        (:func:`~gpmap3d.gpis.normals.estimate_noise`), normalised units.
    cell_factor : float
        The mesh cell, as a factor of the default one: below 1 for walls thinner than it
        (:func:`~gpmap3d.gpis.thinwall.mesh_cell_factor`; 1 without normals).
    """

    X: np.ndarray
    y: np.ndarray
    group: np.ndarray
    labels: list[str]
    n_points: int
    normalisation: Normalisation
    modes: tuple[str, ...]
    normals_estimated: bool
    noise: float = 0.0
    cell_factor: float = 1.0


def training_set(
    obj: ObjectInput,
    modes: tuple[str, ...],
    *,
    sphere_radius: float,
    n_sphere: int,
    normal_offset: float,
) -> TrainingSet:
    """Normalise an object into the unit ball and add its topology points.

    Normals are estimated (on the normalised cloud) when ``modes`` has ``normals`` and
    the object has none.
    """
    norm = Normalisation.of(obj.points)
    u = norm.forward(obj.points)
    estimated = "normals" in modes and obj.normals is None
    noise = estimate_noise(u)
    vp = None if obj.viewpoints is None else norm.forward(obj.viewpoints)
    nrm = estimate_normals(u, noise=noise, viewpoints=vp) if estimated else obj.normals
    cell = float(np.ptp(u, axis=0).max()) / CELLS_PER_SIDE
    # The wall test's tolerance: the noise on one side of a wall (plane fits of the
    # same-side neighbours), which both faces of a thin wall do not inflate.
    factor = 1.0
    if nrm is not None:
        side = estimate_noise(u, normals=nrm)
        factor = mesh_cell_factor(u, nrm, cell, tolerance=WALL_TOLERANCE_NOISE * side)
    inner = None if obj.interior is None else norm.forward(obj.interior)
    Xt, yt, src = topology_points(
        u,
        nrm,
        modes,
        sphere_radius=sphere_radius,
        n_sphere=n_sphere,
        normal_offset=normal_offset,
        interior=inner,
        noise=noise,
    )
    fixed = len(obj.labels)
    group = np.concatenate([obj.group, np.where(src >= 0, obj.group[np.maximum(src, 0)], fixed)])
    return TrainingSet(
        X=np.concatenate([u, Xt]),
        y=np.concatenate([np.zeros(len(u)), yt]),
        group=group,
        labels=obj.labels,
        n_points=len(u),
        normalisation=norm,
        modes=modes,
        normals_estimated=estimated,
        noise=noise,
        cell_factor=factor,
    )
