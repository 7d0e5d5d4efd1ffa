"""Free-space evidence along the rays (gpmap3d.rayevidence) and its use in the occupancy."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gpmap3d import GPMap, ckernel, config
from gpmap3d.datasets import synthetic as sy
from gpmap3d.exceptions import InputError
from gpmap3d.occupancy import fit_occupancy_model, plsc
from gpmap3d.rayevidence import EvidenceTable, RayEvidence

EDGE = 0.01


def naive_counts(ev_seed, points, origins, edge, margin):
    """{lattice index: [miss, hit]} by a per-sample Python loop in float64, drawing the
    same per-ray offsets as RayEvidence (its generator, seeded the same way)."""
    rng = np.random.default_rng([ev_seed, 13])
    phase = rng.random(len(points), dtype=np.float32).astype(np.float64)
    out: dict[tuple, list] = {}
    for p, o, f in zip(points, origins, phase, strict=True):
        d = p - o
        length = np.linalg.norm(d)
        for k in range(max(int(np.floor((length - margin) / edge)), 0)):
            x = o + (k + f) * edge * d / length
            out.setdefault(tuple(np.floor(x / edge).astype(int)), [0, 0])[0] += 1
        out.setdefault(tuple(np.floor(p / edge).astype(int)), [0, 0])[1] += 1
    return out


def as_dict(ev: RayEvidence, table: EvidenceTable) -> dict:
    from gpmap3d.blocks import decode

    return {
        tuple(k): list(c) for k, c in zip(decode(table.codes).tolist(), table.counts, strict=True)
    }


COMPILED = pytest.mark.skipif(
    not ckernel.ray_counts_available(), reason="the compiled ray counts are not built"
)
PATHS = [
    pytest.param(True, 4_000_000, 8_000_000, marks=COMPILED, id="compiled"),
    pytest.param(False, 4_000_000, 8_000_000, id="numpy-dense"),
    pytest.param(False, 7, 8_000_000, id="numpy-chunked"),
    pytest.param(False, 50, 0, id="numpy-sparse"),
]


@pytest.mark.parametrize(("compiled", "chunk", "dense_max"), PATHS)
def test_scan_counts_equal_a_naive_loop(monkeypatch, compiled, chunk, dense_max):
    """Whatever the path: compiled, numpy in chunks, dense or sparse accumulation."""
    import gpmap3d.rayevidence as rev

    monkeypatch.setattr(rev, "_CHUNK", chunk)
    monkeypatch.setattr(rev, "_DENSE_MAX", dense_max)
    monkeypatch.setattr(config.settings, "compiled_kernel", compiled)
    rng = np.random.default_rng(0)
    origins = rng.uniform(-0.05, 0.05, (40, 3))
    points = origins + rng.normal(size=(40, 3)) * 0.1
    ev = RayEvidence(EDGE, 2 * EDGE, seed=3)
    table = ev.scan_table(points, origins)
    assert np.all(np.diff(table.codes) > 0)
    got, want = as_dict(ev, table), naive_counts(3, points, origins, EDGE, 2 * EDGE)
    assert got.keys() == want.keys()
    assert all(got[k] == want[k] for k in want)


@COMPILED
def test_compiled_counts_equal_numpy_on_a_large_scan():
    """4,000 rays of 1.3 m at 4 mm lattice cells (the bunny's scans): the same float32
    arithmetic, so the same table."""
    rng = np.random.default_rng(7)
    origins = np.tile([0.0, 0.2, 1.3], (4000, 1))
    points = rng.normal(0.0, 0.05, (4000, 3)) + np.array([0.0, 0.1, 0.0])
    tables = []
    for compiled in (True, False):
        with config.override(compiled_kernel=compiled):
            tables.append(RayEvidence(0.004, 0.004, seed=1).scan_table(points, origins))
    np.testing.assert_array_equal(tables[0].codes, tables[1].codes)
    np.testing.assert_array_equal(tables[0].counts, tables[1].counts)
    assert tables[0].counts[:, 0].sum() > 1e6


@COMPILED
def test_compiled_counts_refuse_bad_arrays():
    good = dict(
        start=np.zeros((2, 3), np.float32),
        step=np.ones((2, 3), np.float32),
        phase=np.zeros(2, np.float32),
        n=np.full(2, 5, np.int64),
    )
    for name, bad in [
        ("start", np.zeros((2, 3))),  # float64
        ("n", np.full(3, 5, np.int64)),  # wrong length
        ("step", np.ones((3, 2), np.float32).T),  # not contiguous
    ]:
        with pytest.raises(ValueError, match=name):
            ckernel.ray_counts(**{**good, name: bad}, shape=(4, 4, 4))
    # Samples beyond the box are counted at its face, never written outside it.
    box = ckernel.ray_counts(**good, shape=(2, 2, 2))
    assert box.sum() == 10 and box[-1] == 8


def test_parallel_rays_count_one_per_cell_they_cross():
    """100 rays along +x through the same lattice row: every cell of the row that lies
    fully before the margin is crossed by each ray exactly once."""
    y = z = 0.5 * EDGE
    origins = np.tile([0.0, y, z], (100, 1))
    points = np.tile([0.2, y, z], (100, 1))
    ev = RayEvidence(EDGE, 0.03, seed=0)
    ev.add(ev.scan_table(points, origins))
    centres = np.column_stack([(np.arange(20) + 0.5) * EDGE, np.full(20, y), np.full(20, z)])
    miss, hit = ev.read(centres).T
    np.testing.assert_array_equal(miss[:16], 100.0)  # cells 0..15 end before 0.17 m
    assert miss[17:].max() == 0.0 and hit[:19].max() == 0.0
    assert ev.read([[0.205, y, z]])[0, 1] == 100.0  # the hits' cell


def test_read_is_trilinear_between_lattice_centres():
    ev = RayEvidence(EDGE, EDGE)
    ev.table = EvidenceTable(np.zeros(0, np.int64), np.zeros((0, 2)))
    from gpmap3d.blocks import encode

    keys = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 1]])
    vals = np.array([[4.0, 1.0], [8.0, 3.0], [2.0, 0.0], [6.0, 5.0]])
    order = np.argsort(encode(keys))
    ev.table = EvidenceTable(encode(keys)[order], vals[order])
    c = (np.array([0.5, 0.5, 0.5])) * EDGE
    np.testing.assert_allclose(ev.read([c])[0], [4.0, 1.0])  # at a centre: its value
    mid = c + np.array([0.5 * EDGE, 0, 0])  # halfway to the +x neighbour
    np.testing.assert_allclose(ev.read([mid])[0], [6.0, 2.0])
    # The centre of the 8 cells: the mean of the 8 values (4 of them zero).
    np.testing.assert_allclose(ev.read([c + 0.5 * EDGE])[0], vals.sum(0) / 8)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.integers(-5, 5), min_size=3, max_size=3),
    st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3),
)
def test_read_reproduces_a_linear_field(base, frac):
    """Trilinear interpolation is exact for a field linear in the lattice index."""
    from gpmap3d.blocks import encode

    g = np.stack(np.meshgrid(*[np.arange(-7, 8)] * 3, indexing="ij"), -1).reshape(-1, 3)
    value = 10.0 + g @ np.array([1.0, 2.0, 3.0])
    codes = encode(g)
    order = np.argsort(codes)
    ev = RayEvidence(EDGE, EDGE)
    ev.table = EvidenceTable(codes[order], np.column_stack([value, value])[order])
    x = (np.array(base) + 0.5 + np.array(frac)) * EDGE
    want = 10.0 + (np.array(base) + np.array(frac)) @ np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(ev.read([x])[0], [want, want], rtol=1e-12)


def test_added_forgets_only_the_places_a_scan_saw():
    a = EvidenceTable(np.array([1, 5, 9]), np.array([[4.0, 0.0], [8.0, 2.0], [6.0, 6.0]]))
    b = EvidenceTable(np.array([0, 5, 12]), np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 3.0]]))
    c = a.added(b, keep=0.5)
    np.testing.assert_array_equal(c.codes, [0, 1, 5, 9, 12])
    np.testing.assert_array_equal(
        c.counts, [[1.0, 0.0], [4.0, 0.0], [5.0, 2.0], [6.0, 6.0], [0.0, 3.0]]
    )
    np.testing.assert_array_equal(a.codes, [1, 5, 9])  # the operands are unchanged


def test_far_points_are_refused_clearly():
    ev = RayEvidence(EDGE, EDGE)
    with pytest.raises(InputError, match="ray evidence lattice"):
        ev.scan_table(np.array([[2e4, 0.0, 0.0]]), np.zeros((1, 3)))


def test_fit_recovers_simulated_weights():
    rng = np.random.default_rng(1)
    m = 40_000
    mean, var = rng.normal(0, 0.01, m), rng.uniform(1e-6, 1e-4, m)
    evidence = np.column_stack([rng.poisson(3.0, m), rng.poisson(1.0, m)]).astype(float)
    truth = (200.0, 0.3, 0.8, 0.5)
    p = plsc(mean, var, *truth[:2], evidence=evidence, weights=truth[2:])
    labels = rng.random(m) < p
    got = fit_occupancy_model(mean, var, labels, alpha0=100.0, beta0=0.0, evidence=evidence)
    np.testing.assert_allclose(got, truth, rtol=0.15, atol=0.05)


POSES = np.array(([-0.5, -0.5, 0.4], [-0.3, -0.6, 0.5], [-0.6, -0.2, 0.3]))
TARGET = np.array([0.5, 0.5, 0.2])


def _room_scans():
    """A floor and two walls seen from three poses: rays cross metres of free space."""
    scene = sy.Scene(
        (
            sy.Box((0.0, 0.0, -0.05), (1.0, 1.0, 0.05)),
            sy.Box((0.95, 0.0, 0.3), (0.05, 1.0, 0.3)),
            sy.Box((0.0, 0.95, 0.3), (1.0, 0.05, 0.3)),
        )
    )
    rng = np.random.default_rng(2)
    return [sy.scan(scene, o, target=TARGET, n_rays=(40, 40), rng=rng) for o in POSES]


@pytest.fixture(scope="module")
def room_maps():
    maps = {}
    for rays in (True, False):
        m = GPMap(0.05, 0.5, ray_evidence=rays)
        for p, o in _room_scans():
            m.update(p, o)
        maps[rays] = m
    return maps


def test_free_space_far_from_walls_is_called_free(room_maps):
    """In front of the sensors, 0.1-0.4 m along their view, far from every wall, the
    field has few data and leans to its prior mean, the surface level (p 0.1-0.45); the
    hundreds of rays that crossed the place call it free."""
    view = (TARGET - POSES) / np.linalg.norm(TARGET - POSES, axis=1)[:, None]
    xyz = np.concatenate([POSES + d * view for d in (0.1, 0.2, 0.4)])
    with_rays, field_only = room_maps[True].occupancy(xyz), room_maps[False].occupancy(xyz)
    gamma, eta = room_maps[True].occupancy_weights
    assert gamma > 0.1 and eta >= 0.0
    assert field_only.min() > 0.1 and with_rays.max() < 1e-3
    # The walls stay occupied.
    wall = np.array([[0.97, 0.5, 0.3], [0.5, 0.97, 0.3]])
    assert room_maps[True].occupancy(wall).min() > 0.5


def test_evidence_survives_save_load_and_merge(tmp_path):
    scans = _room_scans()
    a = GPMap(0.05, 0.5)
    a.update(*scans[0])
    a.save(tmp_path / "a.gpmap")
    b = GPMap.load(tmp_path / "a.gpmap")
    np.testing.assert_array_equal(b.evidence.table.codes, a.evidence.table.codes)
    np.testing.assert_array_equal(b.evidence.table.counts, a.evidence.table.counts)
    np.testing.assert_array_equal(b.calibration.own, a.calibration.own)
    for m in (a, b):  # the resumed map counts the next scan exactly as the unbroken one
        m.update(*scans[1])
    np.testing.assert_array_equal(b.evidence.table.counts, a.evidence.table.counts)
    xyz = np.random.default_rng(0).uniform(-0.2, 1.0, (200, 3))
    np.testing.assert_array_equal(b.occupancy(xyz), a.occupancy(xyz))
    # Merge: the rays' counts of disjoint scans add up.
    c = GPMap(0.05, 0.5, seed=1).update(*scans[2])
    want = a.evidence.read(xyz) + c.evidence.read(xyz)
    a.merge(c)
    np.testing.assert_allclose(a.evidence.read(xyz), want, rtol=1e-12)


def test_own_scan_evidence_is_left_out_of_the_fit(room_maps):
    m = room_maps[True]
    cal = m.calibration
    total = m.evidence.read(cal.xyz)
    assert np.all(cal.own <= total + 1e-9)
    # A free cell's own rays crossed it; the fit judges it by the other scans' rays.
    assert cal.own[~cal.occupied, 0].mean() > 0.5
    mean, var = m.predict(cal.xyz)
    want = fit_occupancy_model(
        mean,
        var,
        cal.occupied,
        alpha0=10 / m.resolution,
        beta0=0.0,
        prior_var=m.prior_variance,
        evidence=np.maximum(total - cal.own, 0.0),
    )
    got = (m.occupancy_alpha, m.occupancy_beta, *m.occupancy_weights)
    np.testing.assert_allclose(got, want, rtol=1e-9)


def test_crop_drops_the_counts_outside_the_box():
    from gpmap3d.blocks import decode

    m = GPMap(0.05, 0.5)
    for p, o in _room_scans():
        m.update(p, o)
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([0.6, 0.6, 0.4])
    inside = np.array([[0.3, 0.3, 0.2]])
    before = m.evidence.read(inside)
    m.crop(lo, hi)
    idx = decode(m.evidence.table.codes)
    edge = m.evidence.edge
    assert len(idx) and np.all(idx >= np.floor(lo / edge)) and np.all(idx <= np.floor(hi / edge))
    np.testing.assert_array_equal(m.evidence.read(inside), before)  # all 8 corners kept
