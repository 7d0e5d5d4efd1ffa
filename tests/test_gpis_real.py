"""GPIS on real-like inputs (issue 16): thin walls, partial views, the coarse-to-fine mesh,
the ray caster, the noise model and a real scanned object against its true mesh."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from gpmap3d import evaluation as ev
from gpmap3d.gpis import GPIS
from gpmap3d.gpis.inducing import farthest_points, kmeans_centres
from gpmap3d.gpis.normals import estimate_noise
from gpmap3d.gpis.preprocess import check_object, training_set
from gpmap3d.gpis.thinwall import mesh_cell_factor
from gpmap3d.gpis.views import cast_rays, depth_view
from gpmap3d.surface import marching_cubes_cells

trimesh = pytest.importorskip("trimesh")
pytest.importorskip("igl", reason="surface scores need the 'eval' extra (libigl)")

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def tube(r_in=0.04, r_out=0.05, height=0.1):
    """A thin-walled open container's wall: a watertight tube (annulus), metres."""
    return trimesh.creation.annulus(r_min=r_in, r_max=r_out, height=height, sections=96)


def normal_offset_points(mesh, n_samples: int):
    """Samples of ``mesh`` with its true normals, their normal-offset training points
    (GPIS's default offset 0.1), and the true signed distance of each offset point.

    Returns the samples (n, 3), their faces (n,), the training set, the offset points'
    targets (positive: inner) and their true signed distances (positive inside)."""
    pts, face = trimesh.sample.sample_surface(mesh, n_samples, seed=0)
    obj = check_object(pts, normals=mesh.face_normals[face])
    data = training_set(obj, ("normals",), sphere_radius=2.0, n_sphere=0, normal_offset=0.1)
    n = data.n_points
    X = data.normalisation.inverse(data.X[n:])
    return pts, face, data, data.y[n:], ev.signed_distance(X, mesh.vertices, mesh.faces)


def test_normal_offsets_never_cross_a_thin_wall():
    """Inner offsets stay inside the wall, outer ones outside, by the true signed distance."""
    mesh = tube()
    pts, face, data, targets, sd = normal_offset_points(mesh, 3000)  # sd > 0 inside the wall
    inner = targets > 0
    assert np.all(sd[inner] > 0) and np.all(sd[~inner] < 0)
    # The reference: one offset for all (0.1 of the radius = 8 mm, the wall is 10 mm; half
    # the inner offsets of a 10 mm wall at 8 mm reach its other half, and those of the
    # thinner top and bottom rims cross it).
    d = 0.1 * data.normalisation.scale
    crossed = ev.signed_distance(pts - d * mesh.face_normals[face], mesh.vertices, mesh.faces)
    assert np.mean(crossed < 0) > 0.02 or np.mean(np.abs(crossed) < 0.003) > 0.3


def test_thin_walled_tube_keeps_its_wall_and_its_hole():
    """Defaults, estimated normals: the axis is outside, the wall's middle inside."""
    mesh = tube(0.04, 0.05, 0.1)
    pts, _ = trimesh.sample.sample_surface(mesh, 3000, seed=1)  # 4.5 mm apart, wall 10 mm
    pts = pts + 0.0005 * np.random.default_rng(2).normal(size=pts.shape)
    g = GPIS(seed=0).fit(pts)
    z = np.linspace(-0.03, 0.03, 7)
    axis = np.stack([np.zeros(7), np.zeros(7), z], axis=1)
    a = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    wall = np.stack([0.045 * np.cos(a), 0.045 * np.sin(a), np.zeros(12)], axis=1)
    assert np.mean(g.predict(wall).mean > 0) >= 0.9  # the wall is there
    assert np.all(g.predict(axis).mean < 0)  # the hole is outside: no blob
    m = g.mesh(2 * g.default_resolution())
    # No blob: no surface closes the hole (no vertex within 2 cm of the axis).
    assert np.linalg.norm(m.vertices[:, :2], axis=1).min() > 0.02
    s = ev.surface_scores(m.vertices, m.faces, mesh.vertices, mesh.faces, n_samples=5000)
    diag = float(np.linalg.norm(mesh.extents))
    assert s.completeness_median < 0.01 * diag and s.accuracy_median < 0.01 * diag


def two_sheets(gap: float, flip: bool = True):
    """Two parallel 1 × 1 sheets of points ``gap`` apart, normals facing apart (``flip``)."""
    u = np.linspace(0.0, 1.0, 41)
    xy = np.stack(np.meshgrid(u, u), -1).reshape(-1, 2)
    pts = np.concatenate([np.c_[xy, np.zeros(len(xy))], np.c_[xy, np.full(len(xy), gap)]])
    up = np.tile([0.0, 0.0, 1.0], (len(xy), 1))
    return pts, np.concatenate([-up if flip else up, up])


