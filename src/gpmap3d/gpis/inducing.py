"""Initial inducing inputs: k-means centres or farthest-point samples of the training inputs."""

from __future__ import annotations

import numpy as np

from ..exceptions import InputError, MissingDependencyError

__all__ = ["farthest_points", "initial_inducing", "kmeans_centres"]


def kmeans_centres(X: np.ndarray, m: int, seed: int = 0) -> np.ndarray:
    """``m`` k-means centres (m, 3) of ``X`` (scikit-learn, one seeded k-means++ start)."""
    try:
        from sklearn.cluster import KMeans
    except ImportError as exc:
        raise MissingDependencyError(
            "k-means needs scikit-learn: pip install 'gpmap3d[gpis]'"
        ) from exc
    km = KMeans(n_clusters=m, n_init=1, random_state=seed).fit(X)
    return np.asarray(km.cluster_centers_, dtype=np.float64)


def farthest_points(X: np.ndarray, m: int, seed: int = 0) -> np.ndarray:
    """``m`` points (m, 3) of ``X`` by farthest-point sampling from a seeded random start.

    Written here: O(n m) with NumPy, which is all it needs.
    """
    rng = np.random.default_rng(seed)
    idx = [int(rng.integers(len(X)))]
    d = np.linalg.norm(X - X[idx[0]], axis=1)
    for _ in range(m - 1):
        i = int(np.argmax(d))
        idx.append(i)
        d = np.minimum(d, np.linalg.norm(X - X[i], axis=1))
    return X[idx].copy()


def initial_inducing(X: np.ndarray, m: int, method: str, seed: int = 0) -> np.ndarray:
    """Dispatch on ``method`` in {"kmeans", "fps"}."""
    if method == "kmeans":
        return kmeans_centres(X, m, seed)
    if method == "fps":
        return farthest_points(X, m, seed)
    raise InputError(f"`inducing_init` must be 'kmeans' or 'fps', got {method!r}")
