"""Closed-loop next-best-view on a mesh (issue 15): variance-guided vs random vs farthest-first.

A depth camera may stand at any of a set of candidate poses around an object (a
Fibonacci sphere, looking at its centre). The loop starts from one view, then picks
each next view by a strategy, renders its depth image from the mesh
(:func:`render_depth`, the Möller–Trumbore caster of :mod:`gpmap3d.gpis.views`), fuses
it with :meth:`GPMap.integrate_depth <gpmap3d.GPMap.integrate_depth>` into a map built
with the library defaults, and scores the map:

- **completeness**: the fraction of ground-truth surface samples within ``threshold``
  of the map's mesh (recall, :func:`gpmap3d.evaluation.surface_scores`);
- **accuracy**: mean distance of the map's mesh to the truth, metres;
- **mean variance** of the map over the object's band cells
  (:func:`gpmap3d.evaluation.band_cells`), m².

Strategies: ``"gain"`` (the largest :func:`gpmap3d.nbv.view_gain` among the views not
taken), ``"random"``, and ``"farthest"`` (the view whose camera centre is farthest from
all taken ones: greedy max-min distance).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from .. import evaluation as ev
from ..exceptions import InputError, NotFittedError
from ..gpis.views import cast_rays
from ..nbv import _box_segment, camera_rays, view_gain

__all__ = [
    "STRATEGIES",
    "LoopConfig",
    "fibonacci_eyes",
    "look_at",
    "normalise_mesh",
    "render_depth",
    "run_loop",
]

#: The view-selection strategies of :func:`run_loop`.
STRATEGIES = ("gain", "random", "farthest")


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world pose (4, 4) at ``eye`` looking at ``target`` (OpenCV frame: +z
    toward the target, x right, y down, "down" being ``-up`` as far as possible)."""
    eye = np.asarray(eye, dtype=np.float64).reshape(3)
    z = np.asarray(target, dtype=np.float64).reshape(3) - eye
    if not np.linalg.norm(z) > 0:
        raise InputError("`eye` and `target` coincide")
    z /= np.linalg.norm(z)
    u = np.asarray(up, dtype=np.float64).reshape(3)
    if abs(z @ u) > 0.99 * np.linalg.norm(u):  # looking along up: pick another
        u = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(z, u)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = eye
    return T