@pytest.mark.parametrize(
    "gap, flip, factor", [(0.4, True, 0.5), (0.6, True, 0.5), (0.8, True, 0.7),
                          (1.5, True, 1.0), (0.4, False, 1.0)]
)  # fmt: skip
def test_mesh_cell_factor_resolves_walls_thinner_than_a_cell(gap, flip, factor):
    """The cell shrinks until the wall (two sheets with opposite normals) is not thinner
    than it, down to half; sheets facing the same way are no wall."""
    cell = 0.1
    pts, nrm = two_sheets(gap * cell, flip)
    assert mesh_cell_factor(pts, nrm, cell) == factor


def test_a_wall_thinner_than_the_cell_is_meshed_on_a_finer_one():
    """A 1 mm tube wall under the 1.6 mm default cell (with its true normals: estimated
    ones are half wrong on a wall this far below the point spacing): GPIS meshes it at half
    the cell, and the mesh covers more of the wall; a thick object keeps the default cell."""
    mesh = tube(0.049, 0.05, 0.1)
    pts, face = trimesh.sample.sample_surface(mesh, 3000, seed=1)
    pts = pts + 0.0002 * np.random.default_rng(2).normal(size=pts.shape)
    g = GPIS(seed=0).fit(pts, mesh.face_normals[face])
    assert g.mesh_cell_factor_ == 0.5
    diag = float(np.linalg.norm(mesh.extents))

    def completeness(m):
        return ev.surface_scores(m.vertices, m.faces, mesh.vertices, mesh.faces, n_samples=5000)

    fine, default = completeness(g.mesh()), completeness(g.mesh(g.default_resolution()))
    assert fine.completeness < default.completeness
    assert fine.completeness_median < 0.01 * diag
    ball = trimesh.creation.icosphere(3, radius=0.05)
    solid = GPIS(seed=0).fit(trimesh.sample.sample_surface(ball, 1000, seed=1)[0])
    assert solid.mesh_cell_factor_ == 1.0


def test_one_depth_view_closes_the_object_and_is_unsure_behind():
    """One rendered view of a box, fitted with the camera's position: the seen side is
    accurate (median 0.14% of the diagonal; 0.40% from the bare cloud), the unseen side
    uncertain."""
    mesh = trimesh.creation.box(extents=(0.12, 0.08, 0.05))
    eye = np.array([0.25, 0.05, 0.12])
    pts = depth_view(mesh.vertices, mesh.faces, eye, np.zeros(3), pixels=64, noise=0.0005)
    assert len(pts) > 500
    g = GPIS(seed=0).fit(pts, viewpoints=eye)
    ref = ev.sample_surface(mesh.vertices, mesh.faces, 3000, seed=3)
    near = ev.point_mesh_distance(ref, pts, np.repeat(np.arange(len(pts))[:, None], 3, 1))
    seen, unseen = near < 0.004, near > 0.02
    std = np.sqrt(g.predict(ref).var)
    assert seen.sum() > 300 and unseen.sum() > 300
    assert std[unseen].mean() > 3 * std[seen].mean()
    # Where seen, the closed mesh lies on the true box (median < 0.3% of the diagonal).
    m = g.mesh(variance_threshold=None)
    d = ev.point_mesh_distance(m.vertices, mesh.vertices, mesh.faces)
    by_data = ev.point_mesh_distance(m.vertices, pts, np.repeat(np.arange(len(pts))[:, None], 3, 1))
    diag = float(np.linalg.norm(mesh.extents))
    assert np.median(d[by_data < 0.004]) < 0.003 * diag
    # Closed where seen: no edge has more than two faces, and the edges with one face
    # (a hole, 1% of the edges) lie far behind the view (over 1 cm from every point,
    # where the std is about the box's half-width).
    e = np.sort(np.concatenate([m.faces[:, [0, 1]], m.faces[:, [1, 2]], m.faces[:, [2, 0]]]), 1)
    edges, count = np.unique(e, axis=0, return_counts=True)
    assert np.mean(count == 2) > 0.98 and not (count > 2).any()
    rim = np.unique(edges[count == 1])
    assert by_data[rim].min() > 0.01


