"""Curvature features at a physical scale: closed forms, remeshing and noise invariance,
thin walls, and clustering of a small generated set (issue 16, items 4 and 5)."""

import numpy as np
import pytest
import trimesh

from gpmap3d import InputError
from gpmap3d.datasets.shapes import ScanCondition, benchmark_objects, scan_mesh, scan_points
from gpmap3d.experiments.clustering import ClusterConfig, benchmark_meshes, cluster_meshes
from gpmap3d.shape.distance import pairwise_distances
from gpmap3d.shape.features import compress, curvature_features
from gpmap3d.shape.quadric import surface_curvatures

pytest.importorskip("igl", reason="curvatures need the 'eval' extra (libigl)")
pytest.importorskip("sklearn", reason="clustering needs scikit-learn")


@pytest.mark.parametrize("R", [0.05, 2.0])
def test_sphere_is_one_over_r_at_any_size(R):
    s = trimesh.creation.icosphere(subdivisions=4, radius=R)
    c = surface_curvatures(s.vertices, s.faces, normalise=False, n_points=400)
    assert c.good.all()
    np.testing.assert_allclose(np.median(c.k1), 1 / R, rtol=0.03)
    np.testing.assert_allclose(np.median(c.k2), 1 / R, rtol=0.03)
    # Normalised: 1/R in units of 1/diagonal = diagonal / R = 2 sqrt(3).
    n = surface_curvatures(s.vertices, s.faces, n_points=400)
    np.testing.assert_allclose(np.median(n.k1), 2 * np.sqrt(3), rtol=0.03)
    # Outward normals, radial.
    radial = c.points / np.linalg.norm(c.points, axis=1, keepdims=True)
    assert (c.normals * radial).sum(1).min() > 0.99


def test_cylinder_side_and_flat_box_faces():
    m = trimesh.creation.cylinder(radius=0.5, height=4.0, sections=128)
    c = surface_curvatures(m.vertices, m.faces, normalise=False, radius=0.1, n_points=600)
    side = (np.abs(c.points[:, 2]) < 1.5) & (np.linalg.norm(c.points[:, :2], axis=1) > 0.49)
    np.testing.assert_allclose(c.k1[side], 2.0, rtol=0.03)
    assert np.abs(c.k2[side]).max() < 0.03 * 2.0
    b = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    c = surface_curvatures(b.vertices, b.faces, normalise=False, radius=0.1, n_points=600)
    lo = np.abs(c.points) < np.array([0.5, 1.0, 1.5]) - 0.11  # > r from every edge
    interior = lo.sum(1) >= 2
    assert interior.sum() > 200
    assert np.abs(c.k1[interior]).max() < 1e-6 and np.abs(c.k2[interior]).max() < 1e-6
    assert c.k1[~interior].max() > 3.0  # edges: convex, of order 1 / r


def test_thin_wall_sides_do_not_mix():
    """A spherical shell 1% thick: the inner side is concave (−1/R), the outer convex."""
    outer = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    inner = trimesh.creation.icosphere(subdivisions=4, radius=0.99)
    inner.invert()  # its outward normal points to the centre
    shell = trimesh.util.concatenate([outer, inner])
    c = surface_curvatures(shell.vertices, shell.faces, normalise=False, n_points=800)
    r = np.linalg.norm(c.points, axis=1)
    is_outer = r > 0.995
    np.testing.assert_allclose(c.k1[is_outer], 1.0, atol=0.1)
    np.testing.assert_allclose(c.k1[~is_outer], -1 / 0.99, atol=0.1)
    # Mixing both sides of the wall (no normal test) destroys it.
    mixed = surface_curvatures(
        shell.vertices, shell.faces, normalise=False, n_points=800, normal_cos=-1.0
    )
    assert np.abs(mixed.k1 - np.where(is_outer, 1.0, -1 / 0.99)).max() > 0.5


def _objects():
    """Three objects ~10 cm across, of three classes."""
    box = trimesh.creation.box(extents=(0.1, 0.06, 0.03))
    cyl = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=64)
    ell = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    ell.vertices = ell.vertices * [0.05, 0.04, 0.03]
    return [box, cyl, ell]


def _remeshed(m, faces):
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    while len(f) < faces:
        v, f = trimesh.remesh.subdivide(v, f)
    return v, f


