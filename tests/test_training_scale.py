"""Training away from the bunny's scale: exact scale equivariance and a map that meshes."""

import numpy as np
import pytest

from gpmap3d import GPMap
from gpmap3d.kernels import Hyperparameters

SCALE = 10.0
RES, BLOCK, GAP = 0.004, 0.02, 0.001


def fit(scans, s, **options):
    # The scale-aware defaults of this grid (what GPMap starts from without hyperparameters).
    hp = Hyperparameters.for_grid(RES * s, BLOCK * s, GAP * s)
    m = GPMap(RES * s, BLOCK * s, gap=GAP * s, hyperparameters=hp)
    scaled = [(p * s, o * s) for p, o in scans]
    return m.fit_hyperparameters(scaled, max_blocks=48, maxiter=25, **options)


def test_fit_is_scale_equivariant_and_the_scaled_map_meshes(scene, small_scans):
    lengths = dict(train=["ell_m", "ell_s", "noise_std"])
    base = fit(small_scans, 1.0, **lengths).hyperparameter_fit_
    big = fit(small_scans, SCALE, **lengths).hyperparameter_fit_
    # The grid, the gap, the bounds and the prior all scale with the scene, so every
    # length comes out 10x larger (the log-likelihood only shifts by a constant; the
    # optimiser's stopping tests see round-off, hence 2e-3).
    for k, v in base.hyperparameters.items():
        assert big.hyperparameters[k] == pytest.approx(SCALE * v, rel=2e-3), k
    assert big.gradient == pytest.approx(base.gradient, rel=2e-3)
    for k, (lo, hi) in big.bounds.items():
        assert lo <= big.hyperparameters.get(k, big.gradient) * (1 + 1e-9), k
        assert big.hyperparameters.get(k, big.gradient) <= hi * (1 + 1e-9), k
        ref_lo, ref_hi = base.bounds[k]
        assert (lo, hi) == pytest.approx(
            (ref_lo, ref_hi) if k == "gradient" else (SCALE * ref_lo, SCALE * ref_hi)
        )
    # Length-scales between one block and the extended-block diagonal.
    ext = 3 * np.sqrt(3) * BLOCK * SCALE
    for k in ("ell_m", "ell_s"):
        assert BLOCK * SCALE * (1 - 1e-9) <= big.hyperparameters[k] <= ext * (1 + 1e-9)
    # The map trained by default (the noise) at 10x scale meshes the scene: vertices on
    # the true surface, as at the bunny's scale.
    m = fit(small_scans, SCALE)
    assert m.hyperparameter_fit_.trained == ("noise_std",)
    for p, o in small_scans:
        m.update(p * SCALE, o * SCALE)
    mesh = m.mesh()
    assert len(mesh.faces) > 200
    sd = SCALE * scene.signed_distance(mesh.vertices / SCALE)
    assert np.median(np.abs(sd)) < 0.25 * RES * SCALE
    # Without the scale-aware defaults (the bunny's values at 10x the scale) it does not.
    bunny = GPMap(RES * SCALE, BLOCK * SCALE, gap=GAP * SCALE, hyperparameters=Hyperparameters())
    for p, o in small_scans:
        bunny.update(p * SCALE, o * SCALE)
    assert len(bunny.mesh().faces) < len(mesh.faces) / 10


def test_default_map_is_scale_free(small_scans):
    """At its defaults (gap half a cell, hyperparameters for the grid) a map of a scene
    scaled by s is the map of the scene scaled by s: means × s, variances × s². The old
    fixed 1 mm gap broke this (the virtual points did not move with the scene)."""
    assert GPMap().gap == 0.001  # the paper's gap at the paper's cells
    assert GPMap(0.1, 1.0).gap == pytest.approx(0.05)
    maps = []
    for s in (1.0, SCALE):
        m = GPMap(RES * s, BLOCK * s, dtype="float64")
        assert m.gap == pytest.approx(RES * s / 2)
        for p, o in small_scans:
            m.update(p * s, o * s)
        maps.append(m)
    small, big = maps
    c = small.cells()
    mean, var = big.predict(c.xyz * SCALE)
    np.testing.assert_allclose(mean, SCALE * c.mean, rtol=1e-6, atol=1e-9 * SCALE)
    np.testing.assert_allclose(var, SCALE**2 * c.var, rtol=1e-6)
