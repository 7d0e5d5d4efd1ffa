"""Normal offsets bounded by shrinking balls (issue 16, item 2): the rule against a naive
double loop, and a 2 mm-walled cup that keeps its cavity and both sides of its wall."""

from __future__ import annotations

import numpy as np
import pytest

from gpmap3d.gpis import GPIS, thinwall
from gpmap3d.gpis.thinwall import wall_offsets

from .test_gpis_real import normal_offset_points

trimesh = pytest.importorskip("trimesh")
pytest.importorskip("igl", reason="signed distances need the 'eval' extra (libigl)")


def naive_offsets(p, n, offset, tolerance, fraction, cos_opposite=-0.5):
    """The rule written point by point, in float64, over every other point."""
    d = np.full((len(p), 2), float(offset))  # columns: along +n, along -n
    for i in range(len(p)):
        for j in range(len(p)):
            if i == j:
                continue
            delta = p[j] - p[i]
            a = float(delta @ n[i])
            opposite = float(n[i] @ n[j]) < cos_opposite
            dist = float(np.sqrt(delta @ delta))
            bound = 0.5 * dist if opposite else dist * dist / (2.0 * abs(a) + 1e-300)
            if a > tolerance or (opposite and a > 0):
                d[i, 0] = min(d[i, 0], fraction * bound)
            if a < -tolerance or (opposite and a <= 0):
                d[i, 1] = min(d[i, 1], fraction * bound)
    return d[:, 0], d[:, 1]


@pytest.mark.parametrize("fraction", [1.0, 0.25])
def test_wall_offsets_match_the_naive_rule(fraction, monkeypatch):
    """A noisy slab 6 units thick and a curved cap: every offset equals the double loop's."""
    rng = np.random.default_rng(0)
    xy = rng.uniform(-10, 10, (120, 2))
    top = np.c_[xy[:60], 3 + 0.3 * rng.normal(size=60)]
    bottom = np.c_[xy[60:], -3 + 0.3 * rng.normal(size=60)]
    t = rng.uniform(0, np.pi / 2, 40)
    cap = np.c_[rng.uniform(-10, 10, 40), 3 * np.cos(t), 3 * np.sin(t)]  # a quarter tube
    p = np.concatenate([top, bottom, cap])
    n = np.concatenate([np.tile([0, 0, 1.0], (60, 1)), np.tile([0, 0, -1.0], (60, 1))])
    n = np.concatenate([n, np.c_[np.zeros(40), np.cos(t), np.sin(t)]])
    n += 0.05 * rng.normal(size=n.shape)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    got = wall_offsets(p, n, 4.0, tolerance=0.6, fraction=fraction, block=64)
    want = naive_offsets(p, n, 4.0, 0.6, fraction)
    np.testing.assert_allclose(got[0], want[0], rtol=1e-9)
    np.testing.assert_allclose(got[1], want[1], rtol=1e-9)
    # The k-d tree path (large clouds) gives the same offsets.
    monkeypatch.setattr(thinwall, "DENSE_MAX", 10)
    tree = wall_offsets(p, n, 4.0, tolerance=0.6, fraction=fraction, block=64)
    np.testing.assert_allclose(tree[0], want[0], rtol=1e-9)
    np.testing.assert_allclose(tree[1], want[1], rtol=1e-9)
    assert np.all(got[0] > 0) and np.all(got[1] > 0)
    assert np.mean(got[1][:120] < fraction * 4.0) > 0.9  # the slab's other side bounds


def cup(radius=0.04, height=0.08, wall=0.002):
    """An open cup with 2 mm walls and bottom (watertight, metres): a revolved profile."""
    r, h, w = radius, height, wall
    profile = np.array([[0, 0], [r, 0], [r, h], [r - w, h], [r - w, w], [0, w], [0, 0]])
    return trimesh.creation.revolve(profile, sections=96)


def test_offsets_of_a_cup_have_the_true_signed_distance_sign():
    """Every inner offset point of the 2 mm cup lies in the wall, every outer one outside."""
    mesh = cup()
    _, _, data, targets, sd = normal_offset_points(mesh, 2000)
    inner = targets > 0
    assert np.all(sd[inner] > 0) and np.all(sd[~inner] < 0)
    # Targets (∓ the offset) are the true signed distance: the offset point's nearest
    # surface is its own point (the rim's corners aside), never beyond half the wall.
    err = np.abs(targets * data.normalisation.scale - sd)
    assert np.quantile(err, 0.98) < 1e-5 and err.max() < 2e-3


def test_two_millimetre_cup_keeps_its_cavity_and_both_walls():
    """A 2 mm-walled cup, 3,000 samples with 0.3 mm noise and the mesh's normals: the
    cavity is outside, the wall's middle inside, and the mesh has the inner and the outer
    wall where they are. With the previous rule (half the distance to an opposite
    normal, up to 0.1 of the radius) the inner wall lay 1.5-2 mm inside the cavity; now
    0.1-0.2 mm. The outer wall still lies 0.7 mm outside (1.3 mm before)."""
    mesh = cup()
    pts, face = trimesh.sample.sample_surface(mesh, 3000, seed=1)
    pts = pts + 0.0003 * np.random.default_rng(2).normal(size=pts.shape)
    g = GPIS(seed=0).fit(pts, mesh.face_normals[face])
    cavity = np.array([[0, 0, 0.04], [0, 0, 0.02], [0.02, 0, 0.05], [0, -0.02, 0.06]])
    assert np.all(g.predict(cavity).mean < 0)  # outside: no blob
    a = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    middle = np.c_[0.039 * np.cos(a), 0.039 * np.sin(a), np.full(12, 0.04)]
    assert np.all(g.predict(middle).mean > 0)  # the wall is there
    m = g.mesh()
    r = np.linalg.norm(m.vertices[:, :2], axis=1)
    mid = (m.vertices[:, 2] > 0.02) & (m.vertices[:, 2] < 0.06)
    inner, outer = r[mid & (r < 0.039)], r[mid & (r >= 0.039)]
    assert len(inner) > 1000 and len(outer) > 1000
    assert abs(np.median(inner) - 0.038) < 0.5e-3
    assert abs(np.median(outer) - 0.040) < 1e-3  # 0.7 mm outside (inflated) now, 1.3 before


def test_noise_of_a_thin_slab_counts_one_side_at_a_time():
    """Two noisy planes 0.05 apart (noise 0.01): both fall in one neighbourhood and the
    plane fits see 0.025; with the normals, one side at a time recovers 0.01 within 15%.
    On a single plane the two agree to the last digit."""
    from gpmap3d.gpis.normals import estimate_noise

    rng = np.random.default_rng(1)
    xy = rng.uniform(-1, 1, (4000, 2))
    side = np.where(np.arange(4000) < 2000, 1.0, -1.0)
    slab = np.c_[xy, 0.025 * side + 0.01 * rng.normal(size=4000)]
    n = np.c_[np.zeros((4000, 2)), side]
    assert estimate_noise(slab) > 0.02
    assert estimate_noise(slab, normals=n) == pytest.approx(0.01, rel=0.15)
    plane = np.c_[xy, 0.02 * rng.normal(size=4000)]
    up = np.tile([0.0, 0.0, 1.0], (4000, 1))
    assert estimate_noise(plane, normals=up) == pytest.approx(estimate_noise(plane), rel=1e-12)