def fibonacci_eyes(n: int, radius: float, centre=(0.0, 0.0, 0.0)) -> np.ndarray:
    """``n`` points (n, 3) spread evenly on a sphere of ``radius`` about ``centre``."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5**0.5) * i
    r = np.sqrt(1.0 - z * z)
    return np.asarray(centre, float) + radius * np.column_stack(
        [r * np.cos(phi), r * np.sin(phi), z]
    )


def normalise_mesh(vertices, faces, size: float) -> tuple[np.ndarray, np.ndarray]:
    """The mesh moved to its box centre at the origin and scaled so its longest side is
    ``size`` (metres)."""
    V = np.asarray(vertices, dtype=np.float64)
    lo, hi = V.min(0), V.max(0)
    return (V - 0.5 * (lo + hi)) * (size / float((hi - lo).max())), np.asarray(faces, np.int64)


def render_depth(vertices, faces, T_wc, K, image_size) -> np.ndarray:
    """Depth image (H, W) float64 of a mesh, metres along the optical axis (0: no return),
    seen by a pinhole camera (the convention of :mod:`gpmap3d.sensors.depth`)."""
    width, height = image_size
    V = np.asarray(vertices, dtype=np.float64)
    centre, dirs = camera_rays(T_wc, K, image_size)
    d = dirs[0]
    # Only the rays through the mesh's box can hit it (saves most of the cost).
    t0, t1 = _box_segment(np.broadcast_to(centre[0], d.shape), d, V.min(0), V.max(0), np.inf)
    near = np.flatnonzero(t0 <= t1)
    t = np.full(len(d), np.inf)
    if len(near):
        t[near] = cast_rays(V, faces, np.broadcast_to(centre[0], (len(near), 3)), d[near])[0]
    z_axis = np.asarray(T_wc, float)[:3, 2]
    depth = np.where(np.isfinite(t), t * (d @ z_axis), 0.0)
    return depth.reshape(height, width)


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """Settings of one closed loop (lengths in metres).

    ``size`` is the object's longest side after :func:`normalise_mesh`; cameras stand
    ``distance`` from its centre, at ``n_candidates`` Fibonacci-sphere positions, with a
    ``pixels``² image and ``fov_deg`` field of view; ``resolution`` and ``block_size``
    build the map (every other map setting is the library default). The gain casts one
    ray per ``stride`` pixels, with the defaults of :func:`gpmap3d.nbv.view_gain`, inside
    the object's box grown by ``margin`` (None, default: no region of interest).
    Completeness counts truth samples within ``threshold`` (in cells).
    """

    size: float = 0.15
    distance: float = 0.35
    n_candidates: int = 40
    pixels: int = 48
    fov_deg: float = 45.0
    resolution: float = 0.005
    block_size: float = 0.025
    n_views: int = 12
    stride: int = 4
    margin: float | None = None
    threshold: float = 1.0
    n_samples: int = 20_000

    def intrinsics(self) -> np.ndarray:
        f = 0.5 * self.pixels / np.tan(np.radians(self.fov_deg) / 2)
        c = 0.5 * (self.pixels - 1)
        return np.array([[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]])


def candidate_views(V, F, cfg: LoopConfig) -> tuple[np.ndarray, np.ndarray]:
    """Candidate poses (C, 4, 4) and their rendered depth images (C, H, W), metres."""
    eyes = fibonacci_eyes(cfg.n_candidates, cfg.distance)
    poses = np.stack([look_at(e, np.zeros(3)) for e in eyes])
    K, size = cfg.intrinsics(), (cfg.pixels, cfg.pixels)
    return poses, np.stack([render_depth(V, F, T, K, size) for T in poses])


def _score(m, V, F, band, cfg: LoopConfig) -> dict:
    var = float(np.mean(m.predict(band.xyz).var))
    try:
        mesh = m.mesh()
    except NotFittedError:
        mesh = None
    if mesh is None or not len(mesh.faces):
        return {"completeness": 0.0, "accuracy": float("inf"), "mean_variance": var}
    t = cfg.threshold * cfg.resolution
    s = ev.surface_scores(
        mesh.vertices, mesh.faces, V, F, thresholds=(t,), n_samples=cfg.n_samples, seed=0
    )
    return {"completeness": s.recall[t], "accuracy": s.accuracy, "mean_variance": var}


def run_loop(
    V, F, poses, depths, strategy: str, first: int, cfg: LoopConfig, seed: int = 0
) -> dict:
    """One closed loop from view ``first``: the views taken and the scores after each.

    Returns ``{"views": [...], "completeness": [...], "accuracy": [...],
    "mean_variance": [...], "gain_seconds": [...], "seconds": float}``, one entry per
    view taken (``cfg.n_views``).
    """
    from ..gpmap import GPMap

    if strategy not in STRATEGIES:
        raise InputError(f"`strategy` must be one of {STRATEGIES}, got {strategy!r}")
    t_start = time.perf_counter()
    rng = np.random.default_rng(seed)
    K, size = cfg.intrinsics(), (cfg.pixels, cfg.pixels)
    band = ev.band_cells(V, F, cfg.resolution, band=2 * cfg.resolution)
    bounds = None
    if cfg.margin is not None:
        bounds = np.stack([V.min(0) - cfg.margin, V.max(0) + cfg.margin])
    m = GPMap(resolution=cfg.resolution, block_size=cfg.block_size)
    taken = [int(first)]
    out = {k: [] for k in ("views", "completeness", "accuracy", "mean_variance", "gain_seconds")}
    while True:
        view = taken[-1]
        m.integrate_depth(depths[view], K, poses[view], depth_scale=1.0)
        for k, v in _score(m, V, F, band, cfg).items():
            out[k].append(v)
        out["views"].append(view)
        if len(taken) == cfg.n_views:
            break
        left = np.setdiff1d(np.arange(len(poses)), taken)
        t0 = time.perf_counter()
        if strategy == "gain":
            g = view_gain(
                m,
                poses[left],
                K,
                size,
                max_range=2 * cfg.distance,
                stride=cfg.stride,
                bounds=bounds,
            )
            pick = int(left[np.argmax(g)])
        elif strategy == "random":
            pick = int(rng.choice(left))
        else:
            c = poses[:, :3, 3]
            dmin = np.linalg.norm(c[left, None] - c[None, taken], axis=2).min(axis=1)
            pick = int(left[np.argmax(dmin)])
        out["gain_seconds"].append(time.perf_counter() - t0)
        taken.append(pick)
    out["seconds"] = time.perf_counter() - t_start
    return out


def views_to_reach(completeness, level: float) -> int | None:
    """Views (1-based) after which ``completeness`` first reaches ``level``; None if never."""
    hit = np.flatnonzero(np.asarray(completeness) >= level)
    return int(hit[0]) + 1 if len(hit) else None
