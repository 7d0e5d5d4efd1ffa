"""PLSC occupancy (Kim & Kim 2014, Eq. 23) against scipy.stats written independently."""

import numpy as np
import pytest
from scipy.stats import norm

from gpmap3d import InputError
from gpmap3d.occupancy import default_plsc, fit_plsc, plsc


def reference(mean, var, alpha, beta):
    """p = Φ((α μ + β) / sqrt(1 + α² σ²)) with scipy's normal CDF."""
    return norm.cdf((alpha * mean + beta) / np.sqrt(1.0 + alpha**2 * var))


def test_formula_against_scipy(rng):
    mean = rng.normal(0, 0.01, 500)
    var = rng.uniform(0, 1e-3, 500)
    for alpha, beta in [(5000.0, 0.0), (120.0, -0.7), (3.0, 2.5)]:
        np.testing.assert_allclose(
            plsc(mean, var, alpha, beta), reference(mean, var, alpha, beta), rtol=1e-12, atol=0
        )
    # Shapes are kept (a whole block of cells at once).
    assert plsc(mean.reshape(20, 25), var.reshape(20, 25), 10.0, 0.0).shape == (20, 25)


def test_limits():
    alpha = 5000.0
    var = np.array([0.0, 1e-6, 0.0116, 1e6])
    # β = 0 at the prior mean 0: exactly 0.5 whatever the variance (unknown is not occupied).
    np.testing.assert_array_equal(plsc(np.zeros(4), var, alpha, 0.0), 0.5)
    # No variance: the probit of the scaled mean.
    mu = np.array([-2e-4, 1e-4, 3e-4])
    np.testing.assert_allclose(plsc(mu, np.zeros(3), alpha, 0.1), norm.cdf(alpha * mu + 0.1))
    # Huge variance: back to 0.5; deep inside / far outside a certain cell: 1 / 0.
    assert abs(plsc(np.array([0.01]), np.array([1e12]), alpha, 0.0)[0] - 0.5) < 1e-6
    np.testing.assert_array_equal(plsc(np.array([1.0, -1.0]), np.zeros(2), alpha, 0.0), [1, 0])
    # Symmetry: flipping μ and β flips the probability.
    m, v = np.array([2e-4, -5e-4]), np.array([1e-8, 4e-7])
    np.testing.assert_allclose(plsc(-m, v, alpha, -0.3), 1 - plsc(m, v, alpha, 0.3), rtol=1e-12)


def test_default_parameters():
    assert default_plsc(0.002) == (5000.0, 0.0)
    assert default_plsc(0.05) == pytest.approx((200.0, 0.0))


def test_fit_recovers_simulated_parameters():
    """Labels drawn from the model itself: the MLE is within ~4 standard errors (about
    1.3% in α and 0.015 in β at this sample size, measured over seeds)."""
    rng = np.random.default_rng(7)
    n, alpha, beta = 100_000, 400.0, 0.4
    mean = rng.uniform(-0.01, 0.01, n)
    var = rng.uniform(0, 3e-5, n)
    labels = rng.random(n) < reference(mean, var, alpha, beta)
    a, b = fit_plsc(mean, var, labels, alpha0=100.0, beta0=0.0)
    assert a == pytest.approx(alpha, rel=0.05)
    assert b == pytest.approx(beta, abs=0.06)
    # Integer labels give the same fit.
    assert fit_plsc(mean, var, labels.astype(int), alpha0=100.0, beta0=0.0) == (a, b)


def test_fit_rejects_bad_labels():
    mean, var = np.zeros(4), np.ones(4)
    with pytest.raises(InputError, match="must have shape"):
        fit_plsc(mean, var, np.array([1, 0, 1]), alpha0=1.0, beta0=0.0)
    with pytest.raises(InputError, match="booleans or 0/1"):
        fit_plsc(mean, var, np.array([1, 0, 2, 0]), alpha0=1.0, beta0=0.0)
    with pytest.raises(InputError, match="both occupied and free"):
        fit_plsc(mean, var, np.ones(4, bool), alpha0=1.0, beta0=0.0)
    with pytest.raises(InputError, match="alpha0"):
        fit_plsc(mean, var, np.array([1, 0, 1, 0]), alpha0=0.0, beta0=0.0)
