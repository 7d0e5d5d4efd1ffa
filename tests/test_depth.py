"""Depth images (issue 14 item 1): back-projection, ``integrate_depth``, the TUM and
3DMatch folder readers and ``gpmap3d map --depth``.

Depth images are rendered here from an analytic scene with known intrinsics and poses
(sphere tracing of the exact distance function), so every check has an independent
reference: the rendered hit points, the scene's signed distance, SciPy's quaternions.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from PIL import Image
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from gpmap3d import GPMap
from gpmap3d.cli import main
from gpmap3d.datasets import synthetic
from gpmap3d.datasets import threedmatch as tm
from gpmap3d.exceptions import FileFormatError, InputError
from gpmap3d.queries import Queries
from gpmap3d.sensors import depth_points, detect_layout, open_depth_folder, tum

MapClass = GPMap if hasattr(GPMap, "integrate_depth") else type("QMap", (GPMap, Queries), {})

THREEDMATCH = Path(__file__).resolve().parents[2] / "shared" / "data" / "3dmatch_seq01"
CENTER = np.array([0.004, 0.012, -0.006])
BOX = synthetic.Box(tuple(CENTER), (0.028, 0.022, 0.016))
SCENE = synthetic.Scene((BOX,))
K = np.array([[90.0, 0.0, 39.5], [0.0, 90.0, 29.5], [0.0, 0.0, 1.0]])
SHAPE = (60, 80)  # rows, columns
_LAST_ROW = np.zeros((4, 4))
_LAST_ROW[3, 2] = 1.0  # a projective last row [0, 0, 1, 1]


def look_at(eye, target) -> np.ndarray:
    """Camera-to-world pose (OpenCV axes: z forward, x right, y down) at ``eye``."""
    z = target - eye
    z /= np.linalg.norm(z)
    up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = eye
    return T


def render(T: np.ndarray, K: np.ndarray = K, shape=SHAPE):
    """Depth (H, W) along the optical axis, metres (0: no hit), and the world hits."""
    v, u = np.mgrid[0 : shape[0], 0 : shape[1]]
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1)
    ray_c = np.linalg.solve(K, pix.T).T  # z = 1
    d = ray_c @ T[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t, hit = synthetic.ray_cast(SCENE, T[:3, 3], d, max_range=2.0)
    z = np.where(hit, t / np.linalg.norm(ray_c, axis=1), 0.0)
    return z.reshape(shape), (T[:3, 3] + t[hit, None] * d[hit])


def poses(n=6, radius=0.17):
    return [look_at(CENTER + o, CENTER) for o in synthetic.demo_origins(n, radius=radius)]


# ---------------------------------------------------------------------- back-projection
def test_backprojection_returns_the_rendered_hits():
    T = poses()[0]
    z, hits = render(T)
    points, origin = depth_points(z, K, T, depth_scale=1.0)
    np.testing.assert_allclose(points, hits, atol=1e-9)
    np.testing.assert_array_equal(origin, T[:3, 3])
    # Raw units, stride, invalid pixels and max_range.
    raw = z * 5000.0
    raw[0, :] = np.nan
    p2, _ = depth_points(raw, K, T, depth_scale=5000.0, stride=2)
    keep = np.zeros(SHAPE, bool)
    keep[2::2, ::2] = True
    assert len(p2) == int((z[keep] > 0).sum())
    far = np.linalg.norm(hits - T[:3, 3], axis=1).max() - 0.01
    p3, _ = depth_points(z, K, T, depth_scale=1.0, max_range=far)
    assert 0 < len(p3) < len(hits)
    assert np.linalg.norm(p3 - T[:3, 3], axis=1).max() <= far


def test_integrate_depth_builds_a_correct_mesh_of_an_unseen_scene():
    """Six rendered depth images (16-bit, 5000 per metre, as TUM) of a box fused with the
    library's defaults: the mesh lies on the box and covers the seen faces."""
    m = MapClass()
    seen = []
    for T in poses():
        z, hits = render(T)
        raw = np.round(z * 5000.0).astype(np.uint16)
        assert m.integrate_depth(raw, K, T, depth_scale=5000.0) is m
        seen.append(hits)
    mesh = m.mesh()
    res = m.resolution
    err = np.abs(BOX.sdf(mesh.vertices))
    assert len(mesh.vertices) > 1000
    assert np.median(err) < 0.1 * res and np.percentile(err, 99) < 0.5 * res
    # Complete: every rendered hit, edges and corners too, has a vertex within a cell.
    gap, _ = cKDTree(mesh.vertices).query(np.concatenate(seen))
    assert np.percentile(gap, 99) < res


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"depth": np.ones((2, 2, 2))}, "depth"),
        ({"K": np.eye(4)}, "K"),
        ({"K": np.full((3, 3), np.nan)}, "K"),
        ({"K": np.diag([-1.0, 1.0, 1.0])}, "pinhole"),
        ({"T_wc": np.eye(3)}, "T_wc"),
        ({"T_wc": np.where(np.eye(4) > 0, np.inf, 0.0)}, "T_wc"),
        ({"T_wc": np.diag([2.0, 1.0, 1.0, 1.0])}, "rotation"),
        ({"T_wc": np.diag([-1.0, 1.0, 1.0, 1.0])}, "rotation"),
        (
            {"T_wc": np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]])},
            "last row",
        ),
        ({"depth_scale": -1000.0}, "depth_scale"),
        ({"depth_scale": 0.0}, "depth_scale"),
        ({"stride": 0}, "stride"),
        ({"max_range": -1.0}, "max_range"),
        ({"depth": np.zeros((4, 4))}, "no valid"),
    ],
)
def test_bad_input(kw, match):
    args = {"depth": np.full((4, 4), 500.0), "K": K, "T_wc": np.eye(4), **kw}
    depth, K_, T = args.pop("depth"), args.pop("K"), args.pop("T_wc")
    with pytest.raises(InputError, match=match):
        MapClass(resolution=0.01, block_size=0.1).integrate_depth(depth, K_, T, **args)


