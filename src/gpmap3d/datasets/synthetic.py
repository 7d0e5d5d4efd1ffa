"""A synthetic scene of analytic shapes, scanned by ray casting.

Shapes use the standard signed distance (negative inside); :meth:`Scene.signed_distance`
returns the map's convention (positive inside). Scans are simulated by sphere tracing
the exact distance function from a pinhole range sensor, with Gaussian range noise.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .._validation import as_points, check_positive
from ..exceptions import InputError

__all__ = [
    "Box",
    "Cylinder",
    "Scene",
    "Sphere",
    "demo_origins",
    "demo_scans",
    "demo_scene",
    "ray_cast",
    "scan",
]


@dataclasses.dataclass(frozen=True)
class Sphere:
    """Sphere of ``radius`` (m) at ``center`` (3,)."""

    center: tuple[float, float, float]
    radius: float

    def sdf(self, x: np.ndarray) -> np.ndarray:
        """Exact signed distance (N,), negative inside, of points (N, 3)."""
        return np.linalg.norm(x - np.asarray(self.center), axis=1) - self.radius


@dataclasses.dataclass(frozen=True)
class Box:
    """Axis-aligned box with ``half_extents`` (3,) (m) at ``center`` (3,)."""

    center: tuple[float, float, float]
    half_extents: tuple[float, float, float]

    def sdf(self, x: np.ndarray) -> np.ndarray:
        q = np.abs(x - np.asarray(self.center)) - np.asarray(self.half_extents)
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        return outside + np.minimum(q.max(axis=1), 0.0)


@dataclasses.dataclass(frozen=True)
class Cylinder:
    """Solid cylinder along z: ``radius``, ``half_height`` (m), at ``center`` (3,)."""

    center: tuple[float, float, float]
    radius: float
    half_height: float

    def sdf(self, x: np.ndarray) -> np.ndarray:
        p = x - np.asarray(self.center)
        d = np.stack(
            [np.hypot(p[:, 0], p[:, 1]) - self.radius, np.abs(p[:, 2]) - self.half_height], 1
        )
        return np.minimum(d.max(axis=1), 0.0) + np.linalg.norm(np.maximum(d, 0.0), axis=1)


@dataclasses.dataclass(frozen=True)
class Scene:
    """A union of shapes."""

    shapes: tuple

    def sdf(self, x: np.ndarray) -> np.ndarray:
        """Standard signed distance (N,) (negative inside) of points (N, 3), metres.

        The union's ``min`` is exact outside the shapes and where they do not overlap.
        """
        return np.min([s.sdf(x) for s in self.shapes], axis=0)

    def signed_distance(self, x: np.ndarray) -> np.ndarray:
        """Signed distance in the map's convention: positive inside / occupied."""
        return -self.sdf(np.asarray(x, dtype=np.float64))

    def label(self, x: np.ndarray) -> np.ndarray:
        """(N,) bool: inside a shape."""
        return self.sdf(np.asarray(x, dtype=np.float64)) <= 0.0

    def which(self, x: np.ndarray) -> np.ndarray:
        """(N,) int: index of the nearest shape."""
        return np.argmin([np.abs(s.sdf(x)) for s in self.shapes], axis=0)

    @property
    def center(self) -> np.ndarray:
        return np.mean([s.center for s in self.shapes], axis=0)


def demo_scene() -> Scene:
    """The built-in scene: a sphere, a box and a cylinder, about 0.2 m across, on no floor."""
    return Scene(
        (
            Sphere((-0.05, -0.03, 0.0), 0.035),
            Box((0.05, -0.03, 0.0), (0.03, 0.025, 0.02)),
            Cylinder((0.0, 0.06, 0.0), 0.025, 0.035),
        )
    )


