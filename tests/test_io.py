import json
import os

import numpy as np
import plyfile
import pytest

from gpmap3d import FileFormatError, InputError
from gpmap3d.io import (
    atomic_write,
    read_occupancy,
    read_points,
    read_sequence,
    write_mesh_ply,
    write_occupancy,
)
from gpmap3d.types import Mesh

PTS = np.array([[0.0, 0.1, 0.2], [1.0, 1.1, 1.2], [-2.0, 3.5, 0.25]])


def write_pcd(path, pts, mode="binary", viewpoint=(1, 2, 3), pad=0, n_decl=None):
    n = len(pts) if n_decl is None else n_decl
    head = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z intensity\n"
        "SIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
        f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT {viewpoint[0]} {viewpoint[1]} {viewpoint[2]} 1 0 0 0\n"
        f"POINTS {n}\nDATA {mode}\n"
    )
    data = np.hstack([pts, np.full((len(pts), 1), -0.04)]).astype("<f4")
    with open(path, "wb") as fh:
        fh.write(head.encode())
        if mode == "binary":
            fh.write(data.tobytes() + b"\0" * pad)
        else:
            fh.write("\n".join(" ".join(str(v) for v in row) for row in data).encode() + b"\n")


@pytest.mark.parametrize("mode", ["binary", "ascii"])
def test_pcd_with_viewpoint_and_padding(tmp_path, mode):
    p = tmp_path / "s.pcd"
    write_pcd(p, PTS, mode=mode, pad=3900)
    cloud = read_points(p)
    np.testing.assert_allclose(cloud.points, PTS, rtol=1e-6)
    np.testing.assert_allclose(cloud.origins, [1, 2, 3])


def test_pcd_errors(tmp_path):
    p = tmp_path / "t.pcd"
    write_pcd(p, PTS, n_decl=10)
    with pytest.raises(FileFormatError, match="truncated"):
        read_points(p)
    p.write_bytes(
        b"VERSION 0.7\nFIELDS x y\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\nPOINTS 1\nDATA ascii\n1 2\n"
    )
    with pytest.raises(FileFormatError, match="no field 'z'"):
        read_points(p)
    p.write_bytes(b"VERSION 0.7\nFIELDS x y z\n")
    with pytest.raises(FileFormatError, match="no DATA line"):
        read_points(p)
    write_pcd(p, PTS, mode="binary_compressed")
    with pytest.raises(FileFormatError, match="not supported"):
        read_points(p)


def test_ply_points_and_origins(tmp_path):
    v = np.empty(
        3, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("ox", "f8"), ("oy", "f8"), ("oz", "f8")]
    )
    v["x"], v["y"], v["z"] = PTS.T
    v["ox"], v["oy"], v["oz"] = 0.0, 0.0, 5.0
    p = tmp_path / "s.ply"
    plyfile.PlyData([plyfile.PlyElement.describe(v, "vertex")], text=True).write(str(p))
    cloud = read_points(p)
    np.testing.assert_allclose(cloud.points, PTS, rtol=1e-6)
    np.testing.assert_allclose(cloud.origins, np.tile([0, 0, 5.0], (3, 1)))
    p.write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nend_header\n1\n")
    with pytest.raises(FileFormatError, match=str(p.name)):
        read_points(p)


