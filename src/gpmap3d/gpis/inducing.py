"""Initial inducing inputs: k-means centres or farthest-point samples of the training inputs."""

from __future__ import annotations

import numpy as np

from ..exceptions import InputError

__all__ = ["farthest_points", "inducing_spacing", "initial_inducing", "kmeans_centres"]


def kmeans_centres(X: np.ndarray, m: int, seed: int = 0, *, iterations: int = 10) -> np.ndarray:
    """``m`` k-means centres (m, 3) of ``X``: Lloyd's iterations from farthest points.

    Seeded farthest-point samples start ``iterations`` Lloyd steps (nearest centre by a
    k-d tree; an empty cluster keeps its centre). For 9,000 inputs and 1,000 centres this
    takes 0.2 s where scikit-learn's k-means++ took 3 s on the 2-core machine, and the
    meshes were as accurate (see ``benchmarks/bench_gpis_real.py``).
    """
    from scipy.spatial import cKDTree

    C = farthest_points(X, m, seed)
    for _ in range(iterations):
        _, a = cKDTree(C).query(X)
        count = np.bincount(a, minlength=m).astype(np.float64)
        sums = np.stack([np.bincount(a, weights=X[:, k], minlength=m) for k in range(3)], 1)
        ok = count > 0
        C[ok] = sums[ok] / count[ok, None]
    return C


def farthest_points(X: np.ndarray, m: int, seed: int = 0) -> np.ndarray:
    """``m`` points (m, 3) of ``X`` by farthest-point sampling from a seeded random start.

    Each new sample can only lower the distances of the points nearer to it than to every
    earlier sample, and those lie within ``√max(d)`` of it: a k-d tree finds them, and only
    their squared distances are recomputed (the same ``einsum`` per row as over the whole
    cloud, so the samples are the same; 0.10 s instead of 0.29 s for 1,000 of 9,064
    inputs). Forming the distances per coordinate instead rounds differently in the last
    bit, which changes the argmax on real clouds.
    """
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    X = np.ascontiguousarray(X, dtype=np.float64)
    tree = cKDTree(X)
    idx = np.empty(m, dtype=np.int64)
    idx[0] = int(rng.integers(len(X)))
    diff = X - X[idx[0]]
    d = np.einsum("ij,ij->i", diff, diff)  # squared distances: same argmax, no sqrt
    for k in range(1, m):
        idx[k] = i = int(np.argmax(d))
        # A margin for the rounding of the radius: a point left out cannot get nearer.
        radius = np.sqrt(d[i]) * (1.0 + 1e-9) + 1e-12
        near = np.asarray(tree.query_ball_point(X[i], radius), dtype=np.int64)
        diff = X[near] - X[i]
        d[near] = np.minimum(d[near], np.einsum("ij,ij->i", diff, diff))
    return X[idx].copy()


def initial_inducing(X: np.ndarray, m: int, method: str, seed: int = 0) -> np.ndarray:
    """Dispatch on ``method`` in {"kmeans", "fps"}."""
    if method == "kmeans":
        return kmeans_centres(X, m, seed)
    if method == "fps":
        return farthest_points(X, m, seed)
    raise InputError(f"`inducing_init` must be 'kmeans' or 'fps', got {method!r}")


def inducing_spacing(Z: np.ndarray) -> float:
    """Median distance from each inducing input (m, 3) to its nearest other one."""
    from scipy.spatial import cKDTree

    if len(Z) < 2:
        return 0.0
    return float(np.median(cKDTree(Z).query(Z, k=2)[0][:, 1]))