def _drift_ratio(method, c=None, moved=(0, 1, 2)):
    """max over the ``moved`` objects and their variants of MMD(object, variant) / the
    smallest MMD between two classes, features entering the kernel as ``compress(k, c)``."""
    base = [_remeshed(m, 2000) for m in _objects()]  # 3k-5k faces
    fine = [_remeshed(m, 20000) for m in _objects()]  # 20k-65k faces
    rng = np.random.default_rng(0)
    noisy = [(v + 0.0005 * rng.normal(size=v.shape), f) for v, f in base]  # 0.5 mm
    meshes = base + [fine[i] for i in moved] + [noisy[i] for i in moved]
    sets = [compress(curvature_features(v, f, method=method, n_points=500), c) for v, f in meshes]
    D = pairwise_distances(sets, max_features=500)
    between = min(D[i, j] for i in range(3) for j in range(3) if i != j)
    n = len(moved)
    drift = max(D[i, 3 + k + n * t] for k, i in enumerate(moved) for t in (0, 1))
    return drift / between


def test_features_keep_their_place_when_remeshed_or_noisy():
    """3k-5k vs 20k-65k faces, and 0.5 mm vertex noise on objects ~10 cm across, move an
    object by < 15% of the smallest distance between two classes (default features and
    kernel)."""
    assert _drift_ratio("quadric", 1.0) < 0.15


def test_per_vertex_features_drift_more():
    """libigl's per-vertex features move the box by more: why the default changed."""
    assert _drift_ratio("vertex", moved=(0,)) > 0.5  # 1.12 when written


def test_scan_conditions():
    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    pts = scan_points(box, ScanCondition(500, 0.0, 1), seed=0)
    assert pts.shape == (500, 3)
    on_faces = np.isclose(np.abs(pts), [0.5, 1.0, 1.5]).any(1)
    assert on_faces.all()
    # One distant view sees at most three faces of a box: never both of an opposite pair.
    for ax, half in enumerate((0.5, 1.0, 1.5)):
        assert not (np.isclose(pts[:, ax], half).any() and np.isclose(pts[:, ax], -half).any())
    # The same points with their cameras: each point's face looks towards its camera.
    same, eyes = scan_points(box, ScanCondition(500, 0.0, 2), seed=0, viewpoints=True)
    assert np.array_equal(same, scan_points(box, ScanCondition(500, 0.0, 2), seed=0))
    normal = np.where(np.isclose(np.abs(same), [0.5, 1.0, 1.5]), np.sign(same), 0.0)
    assert np.all(np.einsum("ij,ij->i", normal, eyes - same) > 0)
    assert scan_points(box, ScanCondition(50, 0.0, 0), viewpoints=True)[1] is None
    v, f = scan_mesh(box, seed=1, noise_pct=0.0)
    assert 1000 <= len(f) and np.allclose(np.abs(v).max(0), [0.5, 1.0, 1.5])
    with pytest.raises(InputError):
        scan_points(box, ScanCondition(500, -1.0, 0))


def test_small_generated_mesh_benchmark_clusters_by_shape(tmp_path):
    """Two boxes, cylinders and ellipsoids each, as noisy meshes of random resolution."""
    cfg = ClusterConfig(n_clusters=3, max_features=600, pictures=False)
    names, labels, meshes = benchmark_meshes(2, cfg, as_mesh=True)
    assert len(names) == 6 and labels == [c for _, c, _ in benchmark_objects(2)]
    r = cluster_meshes(names, meshes, tmp_path, cfg, labels=labels)
    assert r["scores"]["ari"] == 1.0


def test_compression_is_arcsinh_and_optional():
    k = np.array([[-3.0, 0.0], [0.5, 40.0]])
    np.testing.assert_allclose(compress(k, 1.0), np.log(k + np.sqrt(k * k + 1)))
    assert compress(k, None) is k
    with pytest.raises(InputError):
        compress(k, 0.0)


def test_kernel_mean_matches_the_naive_sum():
    from gpmap3d.shape.distance import kernel_mean

    rng = np.random.default_rng(0)
    A, B = rng.normal(size=(300, 2)), rng.normal(size=(200, 2)) + 0.5
    G = ((A[:, None, :] - B[None, :, :]) ** 2).sum(-1)
    assert kernel_mean(A, B, 0.7, chunk=64) == pytest.approx(np.exp(-G / 0.49).mean(), rel=1e-12)
