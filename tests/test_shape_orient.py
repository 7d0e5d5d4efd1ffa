"""Curvature features that depend neither on the faces' winding, nor on the resolution or
noise of the mesh, nor on the unseen part of a reconstruction (issue 16, item 4)."""

import numpy as np
import pytest
import trimesh

from gpmap3d import InputError
from gpmap3d.shape.features import NOISE_RADIUS, curvature_features, noise_radius, seen_weights
from gpmap3d.shape.orient import orient_faces, patches
from gpmap3d.shape.quadric import surface_curvatures

pytest.importorskip("scipy")


def _flipped(F, fraction=0.4, seed=0):
    flip = np.random.default_rng(seed).random(len(F)) < fraction
    return np.where(flip[:, None], F[:, [0, 2, 1]], F), flip


def _open_cup(r=0.5, h=1.0, sections=64):
    """A single-sheet cup: a closed cylinder without its top disc."""
    c = trimesh.creation.cylinder(radius=r, height=h, sections=sections)
    V, F = np.asarray(c.vertices), np.asarray(c.faces)
    top = c.face_normals[:, 2] > 0.9
    F = F[~top]
    used = np.unique(F)
    remap = np.full(len(V), -1)
    remap[used] = np.arange(len(used))
    return V[used], remap[F]


def test_patches_make_the_winding_consistent():
    s = trimesh.creation.icosphere(subdivisions=3)
    F = np.asarray(s.faces)
    Fb, flip = _flipped(F)
    label, f = patches(Fb)
    assert label.max() == 0  # one patch
    # Consistent with the truth up to one global flip.
    assert (f == flip).all() or (f == ~flip).all()


@pytest.mark.parametrize("shape", ["sphere", "box", "cup"])
def test_orientation_is_recovered_from_random_flips(shape):
    if shape == "sphere":
        m = trimesh.creation.icosphere(subdivisions=3)
        V, F = np.asarray(m.vertices), np.asarray(m.faces)
    elif shape == "box":
        m = trimesh.creation.box(extents=(1.0, 2.0, 0.5))
        V, F = trimesh.remesh.subdivide_to_size(m.vertices, m.faces, max_edge=0.2)
    else:
        V, F = _open_cup()
    for seed in (0, 1):
        Fb, _ = _flipped(F, seed=seed)
        G, sheet = orient_faces(V, Fb)
        np.testing.assert_array_equal(G, F)  # trimesh's faces are outward
        assert sheet.all() == (shape == "cup") and sheet.any() == (shape == "cup")
        np.testing.assert_array_equal(orient_faces(V, F[:, [0, 2, 1]])[0], F)


def test_cavity_of_a_closed_shell_points_inwards():
    outer = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    inner = trimesh.creation.icosphere(subdivisions=3, radius=0.9)
    inner.invert()  # outward from the material: towards the centre
    shell = trimesh.util.concatenate([outer, inner])
    V, F = np.asarray(shell.vertices), np.asarray(shell.faces)
    np.testing.assert_array_equal(orient_faces(V, _flipped(F)[0])[0], F)


def test_face_flips_leave_features_unchanged():
    """A box and a polygon-soup sphere with 40% of their faces flipped: the same features
    as the outward meshes (identical after reorientation: same faces, same samples)."""
    m = trimesh.creation.box(extents=(1.0, 2.0, 0.5))
    V, F = trimesh.remesh.subdivide_to_size(m.vertices, m.faces, max_edge=0.2)
    ref = curvature_features(V, F, n_points=400)
    np.testing.assert_array_equal(curvature_features(V, _flipped(F)[0], n_points=400), ref)
    s = trimesh.creation.icosphere(subdivisions=4, radius=0.5)
    soup_V = np.asarray(s.vertices)[np.asarray(s.faces)].reshape(-1, 3)
    soup_F = _flipped(np.arange(len(soup_V)).reshape(-1, 3), 0.5)[0]
    k = curvature_features(soup_V, soup_F, n_points=400)
    # Outward everywhere: 1/R in units of 1/diagonal = 2 sqrt(3), both curvatures.
    np.testing.assert_allclose(np.median(k, axis=0), 2 * np.sqrt(3), rtol=0.03)
    assert (k > 0).all()