def test_xyz_and_npy(tmp_path):
    p = tmp_path / "s.xyz"
    p.write_text("# comment\n0 0.1 0.2\n1,1.1,1.2\n\n-2 3.5 0.25\n")
    np.testing.assert_allclose(read_points(p).points, PTS)
    p.write_text("0 0 0\n1 2 x\n")
    with pytest.raises(FileFormatError, match="line 2"):
        read_points(p)
    p.write_text("0 0 0\n1 2 3 4 5 6\n")
    with pytest.raises(FileFormatError, match="line 2"):
        read_points(p)
    p.write_text("0 0 0\nnan 0 0\n")
    with pytest.raises(FileFormatError, match="NaN value at row 1"):
        read_points(p)
    q = tmp_path / "s.npy"
    np.save(q, np.hstack([PTS, PTS * 0]))
    cloud = read_points(q)
    np.testing.assert_allclose(cloud.points, PTS)
    np.testing.assert_allclose(cloud.origins, 0)
    np.save(q, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(FileFormatError):  # never unpickled
        read_points(q)


def test_unknown_and_missing_files(tmp_path):
    with pytest.raises(FileFormatError, match="no such file"):
        read_points(tmp_path / "nope.ply")
    (tmp_path / "a.las").write_text("x")
    with pytest.raises(FileFormatError, match="unknown point-cloud format"):
        read_points(tmp_path / "a.las")


def test_sequence_json_and_yaml(tmp_path):
    np.save(tmp_path / "a.npy", PTS)
    write_pcd(tmp_path / "b.pcd", PTS + 1)
    pose = np.eye(4)
    pose[:3, 3] = [0, 0, 10]
    doc = {
        "scans": [
            {"points": "a.npy", "origin": [0, 0, -1]},
            {"points": "b.pcd"},
            {"points": "a.npy", "origin": [0, 0, 0], "pose": pose.tolist()},
        ]
    }
    (tmp_path / "seq.json").write_text(json.dumps(doc))
    scans = read_sequence(tmp_path / "seq.json")
    assert len(scans) == 3
    np.testing.assert_allclose(scans[1][1], [1, 2, 3])
    np.testing.assert_allclose(scans[2][0], PTS + np.array([0, 0, 10]))
    np.testing.assert_allclose(scans[2][1], [0, 0, 10])
    (tmp_path / "seq.yaml").write_text("scans:\n  - points: a.npy\n    origin: [0, 0, -1]\n")
    assert len(read_sequence(tmp_path / "seq.yaml")) == 1


@pytest.mark.parametrize(
    ("text", "suffix", "match"),
    [
        ('{"scans": [{"points": "a.npy"}]}', ".json", "no sensor origin"),
        ('{"scans": [{"points": "a.npy", "origin": [1, 2]}]}', ".json", "three finite numbers"),
        (
            '{"scans": [{"points": "a.npy", "origin": [1, 2, 3], "colour": 1}]}',
            ".json",
            "unknown keys",
        ),
        ('{"scans": [{"points": "missing.npy", "origin": [1, 2, 3]}]}', ".json", "no such file"),
        ('{"scans": []}', ".json", "non-empty list"),
        ('{"scans": [', ".json", "line 1: invalid JSON"),
        ("scans:\n  - points: a.npy\n   origin: [", ".yaml", "line 3"),
        ("scans:\n - !!python/object/apply:os.system ['echo hi']\n", ".yaml", "invalid YAML"),
        ('{"scans": [{"points": "a.npy", "origin": [0,0,0], "pose": [[1]]}]}', ".json", "4x4"),
    ],
)
def test_bad_sequences(tmp_path, text, suffix, match):
    np.save(tmp_path / "a.npy", PTS)
    f = tmp_path / f"seq{suffix}"
    f.write_text(text)
    with pytest.raises(FileFormatError, match=match):
        read_sequence(f)


def test_mesh_ply_roundtrip_with_variance(tmp_path):
    mesh = Mesh(PTS, np.array([[0, 1, 2]]), np.array([1e-6, 2e-6, 3e-6]))
    p = tmp_path / "m.ply"
    write_mesh_ply(p, mesh)
    ply = plyfile.PlyData.read(str(p))
    np.testing.assert_allclose(ply["vertex"]["variance"], mesh.vertex_variance)
    np.testing.assert_allclose(ply["vertex"]["x"], PTS[:, 0])
    assert ply["vertex"]["red"][2] > ply["vertex"]["red"][0]  # high variance is red
    np.testing.assert_array_equal(np.vstack(ply["face"]["vertex_indices"]), [[0, 1, 2]])


def test_occupancy_npz_roundtrip(tmp_path):
    p = tmp_path / "g.npz"
    write_occupancy(
        p,
        PTS,
        np.ones(3),
        np.ones(3) * 2,
        np.array([0.1, 0.5, 0.9]),
        resolution=0.002,
        block_size=0.02,
    )
    g = read_occupancy(p)
    np.testing.assert_allclose(g["xyz"], PTS)
    assert float(g["resolution"]) == 0.002
    np.savez(tmp_path / "bad.npz", a=np.ones(2))
    with pytest.raises(FileFormatError, match="missing"):
        read_occupancy(tmp_path / "bad.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(FileFormatError):
        read_occupancy(tmp_path / "junk.npz")


def test_atomic_write_keeps_old_file_on_failure(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_write(target) as tmp:
        tmp.write_text("half-writ")
        raise RuntimeError("crash mid-write")
    assert target.read_text() == "old"
    assert os.listdir(tmp_path) == ["out.txt"]  # no temporary left behind
    with pytest.raises(InputError, match="does not exist"), atomic_write(tmp_path / "no" / "x.txt"):
        pass
