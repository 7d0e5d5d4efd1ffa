"""Choice of the prior's rms gradient G by held-out occupancy log-loss (issue 12 item 7)."""

import dataclasses

import numpy as np
import pytest
import scipy.optimize
import scipy.special

from gpmap3d import GPMap, InputError
from gpmap3d import gradientselect as gs
from gpmap3d.blocks import BlockGrid
from gpmap3d.datasets import synthetic
from gpmap3d.kernels import Hyperparameters, make_kernel
from gpmap3d.regularisation import gradient_scale
from gpmap3d.scans import Scan, training_data
from gpmap3d.training import fit_hyperparameters
from gpmap3d.trainingdata import labelled_rays, sample_problem

from .reference import exact_gp

SPEC = "matern32*sparse"
RES, BS, GAP = 0.01, 0.05, 0.005
HP = dict(sigma_f=0.3, ell_m=0.08, ell_s=0.12, noise_std=1e-3)


def demo(n_scans=2, n_rays=(40, 40), seed=0):
    scans = synthetic.demo_scans(n_scans=n_scans, n_rays=n_rays, noise_std=2e-4, seed=seed)
    return [Scan.from_arrays(p, o, gap=GAP) for p, o in scans]


def problem_of(scans, cap, seed=0, max_blocks=12):
    rng = np.random.default_rng(seed)
    kept, xyz, occ = labelled_rays(scans, RES, 40, rng, depth=5.0)
    grid = BlockGrid(RES, BS)
    p = sample_problem(
        kept,
        xyz,
        occ,
        grid=grid,
        gap=GAP,
        cap=cap,
        chunking="compact",
        max_blocks=max_blocks,
        rng=rng,
    )
    return kept, p


def naive_bcm(scans, xyz, hp):
    """Each scan's points in the 27 blocks around a cell's block, one exact GP per scan
    (no chunking), BCM over scans: by hand, from the formulas."""
    prior = hp["sigma_f"] ** 2
    mean, var = np.empty(len(xyz)), np.empty(len(xyz))
    for i, x in enumerate(xyz):
        b = np.floor(x / BS)
        xi, lam = 0.0, 1.0 / prior
        for s in scans:
            X, y = training_data(s, GAP)
            near = (np.abs(np.floor(X / BS) - b) <= 1).all(1)
            if not near.any():
                continue
            m, v, _ = exact_gp(SPEC, X[near], y[near], x[None], hp)
            v = np.clip(v, 1e-12 * prior, prior)
            xi += m[0] / v[0]
            lam += 1.0 / v[0] - 1.0 / prior
        mean[i], var[i] = xi / lam, 1.0 / lam
    return mean, var