def test_a_single_sheet_is_seen_from_both_sides():
    """An open single-sheet cup: the outer wall convex (k1 = 1/r), the inner concave
    (k2 = −1/r), the same however its faces are wound."""
    V, F = _open_cup(r=0.5, h=1.0)
    Fb, _ = _flipped(F)
    c = surface_curvatures(V, Fb, normalise=False, radius=0.1, n_points=800, sheets=True)
    side = (np.abs(c.points[:, 2]) < 0.35) & c.good
    outer = (c.normals[side, :2] * c.points[side, :2]).sum(1) > 0
    assert 0.3 < outer.mean() < 0.7  # both sides sampled, by area
    np.testing.assert_allclose(c.k1[side][outer], 2.0, rtol=0.05)
    np.testing.assert_allclose(c.k2[side][~outer], -2.0, rtol=0.05)
    same = surface_curvatures(V, F, normalise=False, radius=0.1, n_points=800, sheets=True)
    np.testing.assert_array_equal(same.k1, c.k1)


def _remeshed_sphere(R, subdivisions, noise=0.0, seed=0):
    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=R)
    V = np.asarray(s.vertices)
    return V + noise * np.random.default_rng(seed).normal(size=V.shape), np.asarray(s.faces)


def test_analytic_curvatures_survive_resolution_and_noise():
    """A sphere (R = 5 cm) at 1,280 and 81,920 faces and with 0.5 mm vertex noise: median
    mean curvature within 3% of d/R (units 1/diagonal); a cylinder (r = 3 cm) at two
    resolutions: k1 within 5% of d/r and k2 within 5% of it from 0 on its side."""
    for sub, noise in ((3, 0.0), (6, 0.0), (4, 0.0005)):
        V, F = _remeshed_sphere(0.05, sub, noise)
        k = curvature_features(V, F, n_points=500)
        exact = np.linalg.norm(np.ptp(V, axis=0)) / 0.05  # 1/R in units of 1/diagonal
        np.testing.assert_allclose(np.median(k.mean(axis=1)), exact, rtol=0.03)
        # Noise spreads the two (k1 - k2 = 0.49 at 0.5 mm, 0.29% of the diagonal).
        spread = 0.02 if noise == 0 else 0.2
        assert np.median(k[:, 0] - k[:, 1]) < spread * exact
    for sections in (32, 256):
        m = trimesh.creation.cylinder(radius=0.03, height=0.2, sections=sections)
        V, F = trimesh.remesh.subdivide_to_size(m.vertices, m.faces, max_edge=0.01)
        c = surface_curvatures(V, F, relative_radius=0.05, n_points=600)
        d = np.linalg.norm(np.ptp(V, axis=0))
        side = (np.abs(c.points[:, 2]) < 0.07) & c.good
        np.testing.assert_allclose(np.median(c.k1[side]), d / 0.03, rtol=0.05)
        assert abs(np.median(c.k2[side])) < 0.05 * d / 0.03


def test_unseen_parts_do_not_count():
    """A hemisphere seen, closed by an unseen flat disc (what GPIS makes of a single view):
    with seen weights the features are the sphere's, the disc and its rim left out."""
    s = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    V = np.asarray(s.vertices).copy()
    V[:, 2] = np.maximum(V[:, 2], 0.0)  # the lower half squashed onto z = 0
    F = np.asarray(s.faces)
    var = np.where(V[:, 2] > 0.05, 0.01, 1.0)  # GPIS variance: low where seen
    w = seen_weights(var, surface_variance=0.01)
    np.testing.assert_array_equal(w, (V[:, 2] > 0.05).astype(float))
    c = surface_curvatures(V, F, normalise=False, radius=0.3, n_points=600, vertex_weights=w)
    k = np.stack([c.k1[c.good], c.k2[c.good]], 1)
    assert c.good.sum() > 300 and (c.points[c.good, 2] > 0.1).all()  # not the rim
    np.testing.assert_allclose(np.median(k, axis=0), 1.0, rtol=0.05)
    blind = surface_curvatures(V, F, normalise=False, radius=0.3, n_points=600)
    assert (np.abs(blind.k1[blind.good]) < 0.2).mean() > 0.12  # the flat disc (0.17)
    with pytest.raises(InputError, match="vertex_weights"):
        surface_curvatures(V, F, vertex_weights=w[:-1])


def test_noise_radius_rule():
    assert noise_radius(0.1, None, 2.0) == 0.1
    assert noise_radius(0.1, 0.0, 2.0) == 0.1
    assert noise_radius(0.1, 0.001 * 2.0, 2.0) == 0.1  # 0.1% noise: the default
    assert noise_radius(0.1, 0.01 * 2.0, 2.0) == pytest.approx(max(0.1, NOISE_RADIUS * 0.1))
    assert noise_radius(0.1, 0.04 * 2.0, 2.0) == pytest.approx(NOISE_RADIUS * 0.2)  # 4%
