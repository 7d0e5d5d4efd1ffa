"""A generated clustering benchmark: boxes, cylinders and ellipsoids of varied proportions.

:func:`benchmark_objects` gives the clean meshes. :func:`benchmark_scans` turns each into
what a sensor gives, with seeded, per-object conditions: a point count of 800, 1,500 or
3,000, Gaussian noise of 0.25-1% of the diagonal, and either the whole surface or only
what one to three depth views see (every class here is convex, so a point is seen from a
distant camera exactly when its face looks towards it). :func:`scan_mesh` gives the mesh
path's counterpart: the same surface at a random resolution with noisy vertices.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..exceptions import InputError

__all__ = ["CLASSES", "ScanCondition", "benchmark_objects", "benchmark_scans", "scan_mesh"]

CLASSES = ("box", "cylinder", "ellipsoid")
#: Distance of a partial view's camera from the object's centre, in diagonals (far: the
#: visibility model is a distant camera's).
CAMERA_DISTANCE = 100.0


def _ellipsoid(axes: np.ndarray, subdivisions: int = 4):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    m.vertices = m.vertices * axes
    return m


def benchmark_objects(n_per_class: int = 4, seed: int = 0) -> list[tuple[str, str, object]]:
    """``[(name, class, trimesh.Trimesh), ...]`` with 3 × ``n_per_class`` objects.

    Boxes have side ratios in [1, 2.5]; cylinders height / diameter in [0.8, 2.5];
    ellipsoids axis ratios in [1, 1.6] (the first of each class a sphere-like shape).
    Sizes vary by a random factor in [0.5, 2] (the features are scale-normalised).
    """
    import trimesh

    rng = np.random.default_rng(seed)
    out = []
    for i in range(n_per_class):
        size = rng.uniform(0.5, 2.0)
        ext = np.array([1.0, rng.uniform(1.0, 2.5), rng.uniform(1.0, 2.5)]) * size
        out.append((f"box{i}", "box", trimesh.creation.box(extents=rng.permutation(ext))))
    for i in range(n_per_class):
        size = rng.uniform(0.5, 2.0)
        r = 0.5 * size
        h = rng.uniform(0.8, 2.5) * 2 * r
        out.append(
            (f"cylinder{i}", "cylinder", trimesh.creation.cylinder(radius=r, height=h, sections=96))
        )
    for i in range(n_per_class):
        size = rng.uniform(0.5, 2.0)
        axes = (
            np.array([1.0, 1.0, 1.0])
            if i == 0
            else np.array([1.0, rng.uniform(1, 1.6), rng.uniform(1, 1.6)])
        )
        out.append((f"ellipsoid{i}", "ellipsoid", _ellipsoid(size * axes)))
    return out


@dataclasses.dataclass(frozen=True)
class ScanCondition:
    """How one object is scanned: points, noise (% of the diagonal), views (0: all round)."""

    n_points: int
    noise_pct: float
    views: int

    @property
    def label(self) -> str:
        seen = "full" if self.views == 0 else f"{self.views}view"
        return f"{seen}-{self.n_points}pt-{self.noise_pct:g}%"


def draw_condition(rng: np.random.Generator) -> ScanCondition:
    """A random scan condition (seeded by ``rng``)."""
    return ScanCondition(
        n_points=int(rng.choice([800, 1500, 3000])),
        noise_pct=float(rng.choice([0.25, 0.5, 1.0])),
        views=int(rng.choice([0, 1, 2, 3])),
    )


def _directions(k: int, rng: np.random.Generator) -> np.ndarray:
    """k unit view directions (towards the camera), seeded, from above the equator."""
    d = rng.normal(size=(k, 3))
    d[:, 2] = np.abs(d[:, 2]) + 0.3
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def scan_points(mesh, cond: ScanCondition, seed: int = 0, *, viewpoints: bool = False):
    """(n, 3) noisy samples of a convex ``mesh`` as scanned under ``cond``.

    With ``cond.views`` > 0, surface samples are kept where their face looks towards at
    least one of that many seeded view directions (exact visibility for a convex object
    and a distant camera); ``cond.n_points`` of the visible ones are returned. With
    ``viewpoints``, also the camera of each point (n, 3): the first view that sees it,
    :data:`CAMERA_DISTANCE` diagonals from the centre along its direction (None when
    the scan is all round, which has no one camera).
    """
    import trimesh

    if cond.n_points < 4 or cond.noise_pct < 0 or cond.views < 0:
        raise InputError(f"invalid scan condition {cond}")
    rng = np.random.default_rng(seed)
    pts, face = trimesh.sample.sample_surface(mesh, 8 * cond.n_points, seed=seed)
    eyes = None
    diag = float(np.linalg.norm(mesh.extents))
    if cond.views:
        dirs = _directions(cond.views, rng)
        sees = mesh.face_normals[face] @ dirs.T > 0.05
        seen = sees.any(axis=1)
        pts, first = pts[seen], np.argmax(sees[seen], axis=1)
        eyes = mesh.bounds.mean(axis=0) + CAMERA_DISTANCE * diag * dirs[first]
    pick = rng.choice(len(pts), cond.n_points, replace=len(pts) < cond.n_points)
    pts = pts[pick] + cond.noise_pct / 100 * diag * rng.normal(size=(cond.n_points, 3))
    if not viewpoints:
        return pts
    return pts, None if eyes is None else eyes[pick]


def benchmark_scans(
    n_per_class: int = 4, seed: int = 0
) -> list[tuple[str, str, np.ndarray, ScanCondition, np.ndarray | None]]:
    """``[(name, class, points (n, 3), condition, viewpoints), ...]``:
    :func:`benchmark_objects` scanned under seeded random conditions
    (:func:`draw_condition`), with each point's camera position (n, 3) for partial
    views (None all round), as :func:`scan_points` gives them."""
    rng = np.random.default_rng(seed + 1000)
    out = []
    for i, (name, cls, mesh) in enumerate(benchmark_objects(n_per_class, seed)):
        cond = draw_condition(rng)
        pts, eyes = scan_points(mesh, cond, seed + i, viewpoints=True)
        out.append((name, cls, pts, cond, eyes))
    return out


def scan_mesh(mesh, seed: int = 0, noise_pct: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``mesh`` at a random resolution (about 1k to 20k faces) with noisy vertices.

    The mesh is split by midpoint subdivision (each step × 4 faces) until it has at
    least a random target in [1k, 20k] faces (log-uniform), or as it is if it already
    has more, and each vertex moves by Gaussian noise of ``noise_pct`` % of the diagonal
    (default: random, 0.1-0.3%). Returns vertices (V, 3) and faces (F, 3).
    """
    import trimesh

    rng = np.random.default_rng(seed)
    diag = float(np.linalg.norm(mesh.extents))
    target = float(np.exp(rng.uniform(np.log(1000), np.log(20000))))
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    while len(f) < target:
        v, f = trimesh.remesh.subdivide(v, f)
    pct = rng.uniform(0.1, 0.3) if noise_pct is None else noise_pct
    v = np.asarray(v) + pct / 100 * diag * rng.normal(size=np.shape(v))
    return v, np.asarray(f)
