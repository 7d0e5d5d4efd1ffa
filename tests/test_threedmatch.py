"""The 3DMatch / 7-Scenes depth-frame reader against closed forms, Open3D and the real frames."""

import numpy as np
import pytest
from PIL import Image

from gpmap3d import FileFormatError, InputError
from gpmap3d.datasets import threedmatch as tm

from .conftest import SHARED_DATA

FX, FY, CX, CY = 200.0, 210.0, 31.5, 23.5
H, W = 48, 64


def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def pose():
    T = np.eye(4)
    T[:3, :3] = rotation([0.3, -1.0, 0.2], 0.7)
    T[:3, 3] = [1.5, -0.25, 0.8]
    return T


def plane_depth_mm():
    """Depth (mm, uint16) of the camera-frame plane 0.2 x + 0.1 y + z = 2 m, with holes."""
    v, u = np.mgrid[0:H, 0:W].astype(float)
    x, y = (u - CX) / FX, (v - CY) / FY  # the ray through (u, v) is (x, y, 1)
    z = 2.0 / (0.2 * x + 0.1 * y + 1.0)
    mm = np.round(z * 1000).astype(np.uint16)
    mm[5:9, 10:20] = 0  # no return
    return mm


def write_folder(root, frames):
    """A 3DMatch-layout folder with ``frames = {id: (depth_mm, T_wc)}``."""
    (root / "seq-01").mkdir(parents=True)
    K = np.array([[FX, 0, CX], [0, FY, CY], [0, 0, 1]])
    np.savetxt(root / "camera-intrinsics.txt", K, delimiter="\t")
    for i, (mm, T) in frames.items():
        Image.fromarray(mm).save(root / "seq-01" / f"frame-{i:06d}.depth.png")
        np.savetxt(root / "seq-01" / f"frame-{i:06d}.pose.txt", T)
    return root


@pytest.fixture
def folder(tmp_path):
    return write_folder(
        tmp_path / "scene", {0: (plane_depth_mm(), pose()), 7: (plane_depth_mm(), np.eye(4))}
    )


def test_plane_backprojects_to_its_closed_form(folder):
    mm, T = plane_depth_mm(), pose()
    f0, f7 = tm.load_3dmatch(folder)
    assert [f0.name, f7.name] == ["frame-000000", "frame-000007"]
    # Closed form, pixel by pixel: X_cam = z (x, y, 1) with z the stored depth in metres.
    v, u = np.nonzero(mm)
    z = mm[v, u] / 1000.0
    cam = np.column_stack([(u - CX) / FX * z, (v - CY) / FY * z, z])
    np.testing.assert_allclose(f7.points, cam, atol=1e-12)  # identity pose
    np.testing.assert_allclose(f0.points, cam @ T[:3, :3].T + T[:3, 3], atol=1e-12)
    np.testing.assert_array_equal(f0.pixels, np.column_stack([v, u]))
    # Every hit is on the world plane n_w · p = d_w, up to the 0.5 mm depth rounding:
    # n_c · X_cam - 2 = δz (0.2 x + 0.1 y + 1) with |δz| ≤ 0.5 mm.
    n_c = np.array([0.2, 0.1, 1.0])
    n_w = T[:3, :3] @ n_c
    d_w = 2.0 + n_w @ T[:3, 3]
    slope = cam @ n_c / z
    assert np.all(np.abs(f0.points @ n_w - d_w) <= 0.5e-3 * slope + 1e-12)
    # The camera centre is every hit's origin; no hole pixel came back.
    np.testing.assert_array_equal(f0.origins, np.broadcast_to(T[:3, 3], f0.points.shape))
    np.testing.assert_array_equal(f0.origin, T[:3, 3])
    assert len(f0.points) == H * W - 40
    points, origins = f0  # unpacks as GPMap.update takes it
    assert points is f0.points and origins is f0.origins


def test_stride_depth_scale_and_max_depth(folder):
    mm = plane_depth_mm()
    (f,) = tm.load_3dmatch(folder, [7], stride=3)
    sub = mm[::3, ::3]
    assert len(f.points) == np.count_nonzero(sub)
    assert (f.pixels % 3 == 0).all()
    # depth_scale: the same image read as 0.1 mm units is 10x closer.
    (g,) = tm.load_3dmatch(folder, [7], stride=3, depth_scale=10000.0)
    np.testing.assert_allclose(g.points, f.points / 10, rtol=1e-12)
    # max_depth drops the deeper pixels only.
    cut = float(np.median(mm[mm > 0])) / 1000
    (c,) = tm.load_3dmatch(folder, [7], max_depth=cut)
    assert len(c.points) == np.count_nonzero((mm > 0) & (mm <= cut * 1000 + 1e-9))
    assert c.points[:, 2].max() <= cut


