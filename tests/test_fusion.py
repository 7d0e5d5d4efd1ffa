"""Fusion rules, compact chunking and self-calibrated occupancy, against naive references."""

import numpy as np
import pytest
from scipy.stats import norm

from gpmap3d import GPMap, InputError
from gpmap3d.blocks import decode, extended_members, make_chunks, morton
from gpmap3d.config import settings
from gpmap3d.occupancy import SelfCalibration, fit_plsc, ray_samples

from .conftest import BS, HP, RES
from .reference import cell_centres, exact_gp, training_points

SPEC = "matern32*sparse"
GAP = 0.001
CAP = 40


def naive_fusion(scans, fusion, chunking, keys):
    """Per-cell fusion of every chunk of every scan, by np.linalg.solve GPs (float64).

    BCM: λ = λ0 + Σ (1/σ² − λ0); robust BCM: the same with weights β = ½ log(σ0²/σ²);
    gPoE: per scan and block, λ_s = Σ β̃/σ², ξ_s = Σ β̃ μ/σ² with β̃ = β / Σβ, then BCM
    over scans. Returns {key: (mean, var)}.
    """
    lam0 = 1 / HP["sigma_f"] ** 2
    state = {tuple(k): (0.0, lam0) for k in keys}
    rng = np.random.default_rng(0)
    for points, origin in scans:
        X, y = training_points(points, origin, GAP)
        cells = np.floor(X / RES).astype(np.int64)
        targets, members = extended_members(np.floor_divide(cells, round(BS / RES)))
        chunks = make_chunks(
            targets, members, CAP, rng, point_cells=cells if chunking == "compact" else None
        )
        block_keys = decode(chunks.block_codes)
        for b, key in enumerate(map(tuple, block_keys)):
            if key not in state:
                continue
            parts = []
            for c in np.flatnonzero(chunks.chunk_block == b):
                idx = chunks.members[c, : chunks.sizes[c]]
                mean, var, _ = exact_gp(SPEC, X[idx], y[idx], cell_centres(key, BS, RES), HP)
                beta = np.maximum(0.5 * np.log(HP["sigma_f"] ** 2 / var), 0.0)
                parts.append((mean, var, np.ones_like(var) if fusion == "bcm" else beta))
            w = np.array([p[2] for p in parts])
            if fusion == "gpoe":
                total = w.sum(0)
                w = np.where(total > 0, w / np.where(total > 0, total, 1), 0.0)
            xi, lam = state[key]
            for (mean, var, _), wk in zip(parts, w, strict=True):
                xi, lam = xi + wk * mean / var, lam + wk * (1 / var - lam0)
            state[key] = (xi, lam)
    return {k: (xi / lam, 1 / lam) for k, (xi, lam) in state.items()}


@pytest.mark.parametrize(
    ("fusion", "chunking"), [("rbcm", "compact"), ("gpoe", "compact"), ("rbcm", "random")]
)
def test_fusion_equals_naive_reference(small_scans, fusion, chunking):
    scans = small_scans[:2]
    m = GPMap(
        RES,
        BS,
        dtype="float64",
        hyperparameters=HP,
        gap=GAP,
        max_points_per_gp=CAP,
        fusion=fusion,
        chunking=chunking,
        seed=0,
    )
    for p, o in scans:
        m.update(p, o)
    assert m.last_update_.n_chunks > m.last_update_.n_blocks  # the cap splits blocks
    keys = m.block_keys[np.random.default_rng(1).choice(m.n_blocks, 5, replace=False)]
    want = naive_fusion(scans, fusion, chunking, keys)
    for key in keys:
        got = m.predict(cell_centres(key, BS, RES))
        mean, var = want[tuple(key)]
        np.testing.assert_allclose(got.mean, mean, rtol=1e-7, atol=1e-12)
        np.testing.assert_allclose(got.var, var, rtol=1e-7)


def test_defaults_and_block_updates():
    m = GPMap()
    assert (m.fusion, m.chunking) == ("bcm", "compact")
    assert GPMap(update="block").fusion == "bcm"
    with pytest.raises(InputError, match="fusion"):
        GPMap(update="block", fusion="rbcm")
    with pytest.raises(InputError, match="fusion"):
        GPMap(fusion="poe")
    with pytest.raises(InputError, match="chunking"):
        GPMap(chunking="kd")


def test_morton_interleaves_bits():
    rng = np.random.default_rng(0)
    ijk = rng.integers(-(2**20), 2**20, (200, 3))

    def naive(v):
        u = [int(a) + 2**20 for a in v]
        return sum(
            ((u[axis] >> bit) & 1) << (3 * bit + axis) for bit in range(21) for axis in range(3)
        )

    assert morton(ijk).tolist() == [naive(v) for v in ijk]


def test_compact_chunks_are_balanced_and_compact():
    rng = np.random.default_rng(2)
    n = 900
    cells = rng.integers(0, 60, (n, 3))
    groups = np.repeat([5, 9], n)
    points = np.tile(np.arange(n), 2)
    compact = make_chunks(groups, points, 100, rng, point_cells=cells)
    shuffled = make_chunks(groups, points, 100, np.random.default_rng(3))
    for ch in (compact, shuffled):
        assert ch.sizes.max() - ch.sizes.min() <= 1 and ch.sizes.max() <= 100
        for b in range(2):  # every point of a group in exactly one of its chunks
            mem = ch.members[ch.chunk_block == b]
            assert sorted(mem[mem >= 0].tolist()) == list(range(n))

    def spread(ch):  # mean per-chunk variance of the cell coordinates
        return np.mean([cells[r[r >= 0]].var(0).sum() for r in ch.members])

    assert spread(compact) < 0.5 * spread(shuffled)


