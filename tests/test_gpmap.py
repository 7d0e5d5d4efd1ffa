"""GPMap against exact float64 references: the acceptance tests of the core method."""

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.stats import norm

from gpmap3d import GPMap, InputError, NotFittedError
from gpmap3d.blocks import decode, extended_members, make_chunks

from .conftest import BS, HP, RES
from .reference import cell_centres, exact_gp, extended_block_points, training_points

SPEC = "matern32*sparse"
GAP = 0.001
# The exact-reference tests run on every device present (CPU always; CUDA when there).
DEVICES = pytest.mark.parametrize(
    "device",
    [
        "cpu",
        pytest.param(
            "cuda",
            marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device"),
        ),
    ],
)


def exact_map(res=RES, bs=BS, **kw) -> GPMap:
    """A map for the exact-reference tests: float64, no chunking, the paper's BCM (and
    the module's hyperparameters and gap); ``kw`` overrides or adds to these."""
    options = dict(
        dtype="float64", hyperparameters=HP, max_points_per_gp=None, gap=GAP, fusion="bcm"
    )
    return GPMap(res, bs, **{**options, **kw})


def cells_of_block(m, key):
    """(mean, var) of every cell of block ``key`` via query at the cell centres."""
    xyz = cell_centres(key, m.block_size, m.resolution)
    return m.query(xyz)


def exact_block(points, origin, key, hp=HP, res=RES, bs=BS):
    X, y = training_points(points, origin, GAP)
    idx = extended_block_points(X, key, bs, res)
    mean, var, cov = exact_gp(SPEC, X[idx], y[idx], cell_centres(key, bs, res), hp)
    return mean, var, cov, len(idx)


def some_keys(m, n=6, seed=0):
    keys = m.block_keys
    return keys[np.random.default_rng(seed).choice(len(keys), min(n, len(keys)), replace=False)]


def assert_close(got, want, rtol=1e-8):
    scale = np.abs(want).max()
    np.testing.assert_allclose(got, want, rtol=rtol, atol=rtol * scale * 1e-3)


@DEVICES
def test_one_scan_equals_exact_gp_per_block(small_scans, device):
    points, origin = small_scans[0]
    m = exact_map(device=device)
    stats = m.update(points, origin).last_update_
    assert stats.n_chunks == stats.n_blocks == m.n_blocks and stats.jitter == 0
    for key in some_keys(m):
        mean, var, _, n = exact_block(points, origin, key)
        assert n > 0
        got = cells_of_block(m, key)
        assert_close(got.mean, mean)
        assert_close(got.var, var)


@DEVICES
def test_two_scans_equal_closed_form_cell_bcm(small_scans, device):
    (p1, o1), (p2, o2) = small_scans[:2]
    m = exact_map(device=device)
    m.update(p1, o1)
    m.update(p2, o2)
    lam0 = 1 / HP["sigma_f"] ** 2
    both = 0
    for key in some_keys(m, 10):
        xi, lam = 0.0, lam0
        for p, o in ((p1, o1), (p2, o2)):
            mean, var, _, n = exact_block(p, o, key)
            if n:  # Eqs. 21-22: xi += mu / s2, lam += 1 / s2 - lam0
                xi, lam = xi + mean / var, lam + 1 / var - lam0
                both += 1
        got = cells_of_block(m, key)
        assert_close(got.mean, xi / lam)
        assert_close(got.var, 1 / lam)
    assert both > 10  # some blocks were seen by both scans


