import math

import numpy as np
import pytest
import torch

from gpmap3d import GPMap, InputError
from gpmap3d.blocks import BlockGrid
from gpmap3d.exceptions import ConvergenceWarning
from gpmap3d.kernels import Hyperparameters, make_kernel
from gpmap3d.regularisation import curvature, default_prior, gradient_scale
from gpmap3d.training import default_starts, maximise_lml

from .conftest import BS, HP, RES
from .reference import kernel_matrix, log_marginal_likelihood

SPEC = "matern32*sparse"


def gp_samples(truth, n_gps=60, n=40, seed=0):
    """Independent noisy GP draws on random points: a problem with known answers."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(0, 0.1, (n_gps, n, 3))
    y = np.empty((n_gps, n))
    for i in range(n_gps):
        K = kernel_matrix(SPEC, X[i], X[i], truth) + truth["noise_std"] ** 2 * np.eye(n)
        y[i] = np.linalg.cholesky(K) @ rng.normal(size=n)
    return X, y, np.ones((n_gps, n), dtype=bool)


def naive_gradient(hp):
    """G = σ_f √(3κ) with κ = 3/ℓ_m² + (4π²/3)/ℓ_s² for matern32*sparse, by hand:
    c_m ≈ 1 − 3r²/(2ℓ_m²) and c_s ≈ 1 − (2π²/3) r²/ℓ_s² near 0."""
    kappa = 3 / hp["ell_m"] ** 2 + 4 * math.pi**2 / 3 / hp["ell_s"] ** 2
    return hp["sigma_f"] * math.sqrt(3 * kappa)


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        ("matern32", lambda h: 3 / h["ell_m"] ** 2),
        ("matern52", lambda h: 5 / (3 * h["ell_m"] ** 2)),
        ("se", lambda h: 1 / h["ell_m"] ** 2),
        ("sparse", lambda h: 4 * math.pi**2 / (3 * h["ell_s"] ** 2)),
        ("thinplate", lambda h: 6 / h["ell_s"] ** 2),
        ("matern32*sparse", lambda h: 3 / h["ell_m"] ** 2 + 4 * math.pi**2 / (3 * h["ell_s"] ** 2)),
    ],
)
def test_curvature_closed_forms(spec, expected):
    hp = dict(sigma_f=0.3, ell_m=0.07, ell_s=0.5, noise_std=1e-3)
    theta = {k: torch.tensor(v, dtype=torch.float64) for k, v in hp.items()}
    assert float(curvature(make_kernel(spec), theta)) == pytest.approx(expected(hp), rel=1e-6)


def test_paper_roughness_is_scale_free():
    k = make_kernel(SPEC)
    bunny = Hyperparameters()
    assert gradient_scale(k, bunny.to_dict()) == pytest.approx(
        naive_gradient(bunny.to_dict()), rel=3e-4
    )
    for grid in [(0.02, 0.2, 0.02), (0.1, 1.0, 0.1)]:
        g = gradient_scale(k, Hyperparameters.for_grid(*grid).to_dict())
        assert g == pytest.approx(gradient_scale(k, bunny.to_dict()), rel=1e-9)


def test_for_grid_defaults():
    assert Hyperparameters.for_grid(0.002, 0.02, 0.001) == Hyperparameters()  # exact
    hp = Hyperparameters.for_grid(0.02, 0.2, 0.02)
    assert hp.ell_m == pytest.approx(10 * 0.05894) and hp.ell_s == pytest.approx(10 * 0.06704)
    assert hp.sigma_f == pytest.approx(10 * 0.1078)
    assert hp.noise_std == pytest.approx(20 * 2.616e-4)
    with pytest.raises(InputError, match="block_size"):
        Hyperparameters.for_grid(0.02, -1.0, 0.02)
    with pytest.raises(InputError, match="gap"):
        Hyperparameters.for_grid(0.02, 0.2, 0.0)


def test_maximise_lml_recovers_known_hyperparameters():
    truth = dict(sigma_f=0.5, ell_m=0.05, ell_s=0.2, noise_std=0.02)
    X, y, valid = gp_samples(truth)
    start = Hyperparameters(sigma_f=1.5, ell_m=0.02, ell_s=0.2, noise_std=0.1)
    fit = maximise_lml(
        X,
        y,
        valid,
        kernel=make_kernel(SPEC),
        initial=start,
        train=("sigma_f", "ell_m", "noise_std"),
    )
    assert fit.success
    got = fit.hyperparameters
    assert got["ell_s"] == pytest.approx(start.ell_s)  # not trained, held fixed
    for name in ("sigma_f", "ell_m", "noise_std"):
        assert got[name] == pytest.approx(truth[name], rel=0.25), name
    assert fit.history[-1] > fit.history[0]
    # Without a prior the objective is the summed LML, checked against the naive formula.
    ref = sum(log_marginal_likelihood(SPEC, X[i], y[i], got) for i in range(len(X)))
    assert fit.history[-1] == pytest.approx(ref, rel=1e-6)
    assert fit.lml == pytest.approx(ref, rel=1e-9)
    assert fit.gradient == pytest.approx(naive_gradient(got), rel=1e-6)


def test_padding_does_not_change_the_objective():
    truth = dict(sigma_f=0.5, ell_m=0.05, ell_s=0.2, noise_std=0.02)
    X, y, valid = gp_samples(truth, n_gps=4, n=10)
    valid[1, 6:] = False
    X[1, 6:] = 99.0
    with pytest.warns(ConvergenceWarning):
        fit = maximise_lml(
            X, y, valid, kernel=make_kernel(SPEC), initial=Hyperparameters(**truth), maxiter=1
        )
    ref = sum(
        log_marginal_likelihood(SPEC, X[i][valid[i]], y[i][valid[i]], truth) for i in range(4)
    )
    assert fit.history[0] == pytest.approx(ref, rel=1e-9)


def test_regularised_objective_against_a_naive_reference():
    truth = dict(sigma_f=0.3, ell_m=0.06, ell_s=0.2, noise_std=0.004)  # inside the bounds
    X, y, valid = gp_samples(truth, n_gps=3, n=12, seed=3)
    kernel = make_kernel(SPEC)
    prior = default_prior(kernel, BlockGrid(0.01, 0.05), gap=0.01)
    start = Hyperparameters(**truth)
    with pytest.warns(ConvergenceWarning):
        fit = maximise_lml(
            X,
            y,
            valid,
            kernel=kernel,
            initial=start,
            train=("sigma_f", "ell_m", "ell_s", "noise_std"),
            prior=prior,
            bounds=prior.bounds,
            maxiter=1,
        )
    # Naive: LML + Σ −½ ((ln v − ln c) / s)² over G, ℓ_m, ℓ_s, σ_n, G by its closed form.
    lml = sum(log_marginal_likelihood(SPEC, X[i], y[i], truth) for i in range(3))
    values = {
        "gradient": naive_gradient(truth),
        **{k: truth[k] for k in ("ell_m", "ell_s", "noise_std")},
    }
    log_prior = sum(
        -0.5 * ((math.log(v) - math.log(prior.center[k])) / prior.log_std[k]) ** 2
        for k, v in values.items()
    )
    assert fit.history[0] == pytest.approx(lml + log_prior, rel=1e-7)
    assert log_prior < -0.1  # the prior term is really there
    # The prior is centred on the scale-aware start of that grid.
    scaled = Hyperparameters.for_grid(0.01, 0.05, 0.01)
    assert prior.center["ell_m"] == scaled.ell_m and prior.center["noise_std"] == scaled.noise_std


def test_bounds_are_respected():
    truth = dict(sigma_f=0.5, ell_m=0.05, ell_s=0.2, noise_std=0.02)
    X, y, valid = gp_samples(truth, n_gps=20, n=30)
    box = {
        "gradient": (2.0, 3.0),
        "ell_m": (0.08, 0.1),
        "ell_s": (0.05, 0.06),
        "noise_std": (0.03, 0.04),
    }
    fit = maximise_lml(
        X,
        y,
        valid,
        kernel=make_kernel(SPEC),
        initial=Hyperparameters(**truth),
        train=("sigma_f", "ell_m", "ell_s", "noise_std"),
        bounds=box,
    )
    got = fit.hyperparameters
    tol = 1 + 1e-9
    for k in ("ell_m", "ell_s", "noise_std"):
        lo, hi = box[k]
        assert lo / tol <= got[k] <= hi * tol, k
    assert 2.0 / tol <= fit.gradient <= 3.0 * tol
    # The truth lies outside every box, so the fit ends on the boundary of some.
    ends = [got[k] / box[k][0] - 1 for k in ("ell_m", "ell_s", "noise_std")]
    ends += [1 - got[k] / box[k][1] for k in ("ell_m", "ell_s", "noise_std")]
    assert min(abs(e) for e in ends) < 1e-6
    assert fit.bounds == box


def _two_starts(truth: dict):
    """A good start (the truth) and a bad one, the kernel, every name and a wide box."""
    good = Hyperparameters(**truth)
    bad = Hyperparameters(sigma_f=0.5, ell_m=0.004, ell_s=0.02, noise_std=0.3)
    box = {
        "gradient": (0.1, 1e3),
        "ell_m": (1e-3, 1.0),
        "ell_s": (1e-2, 1.0),
        "noise_std": (1e-3, 1.0),
    }
    return good, bad, make_kernel(SPEC), ("sigma_f", "ell_m", "ell_s", "noise_std"), box


def test_multi_start_picks_the_best():
    truth = dict(sigma_f=0.5, ell_m=0.05, ell_s=0.2, noise_std=0.02)
    X, y, valid = gp_samples(truth, n_gps=20, n=30, seed=4)
    good, bad, kernel, every, box = _two_starts(truth)
    common = dict(kernel=kernel, train=every, bounds=box)
    fit = maximise_lml(X, y, valid, initial=[bad, good], maxiter=40, **common)
    screened = [s["objective"] for s in fit.starts]
    assert len(screened) == 2 and screened[1] > screened[0]
    assert fit.initial == pytest.approx(good.to_dict(), rel=1e-9)
    assert fit.history[-1] >= max(screened) - 1e-9
    # Each screened objective is the objective after a short run from that start alone.
    with pytest.warns(ConvergenceWarning):
        alone = maximise_lml(X, y, valid, initial=bad, maxiter=10, **common)
    assert screened[0] == pytest.approx(alone.history[-1], rel=1e-9)
    # The chosen fit is at least as good as a whole run from either start alone.
    for start in (bad, good):
        single = maximise_lml(X, y, valid, initial=start, maxiter=40, **common)
        assert fit.history[-1] >= single.history[-1] - 1e-6 * abs(single.history[-1])
    # A start moves the trained names only: untrained ones keep the first start's values.
    held = maximise_lml(
        X, y, valid, kernel=kernel, initial=[bad, good], train=["noise_std"], maxiter=5
    )
    assert held.hyperparameters["ell_m"] == pytest.approx(bad.ell_m)


@pytest.mark.filterwarnings("ignore::gpmap3d.exceptions.ConvergenceWarning")
def test_heldout_terms_choose_the_start():
    """With validation GPs the start is chosen by their log marginal likelihood, which
    equals a naive float64 reference at the fitted values."""
    truth = dict(sigma_f=0.5, ell_m=0.05, ell_s=0.2, noise_std=0.02)
    X, y, valid = gp_samples(truth, n_gps=12, n=30, seed=5)
    Xv, yv, vv = gp_samples(truth, n_gps=4, n=30, seed=6)
    good, bad, kernel, every, box = _two_starts(truth)
    fit = maximise_lml(
        X,
        y,
        valid,
        kernel=kernel,
        initial=[bad, good],
        train=every,
        bounds=box,
        maxiter=30,
        validation=(Xv, yv, vv),
    )
    held = [s["heldout"] for s in fit.starts]
    assert held[1] > held[0] and fit.initial == pytest.approx(good.to_dict(), rel=1e-9)
    naive = sum(log_marginal_likelihood(SPEC, Xv[i], yv[i], fit.hyperparameters) for i in range(4))
    assert fit.heldout_lml == pytest.approx(naive, rel=1e-7)
    # Without validation GPs nothing is held out.
    alone = maximise_lml(
        X, y, valid, kernel=kernel, initial=[bad, good], train=every, bounds=box, maxiter=12
    )
    assert math.isnan(alone.heldout_lml) and all(math.isnan(s["heldout"]) for s in alone.starts)


def test_default_starts():
    k = make_kernel(SPEC)
    grid = BlockGrid(0.02, 0.2)
    starts = default_starts(None, k, grid, 0.02)
    scaled = Hyperparameters.for_grid(0.02, 0.2, 0.02)
    assert starts[0] == scaled
    assert len(starts) == 5  # the scale-aware start is not repeated
    g = [gradient_scale(k, s.to_dict()) for s in starts]
    assert g == pytest.approx([g[0]] * 5, rel=1e-9)  # halved / doubled at the same roughness
    assert [s.ell_m for s in starts] == pytest.approx([0.5894, 0.2947, 1.1788, 0.5894, 0.5894])
    assert [s.noise_std for s in starts[3:]] == pytest.approx(
        [0.1 * scaled.noise_std, 10 * scaled.noise_std]
    )
    mine = Hyperparameters(sigma_f=1.0, ell_m=1.0, ell_s=2.0, noise_std=0.05)
    assert default_starts(mine, k, grid, 0.02)[:2] == [mine, scaled]


def test_gpmap_fit_hyperparameters(small_scans):
    start = {**HP, "noise_std": 5e-3, "ell_m": 0.1}
    m = GPMap(RES, BS, hyperparameters=start)
    fit = m.fit_hyperparameters(small_scans, max_blocks=64, maxiter=30).hyperparameter_fit_
    assert fit.history[-1] > fit.history[0]
    assert m.hyperparameters == fit.hyperparameters
    # By default only the noise is trained; the rest stay at the start (G is chosen by
    # held-out occupancy log-loss only on request: test_gradient_selection.py).
    assert fit.trained == ("noise_std",)
    for k in ("sigma_f", "ell_m", "ell_s"):
        assert fit.hyperparameters[k] == pytest.approx(start[k], rel=1e-9), k
    assert fit.gradient_selection is None
    assert fit.n_blocks <= 64 and fit.n_points > 0
    lo, hi = fit.bounds["noise_std"]
    # gap/1000 .. gap/2 with the default gap, half a cell
    assert m.gap == RES / 2
    assert (lo, hi) == pytest.approx((m.gap / 1000, m.gap / 2))
    assert lo <= fit.hyperparameters["noise_std"] <= hi * (1 + 1e-9)
    # Starts differ in the noise only: the start's, the scale-aware one's, x0.1 and x10;
    # the one continued has the highest log marginal likelihood on the held-out quarter
    # of the sampled blocks.
    assert len(fit.starts) == 4 and fit.initial in [s["initial"] for s in fit.starts]
    held = [s["heldout"] for s in fit.starts]
    assert np.isfinite(held).all() and fit.initial == fit.starts[int(np.argmax(held))]["initial"]
    assert np.isfinite(fit.heldout_lml)
    # Seeded: the same call gives the same answer.
    again = (
        GPMap(RES, BS, hyperparameters=start)
        .fit_hyperparameters(small_scans, max_blocks=64, maxiter=30)
        .hyperparameter_fit_
    )
    assert again.hyperparameters == fit.hyperparameters
    # Training the lengths too holds the prior's rms gradient G (sigma_f follows them)
    # and keeps them between one block and the extended-block diagonal.
    lengths = (
        GPMap(RES, BS, hyperparameters=start)
        .fit_hyperparameters(
            small_scans, max_blocks=64, maxiter=30, train=["ell_m", "ell_s", "noise_std"]
        )
        .hyperparameter_fit_
    )
    assert lengths.gradient == pytest.approx(gradient_scale(m.kernel, start), rel=1e-6)
    for k in ("ell_m", "ell_s"):
        assert BS * (1 - 1e-9) <= lengths.hyperparameters[k] <= 3 * np.sqrt(3) * BS * (1 + 1e-9)
    assert len(lengths.starts) == 6
    # The fitted map still works.
    m.update(*small_scans[0])
    assert np.isfinite(m.cells().mean).all()


def test_fit_respects_bounds_and_validates(small_scans):
    m = GPMap(RES, BS, hyperparameters=HP)
    fit = m.fit_hyperparameters(
        small_scans,
        max_blocks=16,
        maxiter=20,
        train=["noise_std"],
        bounds={"noise_std": (1e-3, 2e-3)},
    ).hyperparameter_fit_
    assert 1e-3 <= fit.hyperparameters["noise_std"] <= 2e-3
    assert fit.hyperparameters["sigma_f"] == pytest.approx(HP["sigma_f"], rel=1e-9)
    with pytest.raises(InputError, match="train"):
        m.fit_hyperparameters(small_scans, train=["alpha"])
    with pytest.raises(InputError, match="gradient"):
        m.fit_hyperparameters(small_scans, bounds={"sigma_f": (0.1, 1.0)})
    with pytest.raises(InputError, match="low < high"):
        m.fit_hyperparameters(small_scans, bounds={"ell_m": (0.1, 0.01)})
    with pytest.raises(InputError, match="unknown bound"):
        m.fit_hyperparameters(small_scans, bounds={"ell": (0.01, 0.1)})
    with pytest.raises(InputError, match="scan 1"):
        m.fit_hyperparameters([small_scans[0], (np.full((3, 3), np.nan), [0, 0, 0])])
    with pytest.raises(InputError, match="no scans"):
        m.fit_hyperparameters([])


def test_training_gradients_flow_through_jitter():
    # Duplicated inputs force the jitter ladder; the objective stays finite and differentiable.
    X = np.zeros((1, 3, 3))
    y = np.zeros((1, 3))
    fit = maximise_lml(
        X,
        y,
        np.ones((1, 3), bool),
        kernel=make_kernel(SPEC),
        initial=Hyperparameters(noise_std=1e-9),
        train=("sigma_f",),
        maxiter=50,
    )
    assert np.isfinite(fit.history).all()
    assert torch.get_default_dtype() == torch.float32  # the library never changes global state