def test_coarse_to_fine_mesh_equals_the_full_grid():
    """The cells the subdivision finds give the same mesh as every cell of the box."""
    rng = np.random.default_rng(0)
    d = rng.normal(size=(800, 3))
    pts = d / np.linalg.norm(d, axis=1, keepdims=True) * [1.0, 0.6, 0.4]
    g = GPIS(num_inducing=150, seed=0).fit(pts)
    lattice32 = g._lattice_state
    g._lattice_state = g._state  # the subdivision alone: float64 means, as the full grid
    fast = g.mesh(variance_threshold=None)
    grid = g.grid(variance="surface")
    full = marching_cubes_cells(grid.resolution, grid.ijk, grid.mean, level=0.0)
    assert len(fast.vertices) == len(full.vertices) > 1000
    np.testing.assert_allclose(
        np.sort(fast.vertices, axis=0), np.sort(full.vertices, axis=0), atol=1e-9
    )
    # The per-vertex variance is the posterior variance there, not an interpolation.
    np.testing.assert_allclose(fast.vertex_variance, g.predict(fast.vertices).var, rtol=1e-12)
    # The default: float32 means on the lattice move the vertices by a small part of a cell.
    g._lattice_state = lattice32
    assert lattice32.Z.dtype == torch.float32
    m32 = g.mesh(variance_threshold=None)
    move = cKDTree(full.vertices).query(m32.vertices)[0] / grid.resolution
    assert abs(len(m32.vertices) - len(full.vertices)) <= 5
    assert np.quantile(move, 0.99) < 0.02 and move.max() < 0.5
    np.testing.assert_allclose(m32.vertex_variance, g.predict(m32.vertices).var, rtol=1e-12)


def test_lattice_means_in_float32_match_float64():
    """The float32 lattice state's mean against the float64 posterior, off and on the data."""
    rng = np.random.default_rng(3)
    d = rng.normal(size=(1500, 3))
    pts = d / np.linalg.norm(d, axis=1, keepdims=True) * [1.0, 0.6, 0.4]
    pts += 0.01 * rng.normal(size=pts.shape)
    g = GPIS(seed=0).fit(pts)
    q = np.concatenate([pts, rng.uniform(-1.2, 1.2, (3000, 3))])
    ref = g.predict(q).mean
    fast = g._mean(q)
    assert np.abs(fast - ref).max() < 1e-3 * g.normalisation_.scale
    assert np.abs(fast - ref).max() > 0  # it is the float32 path, not the float64 one
    # An exact GP (no SGPR state) keeps its own dtype.
    e = GPIS(model="exact", seed=0).fit(pts[::5])
    assert e._lattice_state is e._state


def test_cast_rays_hit_a_sphere_where_geometry_says():
    s = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    rng = np.random.default_rng(0)
    o = np.tile([0.0, 0.0, 5.0], (200, 1))
    target = np.c_[rng.uniform(-0.5, 0.5, (200, 2)), np.zeros(200)]
    dvec = target - o
    dvec /= np.linalg.norm(dvec, axis=1, keepdims=True)
    t, face = cast_rays(s.vertices, s.faces, o, dvec)
    # Closed form for the unit sphere: t = -b - sqrt(b^2 - c), b = o.d, c = |o|^2 - 1.
    b = (o * dvec).sum(1)
    exact = -b - np.sqrt(b * b - (25.0 - 1.0))
    assert np.all(face >= 0)
    np.testing.assert_allclose(t, exact, atol=2e-3)  # the icosphere's facets
    miss, f2 = cast_rays(s.vertices, s.faces, o, -dvec)
    assert np.all(np.isinf(miss)) and np.all(f2 == -1)


def test_noise_model_recovers_a_known_noise():
    rng = np.random.default_rng(1)
    xy = rng.uniform(-1, 1, (4000, 2))
    pts = np.c_[xy, 0.02 * rng.normal(size=4000)]
    assert estimate_noise(pts) == pytest.approx(0.02, rel=0.1)


def test_kmeans_centres_improve_on_their_start_like_sklearn():
    sklearn = pytest.importorskip("sklearn.cluster")
    X = np.random.default_rng(4).normal(size=(3000, 3))

    def sse(C):
        return float(((X[:, None] - C[None]) ** 2).sum(-1).min(1).sum())

    C = kmeans_centres(X, 100, seed=0)
    ref = sklearn.KMeans(n_clusters=100, n_init=1, random_state=0).fit(X)
    assert sse(C) < 0.9 * sse(farthest_points(X, 100, 0))
    assert sse(C) < 1.1 * ref.inertia_


@pytest.mark.skipif(not (DATA / "scanned_objects").is_dir(), reason="../shared/data absent")
def test_real_scanned_box_as_accurate_as_poisson_reference():
    """The butter box, 3,000 samples, 1 mm noise: median accuracy and completeness within
    0.3% of the diagonal against the true scan (Poisson on the same points: 0.23%)."""
    mesh = trimesh.load(DATA / "scanned_objects" / "box__butter.ply", process=True)
    pts, _ = trimesh.sample.sample_surface(mesh, 3000, seed=0)
    pts = pts + 0.001 * np.random.default_rng(1).normal(size=pts.shape)
    m = GPIS(seed=0).fit(pts).mesh()
    s = ev.surface_scores(m.vertices, m.faces, mesh.vertices, mesh.faces, n_samples=20000)
    diag = float(np.linalg.norm(mesh.extents))
    assert s.accuracy_median < 0.003 * diag and s.completeness_median < 0.003 * diag
    assert s.accuracy < 0.004 * diag  # no ghost sheets or bumps
    assert np.all(m.vertex_variance > 0)


