import numpy as np
import pytest
from scipy.spatial import cKDTree

from gpmap3d import FileFormatError, InputError
from gpmap3d.datasets.stanford import load_bunny, load_bunny_mesh, read_conf, read_range_ply

HEADER = """ply
format ascii 1.0
obj_info num_cols 3
obj_info num_rows 2
element vertex 3
property float x
property float y
property float z
element range_grid 6
property list uchar int vertex_indices
end_header
"""


def test_range_ply_parser(tmp_path):
    p = tmp_path / "s.ply"
    p.write_text(HEADER + "0 0 1\n1 0 1\n2 0 1.5\n1 0\n0\n1 1\n0\n0\n1 2\n")
    rs = read_range_ply(p)
    np.testing.assert_allclose(rs.points[:, 0], [0, 1, 2])
    np.testing.assert_array_equal(rs.grid_index, [0, 2, 5])
    assert (rs.num_rows, rs.num_cols) == (2, 3)


@pytest.mark.parametrize(
    ("body", "match"),
    [
        ("0 0 1\n1 x 1\n2 0 1.5\n1 0\n0\n1 1\n0\n0\n1 2\n", "line 13: malformed vertex"),
        ("0 0 1\n1 0 1\n2 0 1.5\n1 0\n0\n1 0\n0\n0\n1 2\n", "line 17: a range_grid cell"),
        ("0 0 1\n1 0 1\n2 0 1.5\n1 0\n", "file ends at line"),
        ("0 0 1\n1 0 1\n2 0 1.5\n1 0\n0\n0\n0\n0\n1 2\n", "not in the range grid"),
    ],
)
def test_range_ply_errors_name_file_and_line(tmp_path, body, match):
    p = tmp_path / "bad.ply"
    p.write_text(HEADER + body)
    with pytest.raises(FileFormatError, match=match) as e:
        read_range_ply(p)
    assert "bad.ply" in str(e.value)


def test_range_ply_header_errors(tmp_path):
    p = tmp_path / "h.ply"
    p.write_text(HEADER.replace("format ascii 1.0", "format binary_little_endian 1.0"))
    with pytest.raises(FileFormatError, match=r"line 2: only 'format ascii 1\.0'"):
        read_range_ply(p)
    p.write_text(HEADER.replace("element range_grid 6", "element range_grid six"))
    with pytest.raises(FileFormatError, match="line 9: malformed element"):
        read_range_ply(p)
    p.write_text("ply\nformat ascii 1.0\nelement vertex 1\n")
    with pytest.raises(FileFormatError, match="no end_header"):
        read_range_ply(p)


def test_conf_parser(tmp_path):
    c = tmp_path / "bun.conf"
    c.write_text(
        "camera 0 0 0 0 0 0 1\nbmesh a.ply 1 2 3 0 0 0 1\n"
        "bmesh b.ply 0 0 0 0 0.7071068 0 0.7071068\n"
    )
    poses = read_conf(c)
    R, t = poses["a.ply"]
    np.testing.assert_allclose(R, np.eye(3))
    np.testing.assert_allclose(t, [1, 2, 3])
    R, _ = poses["b.ply"]
    # q = +90° about +y; the file's convention maps scan points by R(q)^T.
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 0, 1], atol=1e-6)
    c.write_text("bmesh a.ply 1 2 3 0 0 0\n")
    with pytest.raises(FileFormatError, match="line 1: expected 'bmesh FILE"):
        read_conf(c)
    c.write_text("\nbmesh a.ply 1 2 3 0 0 0 2\n")
    with pytest.raises(FileFormatError, match="line 2: quaternion is not unit length"):
        read_conf(c)


def test_load_bunny_counts_alignment_and_origins(bunny_dir):
    scans = load_bunny(bunny_dir)
    assert [len(s.points) for s in scans] == [4026, 3038, 4025, 3170]
    V, _ = load_bunny_mesh(bunny_dir)
    tree = cKDTree(V)
    for s in scans:
        d, _ = tree.query(s.points)
        assert np.median(d) < 0.0007, s.name  # SOURCE.md: 0.52-0.57 mm, the scan noise
    # The scanner views bun000 from +z, bun090 from +x, bun180 from -z, bun270 from -x.
    for s, want in zip(scans, [(0, 0, -1), (-1, 0, 0), (0, 0, 1), (1, 0, 0)], strict=True):
        d = s.points - s.origins
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        assert np.dot(d.mean(0), want) > 0.99, s.name
    again = load_bunny(bunny_dir, ("bun000",), frac=0.05, seed=3)
    assert len(again[0].points) == round(0.05 * 40256)


def test_load_bunny_errors(bunny_dir, tmp_path):
    with pytest.raises(FileFormatError, match="no such folder"):
        load_bunny(tmp_path / "nothing")
    data = tmp_path / "data"
    data.mkdir()
    (data / "bun.conf").write_text((bunny_dir / "data" / "bun.conf").read_text())
    with pytest.raises(FileFormatError, match=r"bun000\.ply: scan named in bun\.conf is missing"):
        load_bunny(tmp_path)
    with pytest.raises(FileFormatError, match=r"no 'bmesh nope\.ply' line"):
        load_bunny(tmp_path, ("nope",))
    with pytest.raises(InputError, match="frac"):
        load_bunny(tmp_path, frac=0)
