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

    Written here: O(n m) with NumPy, which is all it needs.
    """
    rng = np.random.default_rng(seed)
    X = np.ascontiguousarray(X, dtype=np.float64)
    idx = [int(rng.integers(len(X)))]
    diff = X - X[idx[0]]
    d = np.einsum("ij,ij->i", diff, diff)  # squared distances: same argmax, no sqrt
    for _ in range(m - 1):
        i = int(np.argmax(d))
        idx.append(i)
        diff = X - X[i]
        np.minimum(d, np.einsum("ij,ij->i", diff, diff), out=d)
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
