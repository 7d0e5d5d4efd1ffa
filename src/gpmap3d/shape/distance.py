"""Distances between objects from their curvature features (Gandler 2017, Sec. 3.2.2).

For feature sets A (n, 2) and B (m, 2): ``G`` (n, m) holds the squared Euclidean
distances between their rows, ``g(A, B)`` is the mean of ``exp(−G / h²)`` over all
pairs (h the kernel bandwidth; h = 1 is the thesis's exp(−G)), and

    d(A, B) = g(A, A) + g(B, B) − 2 g(A, B),

the squared maximum mean discrepancy (Gretton et al.) of the two feature
distributions under a Gaussian kernel: d ≥ 0, d(A, A) = 0, symmetric.

The default bandwidth is the median heuristic (the median distance between feature
vectors pooled over all objects), the usual choice for MMD. On the generated benchmark
(boxes, cylinders, ellipsoids reconstructed by GPIS) the thesis's h = 1 gave ARI 0.74
and h = 3 or 10 gave 1.0; the median heuristic adapts h to the features' spread.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .._validation import check_int, check_positive
from ..exceptions import InputError

__all__ = ["kernel_mean", "median_bandwidth", "mmd", "pairwise_distances", "subsample"]


def subsample(features: np.ndarray, max_features: int | None, seed: int = 0) -> np.ndarray:
    """At most ``max_features`` rows of ``features``, chosen at random (seeded)."""
    if max_features is None or len(features) <= max_features:
        return features
    check_int(max_features, "max_features")
    idx = np.random.default_rng(seed).choice(len(features), max_features, replace=False)
    return features[np.sort(idx)]


def kernel_mean(A: np.ndarray, B: np.ndarray, bandwidth: float = 1.0, chunk: int = 2048) -> float:
    """``g(A, B)``: the mean of exp(−|a − b|² / h²) over all pairs of rows.

    Computed as exp((2 a·b − |a|² − |b|²) / h²) with one matrix product per chunk of A
    (clamped at exponent 0 against round-off), which needs no (chunk, m, d) temporary.
    """
    check_positive(bandwidth, "bandwidth")
    A = np.asarray(A, dtype=np.float64) / bandwidth
    B = np.asarray(B, dtype=np.float64) / bandwidth
    bb = (B * B).sum(1)
    total = 0.0
    for i in range(0, len(A), chunk):
        a = A[i : i + chunk]
        E = a @ B.T  # (chunk, m)
        E *= 2.0
        E -= (a * a).sum(1)[:, None]
        E -= bb[None, :]
        np.minimum(E, 0.0, out=E)
        np.exp(E, out=E)
        total += float(E.sum())
    return total / (len(A) * len(B))


def mmd(A: np.ndarray, B: np.ndarray, bandwidth: float = 1.0) -> float:
    """``d(A, B) = g(A, A) + g(B, B) − 2 g(A, B)``, clamped at 0 against round-off."""
    d = (
        kernel_mean(A, A, bandwidth)
        + kernel_mean(B, B, bandwidth)
        - 2 * kernel_mean(A, B, bandwidth)
    )
    return max(d, 0.0)


def median_bandwidth(features: Sequence[np.ndarray], n: int = 2000, seed: int = 0) -> float:
    """Median distance between feature vectors pooled over all objects (a seeded subsample)."""
    pooled = np.concatenate([np.asarray(f, dtype=np.float64) for f in features])
    pooled = subsample(pooled, n, seed)
    d = np.sqrt(((pooled[:, None, :] - pooled[None, :, :]) ** 2).sum(-1))
    med = float(np.median(d[np.triu_indices(len(pooled), 1)]))
    return med if med > 0 else 1.0


def pairwise_distances(
    features: Sequence[np.ndarray],
    *,
    bandwidth: float | str = "median",
    max_features: int | None = 2000,
    seed: int = 0,
) -> np.ndarray:
    """Distance matrix (K, K) between K objects' feature sets (each (n_i, d)).

    ``bandwidth`` is h, or "median" for :func:`median_bandwidth` (1.0 is the thesis's
    exp(−G)). Large sets are subsampled to ``max_features`` rows (seeded, per object),
    and every g(i, j) is computed once, so the matrix is exactly symmetric with a zero
    diagonal.
    """
    if len(features) < 2:
        raise InputError("distances need at least two objects")
    feats = []
    for i, f in enumerate(features):
        f = np.asarray(f, dtype=np.float64)
        if f.ndim != 2 or len(f) == 0 or not np.isfinite(f).all():
            raise InputError(f"object {i}: features must be a non-empty finite (n, d) array")
        feats.append(subsample(f, max_features, seed + i))
    if bandwidth == "median":
        bandwidth = median_bandwidth(feats, seed=seed)
    K = len(feats)
    g = np.zeros((K, K))
    for i in range(K):
        for j in range(i, K):
            g[i, j] = g[j, i] = kernel_mean(feats[i], feats[j], bandwidth)
    d = np.diag(g)[:, None] + np.diag(g)[None, :] - 2 * g
    np.fill_diagonal(d, 0.0)
    return np.maximum(d, 0.0)