def test_ray_samples_label_cells_by_their_position_on_the_ray():
    # Rays along +x from the origin to a wall at x = 0.5: cells before the wall are free.
    rng = np.random.default_rng(4)
    hits = np.column_stack([np.full(500, 0.5), rng.uniform(-0.2, 0.2, (500, 2))])
    origins = np.zeros_like(hits)
    xyz, occupied = ray_samples(hits, origins, 0.01, 300, rng)
    assert xyz.shape == (750, 3) and occupied.sum() > 0 and (~occupied).sum() > 0
    frac = xyz / 0.01 - 0.5
    np.testing.assert_allclose(frac, np.round(frac), atol=1e-9)  # cell centres
    # Within a degree of +x, "along the ray" is x itself: occupied iff x >= 0.5 - res/2.
    straight = np.abs(xyz[:, 1:]).max(1) < 0.2 * np.tan(np.radians(1))
    if straight.any():
        np.testing.assert_array_equal(occupied[straight], xyz[straight, 0] >= 0.495)
    near = np.arange(750) < 600  # a near free and an occupied cell per hit, then far free
    assert np.all(xyz[~occupied, 0] < 0.5) and np.all(xyz[near & ~occupied, 0] > 0.5 - 0.06)
    # The far free cells spread along the whole ray, up to two cells before the wall.
    far = xyz[~near, 0]
    assert not occupied[~near].any() and far.min() < 0.1 and far.max() < 0.485


def test_reservoir_is_bounded_and_uniform_over_scans():
    cal = SelfCalibration(0.01, capacity=1000, per_scan=200, seed=0)
    rng = np.random.default_rng(5)
    for scan in range(20):  # scan s looks along +x from y = 10 s
        origins = np.tile(np.array([0.0, 10.0 * scan, 0.0]), (400, 1))
        hits = origins + np.column_stack([np.ones(400), rng.uniform(-0.2, 0.2, (400, 2))])
        cal.add(hits, origins)
    # 200 hits per scan give 500 cells: a near free and an occupied one each, 100 far free.
    assert len(cal.xyz) == 1000 and cal.n_seen == 20 * 500
    per_scan = np.bincount(np.round(cal.xyz[:, 1] / 10).astype(int), minlength=20)
    # 50 expected per scan; a multinomial's sd is ~7, so 25..75 is 3.5 sd.
    assert per_scan.min() > 25 and per_scan.max() < 75


def test_map_self_calibrates_plsc_on_its_own_samples(small_scans):
    m = GPMap(RES, BS, hyperparameters=HP, gap=GAP, ray_evidence=False)
    for p, o in small_scans:
        m.update(p, o)
    mean, var = m.predict(m.calibration.xyz)
    want = fit_plsc(
        mean,
        var,
        m.calibration.occupied,
        alpha0=10 / RES,
        beta0=0.0,
        prior_var=HP["sigma_f"] ** 2,
    )
    assert (m.occupancy_alpha, m.occupancy_beta) == pytest.approx(want, rel=1e-9)
    assert m.occupancy_beta != 0.0
    # The fitted parameters are PLSC with β faded by the explained prior share.
    xyz = m.cells().xyz[:500]
    mu, v = m.predict(xyz)
    w = np.clip(1 - v / HP["sigma_f"] ** 2, 0, 1)
    a, b = want
    np.testing.assert_allclose(
        m.occupancy(xyz), norm.cdf((a * mu + b * w) / np.sqrt(1 + a * a * v))
    )
    assert m.occupancy([[9.0, 9.0, 9.0]])[0] == 0.5  # never observed: unknown
    # A fixed α (or a fit to user labels) stops the self-calibration.
    fixed = GPMap(RES, BS, hyperparameters=HP, gap=GAP, occupancy_alpha=300.0)
    fixed.update(*small_scans[0])
    assert (fixed.occupancy_alpha, fixed.occupancy_beta) == (300.0, 0.0)


def test_mesh_threshold_follows_the_field_std_in_cells():
    m = GPMap(RES, BS, hyperparameters=HP)
    want = min(
        settings.surface_variance_ratio * HP["sigma_f"] ** 2,
        (settings.surface_std_cells * RES) ** 2,
    )
    assert m.surface_variance() == pytest.approx(want)
    assert m.surface_variance() < settings.surface_variance_ratio * HP["sigma_f"] ** 2


def test_self_calibration_survives_save_and_load(small_scans, tmp_path):
    """Saved mid-run and resumed, the map calibrates exactly as an unbroken run."""
    whole = GPMap(RES, BS, hyperparameters=HP, gap=GAP)
    part = GPMap(RES, BS, hyperparameters=HP, gap=GAP)
    for p, o in small_scans[:2]:
        whole.update(p, o)
        part.update(p, o)
    part.occupancy([[0.0, 0.0, 0.0]])  # fitted before saving: the fit is saved too
    part = GPMap.load(part.save(tmp_path / "m.gpmap"))
    np.testing.assert_array_equal(part.calibration.xyz, whole.calibration.xyz)
    for m in (whole, part):
        m.update(*small_scans[2])
    assert (part.occupancy_alpha, part.occupancy_beta) == (
        whole.occupancy_alpha,
        whole.occupancy_beta,
    )
    np.testing.assert_array_equal(part.calibration.occupied, whole.calibration.occupied)
    fixed = GPMap(RES, BS, hyperparameters=HP, gap=GAP, occupancy_alpha=300.0)
    fixed.update(*small_scans[0])
    again = GPMap.load(fixed.save(tmp_path / "f.gpmap"))
    assert (again.occupancy_alpha, again.occupancy_beta) == (300.0, 0.0)
