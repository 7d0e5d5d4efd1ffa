import json

import numpy as np
import pytest
import trimesh

from gpmap3d import InputError
from gpmap3d.cli import main
from gpmap3d.experiments.clustering import ClusterConfig, cluster_meshes, read_labels
from gpmap3d.shape import (
    affinity,
    cluster_scores,
    mmd,
    pairwise_distances,
    principal_curvatures,
    purity,
    spectral_clustering,
)

pytest.importorskip("igl", reason="curvatures need the 'eval' extra (libigl)")
pytest.importorskip("sklearn", reason="clustering needs scikit-learn")


def grid_cylinder(r=0.5, h=2.0, nt=160, nz=160):
    t = np.linspace(0, 2 * np.pi, nt, endpoint=False)
    z = np.linspace(-h / 2, h / 2, nz)
    T, Z = np.meshgrid(t, z, indexing="ij")
    V = np.stack([r * np.cos(T), r * np.sin(T), Z], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(nt), np.arange(nz - 1), indexing="ij")
    a = (i * nz + j).ravel()
    b = (((i + 1) % nt) * nz + j).ravel()
    F = np.concatenate([np.stack([a, b, a + 1], 1), np.stack([b, b + 1, a + 1], 1)])
    return V, F


def grid_plane(n=100):
    x = np.linspace(-1, 1, n)
    X, Y = np.meshgrid(x, x, indexing="ij")
    V = np.stack([X, Y, 0 * X], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    F = np.concatenate([np.stack([a, a + n, a + 1], 1), np.stack([a + n, a + n + 1, a + 1], 1)])
    return V, F


def dense_box(extents=(2.0, 1.0, 1.0), size=0.05):
    m = trimesh.creation.box(extents=extents)
    v, f = trimesh.remesh.subdivide_to_size(m.vertices, m.faces, max_edge=size)
    return np.asarray(v), np.asarray(f)


@pytest.mark.parametrize("r", [0.5, 2.0])
def test_sphere_curvatures_are_one_over_r(r):
    s = trimesh.creation.icosphere(subdivisions=5, radius=r)
    c = principal_curvatures(s.vertices, s.faces, normalise=False)
    np.testing.assert_allclose(c.k1, 1 / r, rtol=0.05)
    np.testing.assert_allclose(c.k2, 1 / r, rtol=0.05)
    assert np.all(c.k1 >= c.k2) and len(c.bad) == 0


def test_cylinder_and_plane_curvatures():
    V, F = grid_cylinder(r=0.5)
    c = principal_curvatures(V, F, normalise=False, radius=0.1)
    inner = np.abs(V[:, 2]) < 0.6
    np.testing.assert_allclose(c.k1[inner], 2.0, rtol=0.05)
    assert np.all(np.abs(c.k2[inner]) < 0.05 * 2.0)
    # The first principal direction of a cylinder is around it, the second along its axis.
    assert np.all(np.abs(c.d2[inner, 2]) > 0.95)
    V, F = grid_plane()
    c = principal_curvatures(V, F, normalise=False)
    inner = np.abs(V[:, :2]).max(1) < 0.7
    assert np.abs(c.k1[inner]).max() < 1e-6 and np.abs(c.k2[inner]).max() < 1e-6


def test_normalised_curvatures_do_not_depend_on_scale():
    s = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    a = principal_curvatures(s.vertices, s.faces)
    b = principal_curvatures(s.vertices * 7.5 + 3.0, s.faces)
    np.testing.assert_allclose(a.features, b.features, rtol=1e-6)
    diag = np.linalg.norm(np.ptp(s.vertices, axis=0))
    np.testing.assert_allclose(a.k1, diag, rtol=0.05)  # 1/r in units of 1/diagonal


@pytest.fixture(scope="module")
def features():
    rng = np.random.default_rng(0)
    s = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    bumpy = s.vertices * (1 + 0.01 * rng.normal(size=(len(s.vertices), 1)))
    box = dense_box((1.0, 1.0, 1.0), 0.04)
    return {
        "sphere": principal_curvatures(s.vertices, s.faces).features,
        "bumpy": principal_curvatures(bumpy, s.faces).features,
        "cube": principal_curvatures(*box).features,
    }


def test_distance_properties(features):
    names = list(features)
    D = pairwise_distances([features[n] for n in names], max_features=800)
    assert np.all(np.diag(D) == 0) and np.all(D >= 0)
    np.testing.assert_array_equal(D, D.T)
    i = {n: k for k, n in enumerate(names)}
    assert D[i["sphere"], i["bumpy"]] < D[i["sphere"], i["cube"]]
    a = features["sphere"]
    assert mmd(a, a) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(InputError, match="two objects"):
        pairwise_distances([a])
    with pytest.raises(InputError, match="finite"):
        pairwise_distances([a, np.full((3, 2), np.nan)])


def blobs_distances(seed=0):
    rng = np.random.default_rng(seed)
    centres = np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 5.0]])
    X = np.concatenate([c + 0.3 * rng.normal(size=(5, 2)) for c in centres])
    truth = np.repeat([0, 1, 2], 5)
    return ((X[:, None] - X[None]) ** 2).sum(-1), truth, X