@pytest.mark.skipif(not (DATA / "scanned_objects").is_dir(), reason="../shared/data absent")
def test_real_can_has_no_sheets():
    """The soup can (a tuning object), 3,000 samples, 1 mm noise: no sheets far from the
    data (mean accuracy 0.80% of the diagonal before issue 16's second round, 0.89% with
    every face; 0.42% with the 62-view normals; 0.33% with the shrinking-ball offsets),
    and the default mesh ends where the posterior std exceeds 1.5 default cells."""
    mesh = trimesh.load(DATA / "scanned_objects" / "can__alphabet_soup.ply", process=True)
    pts, _ = trimesh.sample.sample_surface(mesh, 3000, seed=0)
    pts = pts + 0.001 * np.random.default_rng(1).normal(size=pts.shape)
    g = GPIS(seed=0).fit(pts)
    m, full = g.mesh(), g.mesh(variance_threshold=None)
    diag = float(np.linalg.norm(mesh.extents))
    a = ev.surface_scores(m.vertices, m.faces, mesh.vertices, mesh.faces, n_samples=20000)
    b = ev.surface_scores(full.vertices, full.faces, mesh.vertices, mesh.faces, n_samples=20000)
    assert a.accuracy < 0.0045 * diag and b.accuracy < 0.0045 * diag
    assert a.completeness < 1.05 * b.completeness  # nothing of the true surface is lost
    assert np.sqrt(m.vertex_variance.max()) <= 1.5 * g.default_resolution() * (1 + 1e-9)


def test_visibility_normals_on_a_thin_wall():
    """A 5 mm wall (6 cm tall tube), 0.5 mm noise: with the defaults (62 views, γ = 2,
    depth test) fewer than 8% of the estimated normals face away from the true ones; the
    setting of 26 views and γ = 1 got 11%, and hidden-point removal without the depth test
    more than the defaults."""
    from gpmap3d.gpis.normals import estimate_normals
    from gpmap3d.gpis.preprocess import Normalisation

    mesh = tube(0.045, 0.05, 0.06)
    pts, face = trimesh.sample.sample_surface(mesh, 3000, seed=0)
    pts = pts + 0.0005 * np.random.default_rng(2).normal(size=pts.shape)
    u = Normalisation.of(pts).forward(pts)
    true = mesh.face_normals[face]

    def wrong(n):
        return float(np.mean(np.einsum("ij,ij->i", n, true) < 0))

    new, old = wrong(estimate_normals(u)), wrong(estimate_normals(u, n_views=26, gamma=1.0))
    assert new < 0.08 and new < 0.7 * old
    assert new < wrong(estimate_normals(u, depth_test=False))


def test_depth_test_hides_a_sheet_behind_another():
    """Two parallel 10 × 10 cm sheets 5 mm apart seen from 1 m in front: the depth test
    passes the front sheet and hides the back one (which hidden-point removal alone can
    let through), and a tolerance above the gap passes both."""
    from gpmap3d.gpis.normals import depth_visible

    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.05, 0.05, (2000, 2))
    front = np.column_stack([xy[:1000], np.zeros(1000)])
    back = np.column_stack([xy[1000:], np.full(1000, -0.005)])
    pts = np.vstack([front, back])
    eye = np.array([0.0, 0.0, 1.0])
    seen = depth_visible(pts, eye, pixel=0.006, tolerance=0.001)
    assert seen[:1000].all()
    assert seen[1000:].mean() < 0.02  # only at the sheets' borders, where no front point is
    assert depth_visible(pts, eye, pixel=0.006, tolerance=0.01).all()
    with pytest.raises(ValueError, match="in front of the eye"):
        depth_visible(pts, np.zeros(3), pixel=0.006, tolerance=0.001)


def test_one_sheet_with_flipped_normals_is_no_wall():
    """Half the normals of one noisy sheet flipped (a partial view's orientation errors):
    opposite normals, but no distance across, so the cell stays; a wall stays a wall."""
    rng = np.random.default_rng(0)
    pts, nrm = two_sheets(0.0)
    pts = pts[: len(pts) // 2] + 0.002 * rng.normal(size=(len(pts) // 2, 3))
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1)) * rng.choice([-1.0, 1.0], (len(pts), 1))
    assert mesh_cell_factor(pts, nrm, 0.1) < 1.0  # without a tolerance: a "wall"
    assert mesh_cell_factor(pts, nrm, 0.1, tolerance=0.008) == 1.0
    wall, up = two_sheets(0.04)
    assert mesh_cell_factor(wall, up, 0.1, tolerance=0.008) == 0.5