# ---------------------------------------------------------------------- TUM RGB-D
def write_tum(folder: Path, n=3, intrinsics="json"):
    """A TUM RGB-D folder of ``n`` rendered frames; poses at ±4 ms of each frame, plus
    decoys 0.5 s away. Returns the true poses and hits of each frame."""
    (folder / "depth").mkdir(parents=True)
    truth, lines, gt = (
        [],
        ["# depth maps", "# timestamp filename"],
        ["# timestamp tx ty tz qx qy qz qw"],
    )
    for i, T in enumerate(poses(n)):
        stamp = 1305031102.0 + i
        z, hits = render(T)
        name = f"depth/{stamp:.6f}.png"
        Image.fromarray(np.round(z * 5000).astype(np.uint16)).save(folder / name)
        lines.append(f"{stamp:.6f} {name}")
        for dt, pose in ((0.004 * (-1) ** i, T), (0.5, np.eye(4)), (-0.5, np.eye(4))):
            q = Rotation.from_matrix(pose[:3, :3]).as_quat()  # x, y, z, w
            q = -q if i == 1 else q  # q and -q are the same rotation
            gt.append(f"{stamp + dt:.6f} " + " ".join(f"{v:.9f}" for v in (*pose[:3, 3], *q)))
        truth.append((T, hits))
    # A depth frame with no pose within 0.02 s is left out.
    Image.fromarray(np.zeros(SHAPE, np.uint16)).save(folder / "depth" / "late.png")
    lines.append(f"{1305031102.0 + n + 0.25:.6f} depth/late.png")
    (folder / "depth.txt").write_text("\n".join(lines) + "\n")
    (folder / "groundtruth.txt").write_text("\n".join(gt[:1] + gt[1:][::-1]) + "\n")  # unsorted
    cam = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}
    if intrinsics == "json":
        (folder / "intrinsics.json").write_text(json.dumps(cam))
    else:
        (folder / "camera.yaml").write_text(yaml.safe_dump({"K": K.tolist(), "depth_scale": 5000}))
    return truth


def test_tum_folder_reads_the_rendered_frames(tmp_path):
    truth = write_tum(tmp_path)
    assert detect_layout(tmp_path) == "tum"
    frames = open_depth_folder(tmp_path)
    assert len(frames) == 3
    for (T, hits), (points, origin), ref in zip(truth, frames, frames.frames, strict=True):
        np.testing.assert_allclose(ref.T_wc, T, atol=1e-8)
        np.testing.assert_allclose(origin, T[:3, 3], atol=1e-8)
        # 16-bit depth at 5000 per metre: within 0.1 mm along the ray (plus round-off).
        assert np.abs(points - hits).max() < 2e-4
    # YAML intrinsics with K and depth_scale, given explicitly.
    (tmp_path / "intrinsics.json").unlink()
    with pytest.raises(FileFormatError, match="intrinsics"):
        open_depth_folder(tmp_path)
    (tmp_path / "camera.yaml").write_text(yaml.safe_dump({"K": K.tolist(), "depth_scale": 5000}))
    frames = open_depth_folder(tmp_path, "tum", intrinsics=tmp_path / "camera.yaml", stride=2)
    assert len(frames[0][0]) < len(truth[0][1])