@DEVICES
def test_block_update_equals_closed_form_information_fusion(small_scans, device):
    # A small lattice (3³ cells per block) keeps K** and Σ_t well conditioned for np.linalg.inv.
    res, bs = 0.005, 0.015
    hp = dict(sigma_f=0.1, ell_m=0.02, ell_s=0.05, noise_std=2e-3)
    (p1, o1), (p2, o2) = small_scans[:2]
    m = exact_map(res, bs, hyperparameters=hp, update="block", device=device)
    m.update(p1, o1)
    m.update(p2, o2)
    from .reference import kernel_matrix

    for key in some_keys(m, 6, seed=3):
        Xq = cell_centres(key, bs, res)
        Kss_inv = np.linalg.inv(kernel_matrix(SPEC, Xq, Xq, hp))
        Lam, xi = Kss_inv.copy(), np.zeros(len(Xq))
        for p, o in ((p1, o1), (p2, o2)):
            mean, _, cov, n = exact_block(p, o, key, hp, res, bs)
            if n:  # Eqs. 17-18
                S_inv = np.linalg.inv(cov)
                Lam += S_inv - Kss_inv
                xi += S_inv @ mean
        got = cells_of_block(m, key)
        cov_post = np.linalg.inv(Lam)
        np.testing.assert_allclose(got.mean, cov_post @ xi, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(got.var, np.diag(cov_post), rtol=1e-6, atol=1e-12)
        xi_m, Lam_m = m.block_information(key)
        np.testing.assert_allclose(Lam_m, Lam, rtol=1e-5, atol=1e-5 * np.abs(Lam).max())
        np.testing.assert_allclose(xi_m, xi, rtol=1e-5, atol=1e-5 * np.abs(xi).max())


@DEVICES
def test_chunked_blocks_equal_bcm_of_chunk_gps(small_scans, device):
    """With a cap, each block fuses its random chunks as separate experts (same seeded split)."""
    points, origin = small_scans[0]
    cap = 40
    m = exact_map(max_points_per_gp=cap, seed=7, device=device, chunking="random")
    stats = m.update(points, origin).last_update_
    assert stats.n_chunks > stats.n_blocks and stats.max_chunk <= cap
    # Reproduce the map's split with the same seeded generator.
    X, y = training_points(points, origin, GAP)
    pb = np.floor_divide(np.floor(X / RES).astype(np.int64), round(BS / RES))
    targets, members = extended_members(pb)
    chunks = make_chunks(targets, members, cap, np.random.default_rng(7))
    lam0 = 1 / HP["sigma_f"] ** 2
    keys = decode(chunks.block_codes)
    for b in np.random.default_rng(0).choice(chunks.n_blocks, 6, replace=False):
        Xq = cell_centres(keys[b], BS, RES)
        xi, lam = 0.0, lam0
        for c in np.flatnonzero(chunks.chunk_block == b):
            idx = chunks.members[c, : chunks.sizes[c]]
            mean, var, _ = exact_gp(SPEC, X[idx], y[idx], Xq, HP)
            xi, lam = xi + mean / var, lam + 1 / var - lam0
        got = cells_of_block(m, keys[b])
        assert_close(got.mean, xi / lam)
        assert_close(got.var, 1 / lam)


def test_single_block_with_all_data_equals_batch_gp():
    """All training points inside one extended block: that block is the batch GP on all of them."""
    rng = np.random.default_rng(3)
    key = np.array([2, -1, 0])
    centre = (key + 0.5) * BS
    d = rng.normal(size=(150, 3))
    pts = centre + 0.9 * BS * d / np.linalg.norm(d, axis=1, keepdims=True)  # a sphere of r=1.8 cm
    origin = centre + np.array([0.5, 0.0, 0.0])
    m = exact_map()
    m.update(pts, origin)
    X, y = training_points(pts, origin, GAP)
    assert len(extended_block_points(X, key, BS, RES)) == len(X)
    mean, var, _ = exact_gp(SPEC, X, y, cell_centres(key, BS, RES), HP)
    got = cells_of_block(m, key)
    assert_close(got.mean, mean)
    assert_close(got.var, var)


@given(st.permutations([0, 1, 2]), st.integers(0, 1000))
@settings(
    max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
def test_cell_fusion_does_not_depend_on_scan_order(small_scans, order, seed):
    ref = exact_map()
    for p, o in small_scans:
        ref.update(p, o)
    m = exact_map(seed=seed)
    for i in order:
        m.update(*small_scans[i])
    xyz = np.random.default_rng(seed).uniform(-0.1, 0.1, (2000, 3))
    a, b = ref.query(xyz), m.query(xyz)
    np.testing.assert_allclose(b.mean, a.mean, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(b.var, a.var, rtol=1e-9)


@given(
    st.lists(
        st.tuples(st.floats(-0.1, 0.1), st.floats(-0.1, 0.1), st.floats(-0.1, 0.1)),
        min_size=1,
        max_size=30,
    )
)
@settings(
    max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
def test_query_returns_the_containing_cell(mapped, mapped_table, pts):
    """A query returns the cell table's entry of the containing cell (the prior outside
    predicted blocks), and the occupancy is PLSC of that entry (Kim & Kim, Eq. 23)."""
    xyz = np.array(pts)
    a = mapped.query(xyz)
    ijk = np.floor(xyz / RES).astype(np.int64)
    want_mean, want_var = np.zeros(len(xyz)), np.full(len(xyz), HP["sigma_f"] ** 2)
    for i, key in enumerate(map(tuple, ijk)):
        if key in mapped_table:
            want_mean[i], want_var[i] = mapped_table[key]
    np.testing.assert_array_equal(a.mean, want_mean)
    np.testing.assert_array_equal(a.var, want_var)
    alpha, beta = mapped.occupancy_alpha, mapped.occupancy_beta
    gamma, eta = mapped.occupancy_weights
    w = np.clip(1 - want_var / HP["sigma_f"] ** 2, 0, 1)  # β fades to 0 at the prior
    z = (alpha * want_mean + beta * w) / np.sqrt(1 + alpha**2 * want_var)
    # The rays' counts at the cell centre: fewer where rays crossed, more where they ended.
    miss, hit = mapped.evidence.read((ijk + 0.5) * RES).T
    plsc = norm.cdf(z - gamma * np.log1p(miss) + eta * np.log1p(hit))
    np.testing.assert_allclose(mapped.occupancy(xyz), plsc, rtol=1e-12, atol=1e-300)


@pytest.fixture(scope="module")
def mapped_table(mapped):
    """{cell ijk: (mean, var)} of every predicted cell, from ``cells()`` (whole blocks)."""
    c = mapped.cells()
    ijk = np.floor(c.xyz / RES).astype(np.int64)
    return dict(zip(map(tuple, ijk), zip(c.mean, c.var, strict=True), strict=True))


@pytest.fixture(scope="module")
def mapped():
    from gpmap3d.datasets import synthetic

    scans = synthetic.demo_scans(n_scans=3, n_rays=(24, 24), noise_std=2e-4, seed=1)
    m = GPMap(RES, BS, dtype="float64", hyperparameters=HP, gap=GAP)
    for p, o in scans:
        m.update(p, o)
    return m


def test_unpredicted_cells_keep_the_prior(mapped):
    far = np.array([[5.0, 5.0, 5.0], [-3.0, 0.0, 1.0], [1e9, 0, 0]])
    mean, var = mapped.query(far)
    np.testing.assert_array_equal(mean, 0.0)
    np.testing.assert_array_equal(var, HP["sigma_f"] ** 2)
    np.testing.assert_array_equal(mapped.occupancy(far), 0.5)  # unknown is never occupied


def test_occupancy_inside_outside(mapped, scene):
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-0.1, 0.1, (20000, 3))
    sd = scene.signed_distance(xyz)
    _, var = mapped.query(xyz)
    known = var < 0.1 * mapped.prior_variance  # confident cells
    p = mapped.occupancy(xyz)
    # The labels put the boundary half a cell out (sd ≥ −res/2 is occupied), as the
    # self-calibration learns it; a cell two cells out is free.
    inside, outside = known & (sd > RES), known & (sd < -2 * RES)
    assert inside.sum() > 100 and outside.sum() > 50
    assert np.mean(p[inside] > 0.5) > 0.95
    assert np.mean(p[outside] < 0.5) > 0.95


def test_fit_occupancy_improves_likelihood(mapped, scene):
    rng = np.random.default_rng(1)
    xyz = rng.uniform(-0.1, 0.1, (5000, 3))
    labels = scene.signed_distance(xyz) >= -RES / 2

    def nll():
        p = np.clip(mapped.occupancy(xyz), 1e-12, 1 - 1e-12)
        return -np.mean(np.where(labels, np.log(p), np.log(1 - p)))

    a0, b0 = mapped.occupancy_alpha, mapped.occupancy_beta
    before = nll()
    try:
        alpha, _ = mapped.fit_occupancy(xyz, labels)
        assert alpha > 0 and nll() <= before
    finally:
        mapped.occupancy_alpha, mapped.occupancy_beta = a0, b0
    with pytest.raises(InputError, match="both occupied and free"):
        mapped.fit_occupancy(xyz[:10], np.ones(10, bool))


def test_block_mode_single_chunk_equals_cell_mode(small_scans):
    p, o = small_scans[0]
    a = exact_map()
    b = exact_map(update="block")
    a.update(p, o)
    b.update(p, o)
    ca, cb = a.cells(), b.cells()
    np.testing.assert_allclose(cb.xyz, ca.xyz)
    assert_close(cb.mean, ca.mean, rtol=1e-7)
    assert_close(cb.var, ca.var, rtol=1e-7)


def test_update_stats(small_scans):
    m = GPMap(RES, BS, dtype="float64", hyperparameters=HP)
    s = m.update(*small_scans[0]).last_update_
    assert s.scan == 0 and s.n_points == len(small_scans[0][0]) and s.n_train == 2 * s.n_points
    assert s.n_blocks == s.n_new_blocks == m.n_blocks and s.n_chunks >= s.n_blocks
    assert s.seconds >= s.predict_seconds > 0 and s.update_seconds >= 0
    s2 = m.update(*small_scans[1]).last_update_
    assert s2.scan == 1 and s2.n_new_blocks < s2.n_blocks and m.n_updates == 2
    assert set(s2.as_dict()) >= {"jitter", "n_chunks", "seconds"}


def test_jitter_is_reported():
    # Duplicate hits with almost no noise make K singular: the ladder must step in.
    pts = np.tile([[0.01, 0.01, 0.01]], (5, 1))
    m = GPMap(RES, BS, dtype="float64", hyperparameters={**HP, "noise_std": 1e-12})
    s = m.update(pts, [0.5, 0, 0]).last_update_
    assert s.jitter > 0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(resolution=0.0), "resolution"),
        (dict(resolution=-0.1), "resolution"),
        (dict(block_size=0.021), "whole multiple"),
        (dict(update="tree"), "update"),
        (dict(max_points_per_gp=0), "max_points_per_gp"),
        (dict(gap=0), "gap"),
        (dict(kernel="bogus"), "unknown kernel"),
        (dict(hyperparameters={"sigma_f": 0}), "sigma_f"),
        (dict(dtype="float16"), "dtype"),
        (dict(kernel="thinplate"), "thin-plate"),
    ],
)
def test_bad_parameters(kwargs, match):
    with pytest.raises(InputError, match=match):
        GPMap(**kwargs)