def test_spectral_clustering_recovers_blobs_and_the_eigengap():
    D, truth, _ = blobs_distances()
    given = spectral_clustering(D, 3)
    assert cluster_scores(truth, given.labels)["ari"] == 1.0
    auto = spectral_clustering(D)
    assert auto.n_clusters == 3 and cluster_scores(truth, auto.labels)["ari"] == 1.0
    np.testing.assert_allclose(np.linalg.norm(given.embedding, axis=1), 1.0)
    assert np.all(np.diag(given.affinity) == 0)


def test_same_partition_as_scikit_learn():
    from sklearn.cluster import SpectralClustering

    D, _, _ = blobs_distances(1)
    ours = spectral_clustering(D, 3)
    W = ours.affinity.copy()
    np.fill_diagonal(W, 1.0)
    theirs = SpectralClustering(3, affinity="precomputed", random_state=0).fit_predict(W)
    assert cluster_scores(theirs, ours.labels)["ari"] == 1.0


#: The distances of the generated benchmark at seed 1 (``bench_cluster.py``, 2026-12-23,
#: upper triangle, 3 decimals): 4 boxes, 4 cylinders, 4 ellipsoids. The 9th object, a
#: single view with 1% noise, lies far from every other, nearest to the ellipsoids.
# fmt: off
SEED1_UPPER = [
    0.046, 0.053, 0.05, 0.14, 0.207, 0.143, 0.219, 0.459, 0.849, 0.778, 0.812, 0.002, 0.001,
    0.069, 0.094, 0.109, 0.101, 0.411, 0.669, 0.593, 0.628, 0.001, 0.06, 0.089, 0.097, 0.084,
    0.424, 0.676, 0.598, 0.636, 0.057, 0.087, 0.093, 0.091, 0.418, 0.674, 0.596, 0.634, 0.03,
    0.024, 0.071, 0.443, 0.611, 0.524, 0.576, 0.103, 0.106, 0.351, 0.414, 0.334, 0.377, 0.112,
    0.556, 0.789, 0.698, 0.759, 0.561, 0.739, 0.647, 0.698, 0.315, 0.305, 0.305, 0.011, 0.003,
    0.006,
]
# fmt: on


def test_local_scale_keeps_a_far_object_with_its_nearest_class():
    D = np.zeros((12, 12))
    D[np.triu_indices(12, 1)] = SEED1_UPPER
    D += D.T
    truth = np.repeat([0, 1, 2], 4)
    assert np.argsort(D[8])[1] in (9, 10, 11)  # its nearest object is an ellipsoid
    median = spectral_clustering(D, 3, neighbours=None)  # the thesis's one scale
    assert median.labels[8] == median.labels[0]  # ... put it with the boxes
    local = spectral_clustering(D, 3)
    assert cluster_scores(truth, local.labels)["ari"] == 1.0


@pytest.mark.parametrize("neighbours", [None, 1, 3, 7, 50])
def test_affinity_is_symmetric_bounded_and_scale_free(neighbours):
    D, _, _ = blobs_distances(2)
    W = affinity(D, neighbours=neighbours)
    assert np.array_equal(W, W.T) and np.all(np.diag(W) == 0)
    off = W[~np.eye(len(W), dtype=bool)]
    assert np.all((off >= 0) & (off <= 1)) and off.max() > 0.1
    np.testing.assert_allclose(affinity(7.5 * D, neighbours=neighbours), W, rtol=1e-12)
    # a given scale overrides both rules
    fixed = np.exp(-D / 2.0) * (1 - np.eye(len(D)))
    np.testing.assert_allclose(affinity(D, 2.0, neighbours=neighbours), fixed)