def test_tum_readers_reject_bad_files(tmp_path):
    write_tum(tmp_path)
    (tmp_path / "groundtruth.txt").write_text("1.0 0 0 0 0 0 0\n")
    with pytest.raises(FileFormatError, match=r"groundtruth\.txt, line 1"):
        open_depth_folder(tmp_path)
    (tmp_path / "groundtruth.txt").write_text("1.0 0 0 0 0 0 0 0\n")
    with pytest.raises(FileFormatError, match="quaternion is zero"):
        open_depth_folder(tmp_path)
    (tmp_path / "groundtruth.txt").write_text("5.0 0 0 0 0 0 0 1\n")
    with pytest.raises(FileFormatError, match="no depth image has a ground-truth pose"):
        open_depth_folder(tmp_path)
    (tmp_path / "intrinsics.json").write_text(json.dumps({"fx": 1.0}))
    with pytest.raises(FileFormatError, match="missing"):
        tum.read_intrinsics(tmp_path / "intrinsics.json")
    (tmp_path / "intrinsics.json").write_text(json.dumps({"fx": -1, "fy": 1, "cx": 0, "cy": 0}))
    with pytest.raises(FileFormatError, match="pinhole"):
        tum.read_intrinsics(tmp_path / "intrinsics.json")


def test_quaternion_matrix_matches_scipy():
    q = np.random.default_rng(0).normal(size=(20, 4))
    for qi in q:
        np.testing.assert_allclose(
            tum.quaternion_matrix(qi), Rotation.from_quat(qi).as_matrix(), atol=1e-12
        )


def test_associate_takes_the_nearest_pose_within_the_limit():
    ref = np.array([0.0, 1.0, 2.0, 3.0])
    np.testing.assert_array_equal(
        tum.associate([0.01, 0.49, 0.51, 2.99, 3.5], ref, 0.02), [0, -1, -1, 3, -1]
    )
    np.testing.assert_array_equal(tum.associate([0.4, 0.6], ref, 1.0), [0, 1])


def test_cli_maps_a_tum_folder(tmp_path, capsys):
    write_tum(tmp_path / "tum", n=2)
    out = tmp_path / "out"
    argv = [
        "map",
        "--depth",
        str(tmp_path / "tum"),
        "--stride",
        "2",
        "--resolution",
        "0.004",
        "--block-size",
        "0.02",
        "--no-progress",
        "--no-pictures",
        "--out",
        str(out),
    ]
    assert main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scans"] == 2 and summary["mesh_faces"] > 0
    assert summary["config"]["stride"] == 2 and summary["config"]["layout"] is None
    assert (out / "mesh.ply").is_file() and (out / "map.gpmap").is_file()
    assert "scan 2/2" in capsys.readouterr().out  # a progress line per frame
    # One input kind only, and the folder must exist.
    assert main(["map", "a.ply", "--depth", str(tmp_path), "--out", str(out)]) == 2
    assert main(["map", "--depth", str(tmp_path / "none"), "--out", str(out)]) == 2


# ---------------------------------------------------------------------- 3DMatch
@pytest.mark.skipif(not THREEDMATCH.is_dir(), reason="../shared/data/3dmatch_seq01 is absent")
def test_threedmatch_folder_matches_the_frame_reader_and_maps():
    """The real frames through the folder reader equal load_3dmatch's; two frames at a
    coarse stride map into a field whose surface lies at the measured depths."""
    assert detect_layout(THREEDMATCH) == "3dmatch"
    frames = open_depth_folder(THREEDMATCH, stride=16)
    assert len(frames) == 5
    ref = tm.load_3dmatch(THREEDMATCH, [0, 1], stride=16)
    for (points, origin), r in zip(frames[:2], ref, strict=True):
        np.testing.assert_array_equal(points, r.points)
        np.testing.assert_array_equal(origin, r.origin)
    m = MapClass(resolution=0.05, block_size=0.5, gap=0.05)
    for points, origin in frames[:2]:
        m.update(points, origin)
    points, origin = frames[1]
    r = m.cast_ray(origin, points - origin, 10.0, variance_threshold=m.unknown_variance())
    err = np.abs(r.distance - np.linalg.norm(points - origin, axis=1))[r.hit]
    assert r.hit.mean() > 0.5 and np.median(err) < m.resolution
