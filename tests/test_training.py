import numpy as np
import pytest
import torch

from gpmap3d import GPMap, InputError
from gpmap3d.exceptions import ConvergenceWarning
from gpmap3d.kernels import Hyperparameters, make_kernel
from gpmap3d.training import maximise_lml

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
    assert got["ell_s"] == start.ell_s  # not trained, held fixed
    for name in ("sigma_f", "ell_m", "noise_std"):
        assert got[name] == pytest.approx(truth[name], rel=0.25), name
    assert fit.history[-1] > fit.history[0]
    # The reported objective is the summed LML, checked against the naive formula.
    ref = sum(log_marginal_likelihood(SPEC, X[i], y[i], got) for i in range(len(X)))
    assert fit.history[-1] == pytest.approx(ref, rel=1e-6)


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


def test_gpmap_fit_hyperparameters(small_scans):
    start = {**HP, "noise_std": 5e-3, "ell_m": 0.1}
    m = GPMap(RES, BS, hyperparameters=start)
    fit = m.fit_hyperparameters(small_scans, max_blocks=64, maxiter=60).hyperparameter_fit_
    assert fit.history[-1] > fit.history[0]
    assert m.hyperparameters == fit.hyperparameters
    assert set(fit.trained) == {"sigma_f", "ell_m", "ell_s", "noise_std"}
    assert fit.n_blocks <= 64 and fit.n_points > 0
    assert all(v > 0 for v in fit.hyperparameters.values())
    # Seeded: the same call gives the same answer.
    again = (
        GPMap(RES, BS, hyperparameters=start)
        .fit_hyperparameters(small_scans, max_blocks=64, maxiter=60)
        .hyperparameter_fit_
    )
    assert again.hyperparameters == fit.hyperparameters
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
    assert fit.hyperparameters["sigma_f"] == HP["sigma_f"]
    with pytest.raises(InputError, match="train"):
        m.fit_hyperparameters(small_scans, train=["alpha"])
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
