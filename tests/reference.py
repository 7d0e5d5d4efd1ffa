"""Naive float64 NumPy oracles, written from the formulas, independent of the library."""

from __future__ import annotations

import numpy as np

SQRT3, SQRT5 = np.sqrt(3.0), np.sqrt(5.0)


def corr(name: str, r: np.ndarray, hp: dict, radius: float | None = None) -> np.ndarray:
    """Unit-variance correlation of one factor at distances r."""
    if name == "matern32":
        a = SQRT3 * r / hp["ell_m"]
        return (1 + a) * np.exp(-a)
    if name == "matern52":
        a = SQRT5 * r / hp["ell_m"]
        return (1 + a + a**2 / 3) * np.exp(-a)
    if name == "se":
        return np.exp(-(r**2) / (2 * hp["ell_m"] ** 2))
    if name == "sparse":
        s = r / hp["ell_s"]
        out = np.zeros_like(s)
        i = s < 1
        out[i] = (2 + np.cos(2 * np.pi * s[i])) / 3 * (1 - s[i]) + np.sin(2 * np.pi * s[i]) / (
            2 * np.pi
        )
        return out
    if name == "thinplate":
        R = hp["ell_s"] if radius is None else radius
        out = np.zeros_like(r)
        i = r < R
        out[i] = (2 * r[i] ** 3 - 3 * R * r[i] ** 2 + R**3) / R**3
        return out
    raise KeyError(name)


def kernel_matrix(spec: str, A: np.ndarray, B: np.ndarray, hp: dict) -> np.ndarray:
    """σ_f² Π c_i(|a - b|) by explicit differences."""
    r = np.sqrt(((A[:, None, :] - B[None, :, :]) ** 2).sum(-1))
    out = np.full(r.shape, hp["sigma_f"] ** 2)
    for name in spec.split("*"):
        out = out * corr(name, r, hp)
    return out


def exact_gp(spec, X, y, Xq, hp):
    """Exact GP posterior by np.linalg.solve: mean (Q,), var (Q,), cov (Q, Q)."""
    Kn = kernel_matrix(spec, X, X, hp) + hp["noise_std"] ** 2 * np.eye(len(X))
    Ks = kernel_matrix(spec, X, Xq, hp)
    Kss = kernel_matrix(spec, Xq, Xq, hp)
    mean = Ks.T @ np.linalg.solve(Kn, y)
    cov = Kss - Ks.T @ np.linalg.solve(Kn, Ks)
    return mean, np.diag(cov).copy(), cov


def log_marginal_likelihood(spec, X, y, hp) -> float:
    Kn = kernel_matrix(spec, X, X, hp) + hp["noise_std"] ** 2 * np.eye(len(X))
    sign, logdet = np.linalg.slogdet(Kn)
    assert sign > 0
    return float(
        -0.5 * y @ np.linalg.solve(Kn, y) - 0.5 * logdet - 0.5 * len(y) * np.log(2 * np.pi)
    )


def training_points(points, origin, gap):
    """Hits (target 0) and empty points gap before them (target -gap)."""
    o = np.broadcast_to(np.asarray(origin, float), points.shape)
    d = points - o
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    X = np.concatenate([points, points - gap * d])
    y = np.concatenate([np.zeros(len(points)), np.full(len(points), -gap)])
    return X, y


def extended_block_points(X, key, block_size, resolution):
    """Indices of training points whose block is within one of ``key`` on every axis."""
    cells = np.floor(X / resolution).astype(np.int64)
    m = round(block_size / resolution)
    blocks = np.floor_divide(cells, m)
    return np.flatnonzero(np.all(np.abs(blocks - np.asarray(key)) <= 1, axis=1))


def cell_centres(key, block_size, resolution):
    m = round(block_size / resolution)
    r = np.arange(m)
    ijk = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    return np.asarray(key) * block_size + (ijk + 0.5) * resolution
