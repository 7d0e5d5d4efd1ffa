"""A generated clustering benchmark: boxes, cylinders and ellipsoids of varied proportions.

Each object is a mesh with seeded random proportions, sampled with noise and
reconstructed by GPIS, so the clustering sees what a sensor-to-shape pipeline gives.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CLASSES", "benchmark_objects"]

CLASSES = ("box", "cylinder", "ellipsoid")


def _ellipsoid(axes: np.ndarray):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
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