def ray_cast(
    scene: Scene,
    origin: np.ndarray,
    directions: np.ndarray,
    *,
    max_range: float = 5.0,
    tol: float = 1e-7,
    max_steps: int = 500,
) -> tuple[np.ndarray, np.ndarray]:
    """Sphere-trace rays against the scene.

    Parameters
    ----------
    origin : (3,) array
    directions : (R, 3) array
        Unit ray directions.

    Returns
    -------
    t : (R,) float64
        Range to the first hit (``inf`` for misses).
    hit : (R,) bool
    """
    origin = np.asarray(origin, dtype=np.float64)
    t = np.zeros(len(directions))
    active = np.ones(len(directions), dtype=bool)
    hit = np.zeros(len(directions), dtype=bool)
    for _ in range(max_steps):
        idx = np.flatnonzero(active)
        if len(idx) == 0:
            break
        d = scene.sdf(origin + t[idx, None] * directions[idx])
        done = d < tol
        hit[idx[done]] = True
        t[idx] += np.where(done, 0.0, d)
        active[idx[done | (t[idx] > max_range)]] = False
    t[~hit] = np.inf
    return t, hit


def _look_at(
    origin: np.ndarray, target: np.ndarray, fov_deg: float, n_rays: tuple[int, int]
) -> np.ndarray:
    forward = target - origin
    forward /= np.linalg.norm(forward)
    up = np.array([0.0, 0.0, 1.0]) if abs(forward[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    half = np.tan(np.radians(fov_deg) / 2)
    u = np.linspace(-half, half, n_rays[0])
    v = np.linspace(-half, half, n_rays[1])
    uu, vv = np.meshgrid(u, v, indexing="ij")
    d = forward + uu.reshape(-1, 1) * right + vv.reshape(-1, 1) * up
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def scan(
    scene: Scene,
    origin,
    *,
    target=None,
    fov_deg: float = 40.0,
    n_rays: tuple[int, int] = (96, 96),
    noise_std: float = 0.0,
    rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Simulate one range scan of the scene from a pinhole sensor.

    Parameters
    ----------
    origin : (3,) array
        Sensor position, metres.
    target : (3,) array, optional
        Point the sensor looks at (default the scene centre).
    fov_deg : float
        Full field of view, degrees, both axes.
    n_rays : (int, int)
        Rays per axis.
    noise_std : float
        Standard deviation of Gaussian range noise, metres.

    Returns
    -------
    points : (N, 3) ndarray
        Hits (misses dropped), metres.
    origin : (3,) ndarray
    """
    origin = as_points(np.asarray(origin, dtype=np.float64).reshape(1, 3), "origin")[0]
    target = scene.center if target is None else np.asarray(target, dtype=np.float64)
    check_positive(fov_deg, "fov_deg")
    if noise_std < 0:
        raise InputError(f"`noise_std` must be non-negative, got {noise_std}")
    dirs = _look_at(origin, target, fov_deg, n_rays)
    t, hit = ray_cast(scene, origin, dirs)
    t = t[hit]
    if noise_std > 0:
        rng = np.random.default_rng(0) if rng is None else rng
        t = t + rng.normal(0.0, noise_std, size=t.shape)
    return origin + t[:, None] * dirs[hit], origin


def demo_origins(n: int = 6, radius: float = 0.35, seed: int = 0) -> np.ndarray:
    """``n`` sensor positions (n, 3) around the scene: a ring, alternately above and below."""
    az = np.linspace(0.0, 2 * np.pi, n, endpoint=False) + 0.3
    el = np.where(np.arange(n) % 2 == 0, 0.5, -0.45)
    return radius * np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)


def demo_scans(
    scene: Scene | None = None,
    *,
    n_scans: int = 6,
    n_rays: tuple[int, int] = (80, 80),
    noise_std: float = 2e-4,
    seed: int = 0,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The demo's scans: ``n_scans`` noisy scans of the demo scene from around it."""
    scene = demo_scene() if scene is None else scene
    rng = np.random.default_rng(seed)
    center = scene.center
    return [
        scan(scene, center + o, target=center, n_rays=n_rays, noise_std=noise_std, rng=rng)
        for o in demo_origins(n_scans)
    ]