def test_scores_known_answers():
    assert purity([0, 0, 1, 1], [1, 1, 0, 0]) == 1.0
    assert purity([0, 1, 0, 1], [0, 0, 0, 0]) == 0.5
    s = cluster_scores([0, 0, 1, 1, 2, 2], [5, 5, 6, 6, 7, 7])
    assert s == {"ari": 1.0, "nmi": 1.0, "purity": 1.0}
    with pytest.raises(InputError, match="square"):
        spectral_clustering(np.zeros((2, 3)))


def test_cluster_meshes_writes_json_and_report(tmp_path):
    meshes, names, labels = [], [], []
    for k, r in enumerate((0.8, 1.0, 1.3)):
        s = trimesh.creation.icosphere(subdivisions=3, radius=r)
        meshes.append((s.vertices, s.faces))
        names.append(f"sphere{k}")
        labels.append("sphere")
    for k, e in enumerate(((1, 1, 1), (2, 1, 1), (1.5, 1, 0.7))):
        meshes.append(dense_box(e, 0.08))
        names.append(f"box{k}")
        labels.append("box")
    r = cluster_meshes(
        names, meshes, tmp_path, ClusterConfig(n_clusters=2, max_features=500), labels=labels
    )
    j = json.loads((tmp_path / "clusters.json").read_text())
    assert set(j) >= {"assignments", "distances", "files"}
    assert j["files"] == names and len(j["distances"]) == 6
    assert r["scores"]["ari"] == 1.0
    assert (tmp_path / "fig_affinity.png").exists() and "ARI" in (
        tmp_path / "report.md"
    ).read_text()


def test_cluster_command_with_meshes_and_labels(tmp_path, capsys):
    files = []
    for k, r in enumerate((0.8, 1.2)):
        p = tmp_path / f"ball{k}.obj"
        trimesh.creation.icosphere(subdivisions=3, radius=r).export(p)
        files.append(str(p))
    for k, e in enumerate(((1, 1, 1), (2, 1, 1))):
        p = tmp_path / f"box{k}.obj"
        trimesh.Trimesh(*dense_box(e, 0.1)).export(p)
        files.append(str(p))
    labels = tmp_path / "labels.csv"
    labels.write_text("file,label\nball0.obj,ball\nball1.obj,ball\nbox0,box\nbox1.obj,box\n")
    assert read_labels(labels)["box0"] == "box"
    out = tmp_path / "out"
    assert (
        main(
            [
                "cluster",
                *files,
                "--meshes",
                "--clusters",
                "2",
                "--labels",
                str(labels),
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    j = json.loads((out / "clusters.json").read_text())
    assert j["scores"]["ari"] == 1.0 and set(j["assignments"]) == {f.split("/")[-1] for f in files}
    assert main(["cluster", "--out", str(out)]) == 2
    assert (
        main(
            [
                "cluster",
                *files[:2],
                "--meshes",
                "--labels",
                str(tmp_path / "nope.csv"),
                "--out",
                str(out),
            ]
        )
        == 2
    )


@pytest.mark.slow
def test_generated_benchmark_clusters_by_shape(tmp_path):
    """Three boxes, cylinders and ellipsoids each, sampled all round with noise and
    reconstructed by GPIS (the original benchmark; the realistic one with 3 per class,
    seed 0, gives ARI 1.000 since the features count the seen part only)."""
    out = tmp_path / "bench"
    assert (
        main(
            [
                "cluster",
                "--benchmark",
                "3",
                "--uniform-scans",
                "--points",
                "1500",
                "--clusters",
                "3",
                "--out",
                str(out),
                "--no-progress",
                "--no-pictures",
            ]
        )
        == 0
    )
    j = json.loads((out / "clusters.json").read_text())
    assert len(j["files"]) == 9 and j["scores"]["ari"] >= 0.8


def test_curvatures_survive_polygon_soups():
    """Duplicate vertices, degenerate and repeated faces, unused vertices: cleaned, no crash."""
    s = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    V, F = np.asarray(s.vertices), np.asarray(s.faces)
    soup_V = np.concatenate([V[F].reshape(-1, 3), [[9.0, 9.0, 9.0]]])  # every face its own vertices
    soup_F = np.arange(3 * len(F)).reshape(-1, 3)
    soup_F = np.concatenate([soup_F, soup_F[:5], [[0, 0, 1]]])  # repeated and degenerate faces
    c = principal_curvatures(soup_V, soup_F, normalise=False)
    ref = principal_curvatures(V, F, normalise=False)
    assert len(soup_V) - 1 in c.bad  # the unused vertex
    np.testing.assert_allclose(np.sort(c.features[:, 0]), np.sort(ref.features[:, 0]), rtol=1e-9)
