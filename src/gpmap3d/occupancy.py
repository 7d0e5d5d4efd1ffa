"""Occupancy probabilities by Probabilistic Least Squares Classification (Platt 2000).

Kim & Kim 2014, Eq. 23: ``p(occupied) = Φ((α μ + β) / sqrt(1 + α² σ²))``.
"""

from __future__ import annotations

import numpy as np
import scipy.optimize
import scipy.special

from ._validation import check_positive
from .exceptions import InputError

__all__ = ["default_plsc", "fit_plsc", "plsc"]


def plsc(mean: np.ndarray, var: np.ndarray, alpha: float, beta: float) -> np.ndarray:
    """Occupancy probability of cells with posterior ``mean`` and ``var`` (same shape)."""
    z = (alpha * np.asarray(mean) + beta) / np.sqrt(1.0 + alpha**2 * np.asarray(var))
    return scipy.special.ndtr(z)


def default_plsc(resolution: float) -> tuple[float, float]:
    """Defaults ``α = 10 / resolution``, ``β = 0``.

    With β = 0, p = 0.5 exactly on the zero level set and at the prior (mean 0), so an
    unknown cell is never called occupied (p > 0.5); for a cell with σ ≫ resolution/10
    it is ≈ Φ(μ/σ), the posterior probability that the cell centre is inside. Fit α and
    β to labelled points (:func:`fit_plsc`) to match another labelling convention.
    """
    return 10.0 / resolution, 0.0


def fit_plsc(
    mean: np.ndarray,
    var: np.ndarray,
    labels: np.ndarray,
    *,
    alpha0: float,
    beta0: float,
) -> tuple[float, float]:
    """Fit α > 0 and β by maximum likelihood of binary labels.

    Parameters
    ----------
    mean, var : (M,) arrays
        Posterior at the labelled points.
    labels : (M,) array of bool or {0, 1}
        1 / True for occupied.
    alpha0, beta0 : float
        Starting values.

    Returns
    -------
    alpha, beta : float

    Raises
    ------
    InputError
        Mismatched lengths, non-binary labels, or a single class.
    """
    mean = np.asarray(mean, dtype=np.float64)
    var = np.asarray(var, dtype=np.float64)
    lab = np.asarray(labels)
    if lab.shape != mean.shape:
        raise InputError(f"`labels` must have shape {mean.shape}, got {lab.shape}")
    if lab.dtype != bool and not np.isin(lab, (0, 1)).all():
        raise InputError("`labels` must be booleans or 0/1 (1 = occupied)")
    lab = lab.astype(bool)
    if lab.all() or not lab.any():
        raise InputError("`labels` must contain both occupied and free points")
    check_positive(alpha0, "alpha0")

    # Optimise log(α / α0) (positivity, and a well-scaled start) and β.
    def nll(params: np.ndarray) -> float:
        a = alpha0 * np.exp(params[0])
        z = (a * mean + params[1]) / np.sqrt(1.0 + a**2 * var)
        return -(scipy.special.log_ndtr(z[lab]).sum() + scipy.special.log_ndtr(-z[~lab]).sum())

    res = scipy.optimize.minimize(nll, np.array([0.0, beta0]), method="L-BFGS-B")
    return float(alpha0 * np.exp(res.x[0])), float(res.x[1])