def test_fused_posterior_matches_a_naive_reference():
    scans = demo(n_rays=(30, 30))
    kept, p = problem_of(scans, cap=None, max_blocks=4)
    mean, var = gs.fused_posterior(p, make_kernel(SPEC), HP, "bcm")
    ref_mean, ref_var = naive_bcm(kept, p.xyz, HP)
    assert len(p.xyz) >= 8
    np.testing.assert_allclose(mean, ref_mean, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(var, ref_var, rtol=1e-6)


@pytest.mark.parametrize("fusion", ["bcm", "rbcm", "gpoe"])
def test_fused_posterior_equals_the_map_at_the_labelled_cells(fusion):
    """The same chunks (compact, capped) fused the same way as a float64 map of the kept rays."""
    scans = demo()
    kept, p = problem_of(scans, cap=25)
    assert p.n_gps > 3 * len(np.unique(p.group))  # the cap splits the extended blocks
    m = GPMap(
        RES, BS, hyperparameters=HP, gap=GAP, max_points_per_gp=25, fusion=fusion, dtype="float64"
    )
    for s in kept:
        m.update(s.points, s.origins)
    mean, var = gs.fused_posterior(p, m.kernel, HP, fusion)
    ref = m.predict(p.xyz)
    np.testing.assert_allclose(mean, ref.mean, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(var, ref.var, rtol=1e-6)


def test_heldout_log_loss_matches_a_scipy_reference():
    rng = np.random.default_rng(3)
    n = 400
    occ = rng.random(n) < 0.5
    mean = np.where(occ, 1.0, -1.0) * rng.uniform(0, 0.02, n) + rng.normal(0, 0.01, n)
    var = rng.uniform(1e-5, 4e-4, n)
    prior = 5e-4
    folds = rng.random(n) < 0.5
    losses = gs.heldout_log_loss(mean, var, occ, prior, RES, folds)

    def probability(params, idx):
        a, b = params
        w = 1.0 - var[idx] / prior
        return scipy.special.ndtr((a * mean[idx] + b * w) / np.sqrt(1.0 + a * a * var[idx]))

    ref = np.empty(n)
    for train in (folds, ~folds):

        def nll(params, train=train):
            p = np.clip(probability(params, train), 1e-300, 1 - 1e-16)
            return -np.sum(np.where(occ[train], np.log(p), np.log1p(-p)))

        res = scipy.optimize.minimize(
            nll,
            [100.0, 0.0],
            method="Nelder-Mead",
            options={"xatol": 1e-8, "fatol": 1e-10, "maxiter": 4000},
        )
        p = probability(res.x, ~train)
        ref[~train] = -np.where(occ[~train], np.log(p), np.log1p(-p))
    np.testing.assert_allclose(losses.mean(), ref.mean(), rtol=1e-4)


def _selection(noise_std, seed=0, scans=None, factors=(1 / 16, 1 / 4, 1, 4), max_blocks=16):
    hp = Hyperparameters(**{**HP, "noise_std": noise_std})
    g0 = gradient_scale(make_kernel(SPEC), HP)
    return gs.select_gradient(
        demo(n_scans=3) if scans is None else scans,
        kernel=make_kernel(SPEC),
        hyperparameters=hp,
        grid=BlockGrid(RES, BS),
        gap=GAP,
        candidates=[g0 * f for f in factors],
        rays_per_scan=60,
        max_blocks=max_blocks,
        seed=seed,
    )


def test_precise_targets_choose_a_low_gradient_noisy_ones_a_high_one():
    """With precise targets (σ_n 10⁻⁵ m) the field's mean alone classifies the labelled
    cells and a prior variance only blurs the PLSC: the smallest G wins. With an assumed
    noise of 4 gaps, a small σ_f has a signal-to-noise ratio far below 1, the mean
    shrinks to the prior 0 and cannot tell free from occupied, while a large σ_f gives
    the far cells a variance that pushes them to p = 0.5: an interior G wins."""
    factors = (1 / 32, 1 / 8, 1 / 2, 2)
    low = _selection(1e-5, factors=factors)
    assert low.chosen == low.candidates[0]
    assert low.log_loss[0] < low.log_loss[-1] - 0.1
    high = _selection(4 * GAP, factors=factors)
    assert high.chosen in high.candidates[1:3]
    assert min(high.log_loss) < min(high.log_loss[0], high.log_loss[-1]) - 0.02


def test_selection_is_deterministic_under_its_seed():
    scans = demo(n_scans=3)
    kw = dict(scans=scans, factors=(1 / 4, 1), max_blocks=8)
    a, b = _selection(1e-3, seed=5, **kw), _selection(1e-3, seed=5, **kw)
    assert dataclasses.replace(a, seconds=0) == dataclasses.replace(b, seconds=0)
    c = _selection(1e-3, seed=6, **kw)
    assert c.log_loss != a.log_loss


@pytest.mark.filterwarnings("ignore::gpmap3d.exceptions.ConvergenceWarning")
def test_fit_hyperparameters_records_the_selection_when_asked():
    scans = [(s.points, s.origins) for s in demo(n_scans=3)]
    kernel, grid = make_kernel(SPEC), BlockGrid(RES, BS)
    start = Hyperparameters(**HP)
    common = dict(
        kernel=kernel, initial=start, grid=grid, gap=GAP, max_blocks=16, maxiter=5, starts=[start]
    )
    on = fit_hyperparameters(scans, select_gradient=True, **common)
    sel = on.gradient_selection
    assert len(sel["candidates"]) == len(gs.GRADIENT_FACTORS) == len(sel["log_loss"])
    assert sel["chosen"] == sel["candidates"][int(np.argmin(sel["log_loss"]))]
    assert on.gradient == pytest.approx(sel["chosen"])
    assert gradient_scale(kernel, on.hyperparameters) == pytest.approx(sel["chosen"], rel=1e-6)
    off = fit_hyperparameters(scans, **common)  # the default: no selection
    assert off.gradient_selection is None
    assert off.gradient == pytest.approx(gradient_scale(kernel, HP), rel=1e-6)
    assert off.hyperparameters["noise_std"] == on.hyperparameters["noise_std"]
    given = fit_hyperparameters(
        scans, select_gradient=True, gradient_candidates=[0.5, 2.0], **common
    )
    assert given.gradient_selection["candidates"] == [0.5, 2.0]


def test_bad_options_are_clear_errors():
    scans = [(s.points, s.origins) for s in demo(n_scans=2)]
    common = dict(
        kernel=make_kernel(SPEC), grid=BlockGrid(RES, BS), gap=GAP, max_blocks=8, maxiter=2
    )
    with pytest.raises(InputError, match="select_gradient"):
        fit_hyperparameters(scans, select_gradient="yes", **common)
    with pytest.raises(InputError, match="sigma_f"):
        fit_hyperparameters(scans, select_gradient=True, train=["sigma_f"], **common)
    ss = demo(n_scans=2)
    hp = Hyperparameters(**HP)
    kw = dict(kernel=make_kernel(SPEC), hyperparameters=hp, grid=BlockGrid(RES, BS), gap=GAP)
    with pytest.raises(InputError, match="candidates"):
        gs.select_gradient(ss, candidates=[1.0, -2.0], **kw)
    with pytest.raises(InputError, match="candidates"):
        gs.select_gradient(ss, candidates=[], **kw)
    with pytest.raises(InputError, match="depth"):
        gs.select_gradient(ss, depth=0.5, **kw)
    with pytest.raises(InputError, match="fusion"):
        gs.select_gradient(ss, fusion="mean", **kw)


def test_the_gp_budget_bounds_the_cost_of_a_candidate():
    scans = demo(n_scans=3)
    rng = np.random.default_rng(0)
    kept, xyz, occ = labelled_rays(scans, RES, 60, rng, depth=5.0)
    kw = dict(grid=BlockGrid(RES, BS), gap=GAP, cap=25, chunking="compact", max_blocks=64)
    full = sample_problem(kept, xyz, occ, rng=np.random.default_rng(1), **kw)
    small = sample_problem(
        kept, xyz, occ, max_gps=full.n_gps // 3, rng=np.random.default_rng(1), **kw
    )
    assert small.n_gps <= full.n_gps // 3 < full.n_gps
    # The budget keeps whole blocks, the first ones of the same random order.
    assert set(map(tuple, small.xyz)) <= set(map(tuple, full.xyz))
    one = sample_problem(kept, xyz, occ, max_gps=1, rng=np.random.default_rng(1), **kw)
    assert len(np.unique(one.group)) >= 1 and one.n_gps >= 1
