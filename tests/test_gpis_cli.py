import json

import numpy as np
import plyfile
import pytest
import trimesh

from gpmap3d.cli import main
from gpmap3d.gpis.objects import add_noise, load_object, remove_side
from gpmap3d.io import read_points

pytest.importorskip("sklearn", reason="GPIS needs the 'gpis' extra")
pytest.importorskip("igl", reason="distances need the 'eval' extra")


@pytest.fixture
def sphere_obj(tmp_path):
    path = tmp_path / "ball.obj"
    trimesh.creation.icosphere(subdivisions=3, radius=2.0).export(path)
    return path


def test_load_object_from_mesh_and_cloud(sphere_obj, tmp_path):
    obj = load_object(sphere_obj, n_points=500, seed=1)
    assert obj.points.shape == (500, 3) and obj.normals.shape == (500, 3)
    assert obj.reference is not None and obj.diagonal == pytest.approx(4 * np.sqrt(3), rel=0.05)
    np.testing.assert_allclose(np.linalg.norm(obj.points, axis=1), 2.0, atol=0.1)
    assert np.all((obj.normals * obj.points).sum(1) > 0)  # outward
    again = load_object(sphere_obj, n_points=500, seed=1)
    np.testing.assert_array_equal(again.points, obj.points)
    # A PLY cloud with normals, and a reference given separately.
    v = np.empty(500, dtype=[(c, "f8") for c in ("x", "y", "z", "nx", "ny", "nz")])
    for i, c in enumerate("xyz"):
        v[c], v["n" + c] = obj.points[:, i], obj.normals[:, i]
    cloud = tmp_path / "cloud.ply"
    plyfile.PlyData([plyfile.PlyElement.describe(v, "vertex")]).write(str(cloud))
    c = load_object(cloud, reference=sphere_obj)
    np.testing.assert_allclose(c.normals, obj.normals)
    assert c.reference is not None and c.name == "cloud"
    keep = remove_side(obj.points, 0.3)
    assert keep.mean() == pytest.approx(0.7, abs=0.01)
    assert np.std(add_noise(obj.points, 0.1) - obj.points) == pytest.approx(0.1, rel=0.1)


