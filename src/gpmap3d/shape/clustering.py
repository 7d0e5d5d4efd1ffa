"""Spectral clustering of objects (Ng, Jordan & Weiss 2002; Gandler 2017, Sec. 2.2.4.1).

Affinity ``W_ij = exp(−d_ij / s_ij)`` from the distances, ``W_ii = 0``, with a local
scale ``s_ij = √(s_i s_j)``, ``s_i`` the distance from object i to its 7th nearest
neighbour (self-tuning spectral clustering, Zelnik-Manor & Perona 2004: the distances
are squared MMDs, so this is their ``exp(−MMD² / σ_i σ_j)``), or one scale for all pairs
(the thesis's median off-diagonal distance, or a given one); ``L = Z^{-1/2} W Z^{-1/2}``
with Z the row sums; the t eigenvectors of the t largest eigenvalues as columns; rows
normalised to unit length; k-means (scikit-learn, seeded) on the rows. The number of
clusters is given or chosen by the largest gap among the leading eigenvalues of L.

scikit-learn's ``SpectralClustering`` is not this algorithm (its embedding skips the
row normalisation of step 3), so steps 1-3 are written here; the tests check that on
well-separated data both give the same partition.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .._validation import check_int
from ..exceptions import InputError

__all__ = ["SpectralResult", "affinity", "cluster_scores", "purity", "spectral_clustering"]


#: The neighbour whose distance is an object's local affinity scale: Zelnik-Manor &
#: Perona's 7, not tuned here. With the median scale instead, one scan far from every
#: object (a single view with 1% noise, nearest to its own class) was put with the boxes
#: on tuning seed 1 of the generated benchmark (BENCHMARKS.md, issue 16).
LOCAL_NEIGHBOURS = 7


def affinity(
    distances: np.ndarray, scale: float | None = None, *, neighbours: int | None = LOCAL_NEIGHBOURS
) -> np.ndarray:
    """``W = exp(−d / s)`` (K, K) with a zero diagonal.

    Parameters
    ----------
    distances : (K, K) array
        Symmetric, non-negative (squared MMDs here).
    scale : float, optional
        One scale ``s`` for every pair.
    neighbours : int or None
        Without ``scale``: ``s_ij = √(s_i s_j)``, ``s_i`` the distance from i to its
        ``neighbours``-th nearest other object (the farthest when there are fewer), so
        an object far from all others still has its nearest ones as neighbours; None:
        one scale, the median off-diagonal distance (Gandler 2017).
    """
    d = np.asarray(distances, dtype=np.float64)
    if d.ndim != 2 or d.shape[0] != d.shape[1]:
        raise InputError(f"`distances` must be a square matrix, got shape {d.shape}")
    if not np.isfinite(d).all() or (d < 0).any():
        raise InputError("`distances` must be finite and non-negative")
    off = d[~np.eye(len(d), dtype=bool)]
    median = float(np.median(off)) if off.size else 1.0
    if scale is not None:
        s = np.float64(scale)
    elif neighbours is None or len(d) < 2:
        s = np.float64(median)
    else:
        k = min(check_int(neighbours, "neighbours"), len(d) - 1)
        local = np.sort(d, axis=1)[:, k]  # column 0 is the object itself
        local = np.where(local > 0, local, median if median > 0 else 1.0)
        s = np.sqrt(np.outer(local, local))
    s = np.where(s > 0, s, 1.0)
    W = np.exp(-d / s)
    np.fill_diagonal(W, 0.0)
    return W


@dataclasses.dataclass(frozen=True)
class SpectralResult:
    """Labels (K,), the embedding (K, t) (unit rows), eigenvalues of L (descending),
    the number of clusters, and the affinity used."""

    labels: np.ndarray
    embedding: np.ndarray
    eigenvalues: np.ndarray
    n_clusters: int
    affinity: np.ndarray


def spectral_clustering(
    distances: np.ndarray,
    n_clusters: int | None = None,
    *,
    scale: float | None = None,
    neighbours: int | None = LOCAL_NEIGHBOURS,
    max_clusters: int | None = None,
    seed: int = 0,
) -> SpectralResult:
    """Cluster objects from their distance matrix (K, K).

    Parameters
    ----------
    n_clusters : int, optional
        t; None chooses it by the eigengap among the leading ``max_clusters`` eigenvalues.
    scale, neighbours
        The affinity's scale (:func:`affinity`): one for all pairs, or (default) each
        object's distance to its 7th nearest neighbour.
    """
    from sklearn.cluster import KMeans

    W = affinity(distances, scale, neighbours=neighbours)
    K = len(W)
    if K < 2:
        raise InputError("clustering needs at least two objects")
    z = W.sum(axis=1)
    z = np.where(z > 0, z, 1.0)
    L = W / np.sqrt(z)[:, None] / np.sqrt(z)[None, :]  # step 1: Z^-1/2 W Z^-1/2
    vals, vecs = np.linalg.eigh(L)
    order = np.argsort(vals)[::-1]
    vals, vecs = vals[order], vecs[:, order]
    if n_clusters is None:
        top = min(K - 1, max_clusters or max(2, K // 2))
        gaps = vals[:top] - vals[1 : top + 1]
        n_clusters = int(np.argmax(gaps[1:]) + 2) if top >= 2 else 1  # at least two clusters
    n_clusters = check_int(n_clusters, "n_clusters")
    if n_clusters > K:
        raise InputError(f"{n_clusters} clusters asked for {K} objects")
    V = vecs[:, :n_clusters]  # step 2: the top-t eigenvectors
    V = V / np.maximum(np.linalg.norm(V, axis=1, keepdims=True), 1e-300)  # step 3
    labels = KMeans(n_clusters=n_clusters, n_init=20, random_state=seed).fit_predict(V)  # step 4
    return SpectralResult(labels, V, vals, n_clusters, W)


def purity(labels_true, labels_pred) -> float:
    """Fraction of objects in the majority true class of their cluster."""
    t = np.asarray(labels_true)
    p = np.asarray(labels_pred)
    total = 0
    for c in np.unique(p):
        _, counts = np.unique(t[p == c], return_counts=True)
        total += counts.max()
    return total / len(t)


def cluster_scores(labels_true, labels_pred) -> dict:
    """Adjusted Rand index, normalised mutual information and purity."""
    from sklearn.metrics import adjusted_rand_score, normalized_mutual_info_score

    return {
        "ari": float(adjusted_rand_score(labels_true, labels_pred)),
        "nmi": float(normalized_mutual_info_score(labels_true, labels_pred)),
        "purity": float(purity(labels_true, labels_pred)),
    }