def test_backproject_drops_invalid_depth():
    depth = np.array([[1.0, 0.0], [np.nan, -2.0]])
    K = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1]])
    points, pixels = tm.backproject(depth, K, np.eye(4))
    np.testing.assert_array_equal(points, [[0.0, 0.0, 1.0]])
    np.testing.assert_array_equal(pixels, [[0, 0]])
    with pytest.raises(InputError, match="depth"):
        tm.backproject(np.ones(3), K, np.eye(4))
    with pytest.raises(InputError, match="stride"):
        tm.backproject(depth, K, np.eye(4), stride=0)


def test_errors_name_the_file(folder):
    with pytest.raises(FileFormatError, match=r"frame-000003\.pose\.txt"):
        tm.load_3dmatch(folder, [3])
    (folder / "seq-01" / "frame-000007.pose.txt").write_text("1 0 0\n0 1 0\n")
    with pytest.raises(FileFormatError, match=r"frame-000007\.pose\.txt.*4×4"):
        tm.load_3dmatch(folder, [7])
    (folder / "seq-01" / "frame-000007.pose.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 x\n0 0 0 1\n")
    with pytest.raises(FileFormatError, match="numbers"):
        tm.load_3dmatch(folder, [7])
    (folder / "seq-01" / "frame-000007.pose.txt").write_text("2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    with pytest.raises(FileFormatError, match="rigid"):
        tm.load_3dmatch(folder, [7])
    # An 8-bit colour image and a corrupted file are refused.
    png = folder / "seq-01" / "frame-000000.depth.png"
    Image.fromarray(np.zeros((H, W, 3), np.uint8)).save(png)
    with pytest.raises(FileFormatError, match="16-bit"):
        tm.load_3dmatch(folder, [0])
    png.write_bytes(b"\x89PNG not really")
    with pytest.raises(FileFormatError, match=r"frame-000000\.depth\.png"):
        tm.load_3dmatch(folder, [0])
    (folder / "camera-intrinsics.txt").write_text("1 0 0\n0 1 0\n0 0 0\n")
    with pytest.raises(FileFormatError, match="pinhole"):
        tm.load_3dmatch(folder)
    (folder / "camera-intrinsics.txt").unlink()
    with pytest.raises(FileFormatError, match=r"camera-intrinsics\.txt"):
        tm.load_3dmatch(folder)


def test_input_errors(folder, tmp_path):
    with pytest.raises(InputError, match="frames"):
        tm.load_3dmatch(folder, [])
    with pytest.raises(InputError, match="stride"):
        tm.load_3dmatch(folder, stride=0)
    with pytest.raises(InputError, match="depth_scale"):
        tm.load_3dmatch(folder, depth_scale=0)
    with pytest.raises(FileFormatError, match="no such folder"):
        tm.frame_ids(tmp_path / "nowhere")
    (tmp_path / "empty" / "seq-01").mkdir(parents=True)
    with pytest.raises(FileFormatError, match="no frame"):
        tm.frame_ids(tmp_path / "empty")


REAL = SHARED_DATA / "3dmatch_seq01"


@pytest.fixture(scope="module")
def real():
    if not (REAL / "camera-intrinsics.txt").is_file():
        pytest.skip(f"the 3DMatch sample is not at {REAL}")
    return REAL


def test_real_frames(real):
    assert tm.frame_ids(real) == [0, 1, 2, 116, 422]
    frames = tm.load_3dmatch(real, stride=6)
    for f in frames:
        T = tm.read_pose(real / "seq-01" / f"{f.name}.pose.txt")
        np.testing.assert_array_equal(f.origin, T[:3, 3])
        # 80 x 107 pixels at stride 6, about 13% without a return (SOURCE.md: 640 x 480).
        assert 0.8 * 80 * 107 < len(f.points) <= 80 * 107
        depth = np.linalg.norm(f.points - f.origins, axis=1)
        # An indoor scene seen by a structured-light camera: 0.5 m to 10 m, median 3-4.5 m.
        assert 0.5 < depth.min() and depth.max() < 10.0
        assert 3.0 < np.median(depth) < 4.5


def test_real_frame_matches_open3d(real):
    o3d = pytest.importorskip("open3d")
    K = tm.read_intrinsics(real / "camera-intrinsics.txt")
    T = tm.read_pose(real / "seq-01" / "frame-000001.pose.txt")
    mm = np.asarray(Image.open(real / "seq-01" / "frame-000001.depth.png"))
    intrinsic = o3d.camera.PinholeCameraIntrinsic(640, 480, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    cloud = o3d.geometry.PointCloud.create_from_depth_image(
        o3d.geometry.Image(mm), intrinsic, np.linalg.inv(T), depth_scale=1000.0, depth_trunc=100.0
    )
    (f,) = tm.load_3dmatch(real, [1])
    ref = np.asarray(cloud.points)
    assert ref.shape == f.points.shape
    np.testing.assert_allclose(f.points, ref, atol=1e-5)  # Open3D computes in float32