@pytest.mark.slow
def test_reconstruct_command(sphere_obj, tmp_path, capsys):
    out = tmp_path / "rec"
    assert (
        main(
            [
                "reconstruct",
                str(sphere_obj),
                "--model",
                "sgpr",
                "--kernel",
                "matern52",
                "--inducing",
                "100",
                "--points",
                "800",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    s = json.loads((out / "summary.json").read_text())
    assert s["chamfer_pct"] < 1.0 and s["faces"] > 0
    ply = plyfile.PlyData.read(str(out / "mesh.ply"))
    assert "variance" in ply["vertex"].data.dtype.names
    np.testing.assert_allclose(
        np.linalg.norm(read_points(out / "mesh.ply").points, axis=1), 2.0, atol=0.1
    )
    with np.load(out / "grid.npz", allow_pickle=False) as g:
        assert np.all((g["occupancy"] >= 0) & (g["occupancy"] <= 1))
        assert g["occupancy"][np.argmin(np.linalg.norm(g["xyz"], axis=1))] > 0.99
    assert (out / "mesh.png").stat().st_size > 0
    assert "Chamfer-L1" in capsys.readouterr().out


@pytest.mark.slow
def test_study_command(sphere_obj, tmp_path, capsys):
    out = tmp_path / "study"
    assert (
        main(
            [
                "study",
                str(sphere_obj),
                "--points",
                "300",
                "--inducing",
                "25",
                "50",
                "--noise",
                "0",
                "1",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    r = json.loads((out / "study.json").read_text())
    assert [k["kernel"] for k in r["kernels"]] == ["se", "matern52", "thinplate"]
    assert [x["model"] for x in r["sparse_vs_full"]] == ["sgpr", "exact"]
    assert [x["inducing"] for x in r["inducing"]] == [25, 50]
    assert r["incomplete"]["variance_ratio"] > 1.0
    md = (out / "study.md").read_text()
    for f in r["figures"].values():
        assert (out / f).exists() and f"({f})" in md


def test_object_errors(tmp_path, capsys):
    assert main(["reconstruct", str(tmp_path / "none.obj"), "--out", str(tmp_path / "o")]) == 2
    assert "no such file" in capsys.readouterr().err
    np.save(tmp_path / "c.npy", np.random.default_rng(0).normal(size=(50, 3)))
    assert main(["study", str(tmp_path / "c.npy"), "--out", str(tmp_path / "o")]) == 2
    assert "reference mesh" in capsys.readouterr().err
    assert (
        main(
            [
                "reconstruct",
                str(tmp_path / "c.npy"),
                "--inducing",
                "300",
                "--out",
                str(tmp_path / "o"),
            ]
        )
        == 2
    )
    assert "fewer object points" in capsys.readouterr().err


def test_reconstruct_defaults_are_the_gpis_defaults(tmp_path):
    from gpmap3d.cli import parser
    from gpmap3d.gpis import GPIS

    a = parser().parse_args(["reconstruct", "x.obj", "--out", str(tmp_path)])
    g = GPIS()
    assert (a.kernel, a.model, a.inducing, a.inducing_init, a.topology) == (
        g.kernel,
        g.model,
        g.num_inducing,
        g.inducing_init,
        g.topology,
    )
    assert a.points == load_object.__kwdefaults__["n_points"] and not a.optimize_inducing


def test_benchmark_meshes_samples_each_shape_with_the_stated_noise(monkeypatch):
    """`cluster --benchmark`'s pipeline with GPIS replaced by a recorder: the points given
    to each GPIS lie on the generated shape with noise of std ``noise_pct`` % of its
    diagonal, measured independently as the RMS distance to the shape's surface (libigl);
    15% tolerance for 600 points (the estimate's own spread is about 3%)."""
    import igl

    import gpmap3d.gpis
    from gpmap3d.datasets.shapes import benchmark_objects
    from gpmap3d.experiments.clustering import ClusterConfig, benchmark_meshes
    from gpmap3d.types import Mesh

    fitted = []

    class Recorder:
        def __init__(self, **kw):
            self.kw = kw

        def fit(self, pts, viewpoints=None):
            fitted.append((self.kw, pts, viewpoints))
            self.pts = pts
            return self

        def mesh(self, resolution=None, **options):  # variance_threshold=None: the whole surface
            assert resolution == self.default_resolution()  # the features' cell
            return Mesh(self.pts, np.zeros((0, 3), dtype=np.int64), np.zeros(len(self.pts)))

        def default_resolution(self):
            return 0.25

        # What the pipeline reads besides the mesh: the noise and the surface variance.
        @property
        def hyperparameters_(self):
            return {"noise_std": {"points": 0.01}}

        def surface_variance(self):
            return 1.0

    monkeypatch.setattr(gpmap3d.gpis, "GPIS", Recorder)
    cfg = ClusterConfig(n_points=600, num_inducing=40, seed=3)
    said = []
    names, labels, meshes = benchmark_meshes(1, cfg, noise_pct=2.0, progress=said.append)
    assert names == ["box0", "cylinder0", "ellipsoid0"] and said == [f"GPIS of {n}" for n in names]
    assert labels == ["box", "cylinder", "ellipsoid"]
    for (kw, pts, vp), (v, _, options), (_, _, shape) in zip(
        fitted, meshes, benchmark_objects(1, seed=3), strict=True
    ):
        assert kw == {"num_inducing": 40, "seed": 3} and pts.shape == (600, 3) and vp is None
        np.testing.assert_array_equal(v, pts)
        assert options["noise_std"] == 0.01 and options["vertex_weights"].shape == (600,)
        V, F = np.asarray(shape.vertices, np.float64), np.asarray(shape.faces, np.int64)
        sq, _, _ = igl.point_mesh_squared_distance(pts, V, F)
        std = 0.02 * np.linalg.norm(shape.extents)
        assert np.sqrt(np.mean(sq)) == pytest.approx(std, rel=0.15)

    # The realistic scans: partial views pass their cameras, all-round scans none, and
    # --no-viewpoints (viewpoints=False) passes none at all.
    for use in (True, False):
        fitted.clear()
        cfg = ClusterConfig(num_inducing=40, seed=5, viewpoints=use)
        names, _, _ = benchmark_meshes(2, cfg, realistic=True)
        for name, (_, pts, vp) in zip(names, fitted, strict=True):
            partial = "view-" in name
            assert (vp is not None) == (partial and use), name
            assert vp is None or vp.shape == pts.shape


def test_reconstruct_uses_the_files_sensor_origin(tmp_path, capsys):
    """A single view as an XYZ file whose columns 4-6 are the camera: `reconstruct`
    orients the normals towards it (and says so); --no-viewpoints does not."""
    from gpmap3d.datasets.shapes import ScanCondition, scan_points

    box = trimesh.creation.box(extents=(1.0, 0.6, 0.4))
    pts, eyes = scan_points(box, ScanCondition(400, 0.5, 1), seed=2, viewpoints=True)
    path = tmp_path / "view.xyz"
    np.savetxt(path, np.c_[pts, eyes])
    assert np.allclose(read_points(path).origins, eyes)
    common = ["--inducing", "60", "--no-pictures", "--resolution", "0.05"]
    assert main(["reconstruct", str(path), "--out", str(tmp_path / "a"), *common]) == 0
    assert "towards the sensor" in capsys.readouterr().out
    out = tmp_path / "b"
    assert main(["reconstruct", str(path), "--out", str(out), "--no-viewpoints", *common]) == 0
    assert "towards the sensor" not in capsys.readouterr().out


def test_cluster_passes_a_files_sensor_origins(tmp_path, monkeypatch):
    """`gpmap3d cluster` on point cloud files: the origins a file gives reach GPIS, and
    ClusterConfig(viewpoints=False) (`--no-viewpoints`) drops them."""
    import gpmap3d.experiments.clustering as cl

    pts = np.random.default_rng(0).normal(size=(50, 3))
    path = tmp_path / "view.xyz"
    np.savetxt(path, np.c_[pts, np.tile([5.0, 0.0, 0.0], (50, 1))])
    seen = []
    monkeypatch.setattr(cl, "gpis_mesh", lambda p, cfg, eyes=None: seen.append(eyes))
    cl.object_mesh(path, as_mesh=False, cfg=cl.ClusterConfig())
    cl.object_mesh(path, as_mesh=False, cfg=cl.ClusterConfig(viewpoints=False))
    np.testing.assert_allclose(seen[0], np.tile([5.0, 0.0, 0.0], (50, 1)))
    assert seen[1] is None