def test_thinplate_with_long_radius_maps(small_scans):
    """A thin-plate kernel whose radius covers an extended block maps like any kernel:
    each block equals the exact GP with k = σ_f² (2r³ − 3Rr² + R³) / R³."""
    hp = {**HP, "ell_s": 0.11}
    points, origin = small_scans[0]
    m = exact_map(kernel="thinplate", hyperparameters=hp)
    m.update(points, origin)
    X, y = training_points(points, origin, GAP)
    for key in some_keys(m, 4):
        idx = extended_block_points(X, key, BS, RES)
        mean, var, _ = exact_gp("thinplate", X[idx], y[idx], cell_centres(key, BS, RES), hp)
        got = cells_of_block(m, key)
        assert_close(got.mean, mean)
        assert_close(got.var, var)


def test_bad_input_leaves_map_unchanged(small_scans):
    m = GPMap(RES, BS, dtype="float64", hyperparameters=HP)
    m.update(*small_scans[0])
    before = m.cells()
    state = m._rng.bit_generator.state
    bad = small_scans[1][0].copy()
    bad[7, 1] = np.nan
    with pytest.raises(InputError, match="NaN value at row 7"):
        m.update(bad, small_scans[1][1])
    with pytest.raises(InputError, match="lies 0 m from its sensor origin"):
        m.update(np.vstack([bad[:3] * 0 + 1.0, [[0.3, 0.2, 0.1]]]), [0.3, 0.2, 0.1])
    with pytest.raises(InputError, match="empty"):
        m.update(np.zeros((0, 3)), [0, 0, 0])
    with pytest.raises(InputError, match="outside the supported range"):
        m.update([[1e6, 0, 0]], [0, 0, 0])
    assert m.n_updates == 1 and m._rng.bit_generator.state == state
    after = m.cells()
    np.testing.assert_array_equal(after.mean, before.mean)


def test_mesh_before_data_and_hyperparameter_changes(small_scans):
    m = GPMap(RES, BS, dtype="float64", hyperparameters=HP)
    with pytest.raises(NotFittedError):
        m.mesh()
    m.hyperparameters = {"noise_std": 1e-3}
    assert m.hyperparameters["noise_std"] == 1e-3
    m.update(*small_scans[0])
    with pytest.raises(InputError, match="reset"):
        m.hyperparameters = {"noise_std": 2e-3}
    with pytest.raises(InputError, match="before update"):
        m.fit_hyperparameters(small_scans)
    m.reset()
    assert m.n_blocks == 0
