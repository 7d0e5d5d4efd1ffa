"""Exports: OctoMap .ot/.bt read back by OctoMap, meshes and cell clouds (issue 7)."""

import numpy as np
import plyfile
import pytest
import trimesh

from gpmap3d import GPMap, InputError
from gpmap3d.cli import main
from gpmap3d.io.points import read_pcd

from .conftest import BS, HP, RES

pyoctomap = pytest.importorskip("pyoctomap")


@pytest.fixture(scope="module")
def mapped(small_scans):
    m = GPMap(RES, BS, hyperparameters=HP, max_points_per_gp=None)
    for p, o in small_scans:
        m.update(p, o)
    return m


def test_octomap_ot_keeps_probabilities(tmp_path, mapped):
    path = mapped.export_octomap(tmp_path / "map.ot")
    tree = pyoctomap.OcTree(RES).read(str(path))
    cells, p = mapped.known_cells()
    assert tree.getNumLeafNodes() >= 1 and abs(tree.getResolution() - RES) < 1e-12
    idx = np.random.default_rng(0).choice(len(p), 300, replace=False)
    got = np.array([tree.search(cells.xyz[i]).getOccupancy() for i in idx])
    want = np.clip(p[idx], 1e-6, 1 - 1e-6)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)  # float32 log-odds
    assert tree.search(np.array([9.0, 9.0, 9.0])) is None  # never observed: unknown


def test_octomap_bt_keeps_occupied_and_free(tmp_path, mapped):
    path = mapped.export_octomap(tmp_path / "map.bt")
    tree = pyoctomap.OcTree(RES)
    assert tree.readBinary(str(path))
    cells, p = mapped.known_cells()
    idx = np.random.default_rng(1).choice(len(p), 300, replace=False)
    occ = np.array([tree.isNodeOccupied(tree.search(cells.xyz[i])) for i in idx])
    np.testing.assert_array_equal(occ, p[idx] > 0.5)


def test_mesh_ply_and_obj(tmp_path, mapped):
    mesh = mapped.mesh()
    ply = plyfile.PlyData.read(str(mapped.export_mesh(tmp_path / "m.ply")))
    np.testing.assert_allclose(ply["vertex"]["variance"], mesh.vertex_variance)
    obj = trimesh.load(mapped.export_mesh(tmp_path / "m.obj"), process=False)
    assert len(obj.vertices) == len(mesh.vertices) and len(obj.faces) == len(mesh.faces)
    np.testing.assert_allclose(obj.vertices, mesh.vertices, atol=1e-6)
    with pytest.raises(InputError, match=r"\.ply or \.obj"):
        mapped.export_mesh(tmp_path / "m.stl")


def test_cells_ply_and_pcd(tmp_path, mapped):
    cells, p = mapped.known_cells()
    occupied = (p > 0.5) & (cells.var <= mapped.surface_variance())
    ply = plyfile.PlyData.read(str(mapped.export_cells(tmp_path / "c.ply")))
    assert len(ply["vertex"]) == occupied.sum() > 0
    assert (ply["vertex"]["occupancy"] > 0.5).all()
    xyz, _ = read_pcd(mapped.export_cells(tmp_path / "c.pcd", occupied_only=False))
    np.testing.assert_allclose(xyz, cells.xyz, atol=1e-8)
    with pytest.raises(InputError, match=r"\.ply or \.pcd"):
        mapped.export_cells(tmp_path / "c.xyz")


def test_octomap_bad_suffix(tmp_path, mapped):
    with pytest.raises(InputError, match=r"\.ot"):
        mapped.export_octomap(tmp_path / "map.octo")


def test_cli_export(tmp_path, mapped, capsys):
    src = mapped.save(tmp_path / "map.gpmap")
    rc = main(
        [
            "export",
            str(src),
            "--octomap",
            str(tmp_path / "o.ot"),
            "--mesh",
            str(tmp_path / "o.obj"),
            "--cells",
            str(tmp_path / "o.pcd"),
        ]
    )
    assert rc == 0
    assert all((tmp_path / f).is_file() for f in ("o.ot", "o.obj", "o.pcd"))
    assert main(["export", str(src)]) == 2  # nothing asked for: a clear error
    assert main(["export", str(tmp_path / "missing.gpmap"), "--mesh", "x.ply"]) == 2
    assert "no such map file" in capsys.readouterr().err
