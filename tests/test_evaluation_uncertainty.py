"""Interval coverage and NLPD of a signed-distance posterior (evaluation.uncertainty_scores).

Truths drawn from the predictive distribution itself must fill each central interval to
its level; truths drawn with k times the predictive spread must fill the 95% interval to
2Φ(1.96/k) − 1; the NLPD must equal SciPy's log density. The binomial standard error of
a fraction over n = 200,000 draws is at most 0.0011, so 0.005 is a > 4σ tolerance.
"""

import numpy as np
import pytest
import scipy.stats

from gpmap3d import InputError
from gpmap3d import evaluation as ev

N = 200_000


def posterior(rng, n=N):
    mean = rng.uniform(-0.01, 0.01, n)
    var = rng.uniform(0.5e-3, 3e-3, n) ** 2
    return mean, var


@pytest.mark.parametrize("k", [0.5, 1.0, 2.0])
def test_coverage_of_truths_drawn_with_k_times_the_predictive_spread(rng, k):
    mean, var = posterior(rng)
    sd = mean + k * np.sqrt(var) * rng.standard_normal(N)
    u = ev.uncertainty_scores(mean, var, sd)
    for level, got in ((0.50, u.coverage50), (0.90, u.coverage90), (0.95, u.coverage95)):
        lo, hi = scipy.stats.norm.interval(level)
        want = scipy.stats.norm.cdf(hi / k) - scipy.stats.norm.cdf(lo / k)
        assert got == pytest.approx(want, abs=0.005), level
    # NLPD: SciPy's log density, and its expectation 0.5 log(2π var) + k²/2 on average.
    ref = -scipy.stats.norm.logpdf(sd, loc=mean, scale=np.sqrt(var)).mean()
    assert u.nlpd == pytest.approx(ref, rel=1e-12)
    assert u.nlpd == pytest.approx(np.mean(0.5 * np.log(2 * np.pi * var)) + k**2 / 2, abs=0.02)
    assert u.std_median == pytest.approx(np.median(np.sqrt(var)))
    assert u.error_median == pytest.approx(np.median(np.abs(sd - mean)))
    assert (u.n_cells, u.observed_fraction) == (N, 1.0)


def test_unobserved_cells_are_left_out(rng):
    mean, var = posterior(rng, 1000)
    sd = mean.copy()  # every observed cell is covered exactly
    var[:300] = 0.02  # "unknown": at the threshold or above
    sd[:300] = 1.0  # far outside their intervals, but not scored
    u = ev.uncertainty_scores(mean, var, sd, unknown_variance=0.02)
    assert (u.n_cells, u.observed_fraction) == (700, 0.7)
    assert u.coverage50 == u.coverage95 == 1.0 and u.error_median == 0.0
    everything = ev.uncertainty_scores(mean, var, sd)
    assert everything.coverage95 == pytest.approx(0.7)
    none = ev.uncertainty_scores(mean, var, sd, unknown_variance=1e-9)
    assert none.n_cells == 0 and none.observed_fraction == 0.0 and np.isnan(none.nlpd)


def test_interval_edges_by_hand():
    """Errors of 0.6 σ and 0.7 σ straddle the 50% half-width 0.674 σ; 1.9 σ and 2.0 σ
    straddle the 95% one, 1.960 σ; the 90% one, 1.645 σ, holds the first two."""
    var = np.full(4, 4e-6)  # σ = 2 mm
    err = np.array([0.6, 0.7, 1.9, 2.0]) * 2e-3
    u = ev.uncertainty_scores(np.zeros(4), var, err)
    assert (u.coverage50, u.coverage90, u.coverage95) == (0.25, 0.5, 0.75)


def test_uncertainty_scores_validation():
    with pytest.raises(InputError, match="equal"):
        ev.uncertainty_scores(np.zeros(3), np.ones(2), np.zeros(3))
    with pytest.raises(InputError, match="positive"):
        ev.uncertainty_scores(np.zeros(2), np.array([1.0, 0.0]), np.zeros(2))
    with pytest.raises(InputError, match="finite"):
        ev.uncertainty_scores(np.array([np.nan, 0.0]), np.ones(2), np.zeros(2))


def test_coverage_bounds_hold_the_coverage_of_any_truth_in_the_range(rng):
    mean, var = posterior(rng, 20_000)
    w = rng.uniform(0, 3e-3, len(mean))
    centre = mean + np.sqrt(var) * rng.standard_normal(len(mean))
    b = ev.coverage_bounds(mean, var, centre - w, centre + w)
    for t in (-1.0, -0.3, 0.0, 0.6, 1.0):  # truths anywhere in [centre - w, centre + w]
        c = ev.uncertainty_scores(mean, var, centre + t * w).coverage95
        assert b.lower <= c <= b.upper
    point = ev.coverage_bounds(mean, var, centre, centre)  # a known truth: both bounds equal it
    assert point.lower == point.upper == ev.uncertainty_scores(mean, var, centre).coverage95
    assert (b.n_cells, b.observed_fraction, b.level) == (len(mean), 1.0, 0.95)


def test_coverage_bounds_by_hand():
    """σ = 1 mm, so the 95% interval is mean ± 1.96 mm."""
    mean, var = np.zeros(4), np.full(4, 1e-6)
    lo = np.array([-1.0, -1.0, 1.5, 2.5]) * 1e-3
    hi = np.array([1.0, 2.5, 2.5, 3.0]) * 1e-3
    b = ev.coverage_bounds(mean, var, lo, hi)
    assert (b.lower, b.upper) == (0.25, 0.75)  # inside, straddling, straddling, outside
    assert ev.coverage_bounds(mean, var, lo, hi, unknown_variance=1e-7).n_cells == 0
    with pytest.raises(InputError, match="level"):
        ev.coverage_bounds(mean, var, lo, hi, level=1.0)
    with pytest.raises(InputError, match="truth_lo"):
        ev.coverage_bounds(mean, var, hi, lo)
