"""ROS bags without ROS (:mod:`gpmap3d.sensors.bags`): the tests write their own bags with
rosbags' writers (ROS 1, ROS 2 sqlite3 and mcap), with clouds of the demo scene in a
moving sensor frame, and read them back against the world points they were made from."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gpmap3d.cli import main
from gpmap3d.datasets import synthetic
from gpmap3d.exceptions import FileFormatError, InputError, MissingDependencyError
from gpmap3d.sensors import bags, open_bag

rosbags = pytest.importorskip("rosbags")
from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin  # noqa: E402
from rosbags.rosbag2 import Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402

N_SCANS = 4
T0 = 1_700_000_000.0  # seconds, a realistic epoch stamp
DT = 0.5


def pose(R, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def world_scans(n_rays=(40, 40)):
    """The demo scene seen from N_SCANS sensor poses: (world points, T_world_sensor) each."""
    scene = synthetic.demo_scene()
    rng = np.random.default_rng(3)
    out = []
    for o in synthetic.demo_origins(N_SCANS):
        pts, origin = synthetic.scan(scene, scene.center + o, n_rays=n_rays)
        out.append((pts, pose(Rotation.random(random_state=rng).as_matrix(), origin)))
    return scene, out


# A static map -> odom, a dynamic odom -> base, a static base -> sensor.
A = pose(Rotation.from_euler("z", 30, degrees=True).as_matrix(), [1.0, -2.0, 0.1])
C = pose(Rotation.from_euler("xy", [90, -10], degrees=True).as_matrix(), [0.1, 0.0, 0.3])


class BagWriter:
    """Messages of one ROS version: ``add(topic, type)``, ``write(topic, stamp, msg)``."""

    def __init__(self, path, kind: str) -> None:
        self.ros1 = kind == "ros1"
        self.ts = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        if self.ros1:  # noetic's store has no tf2_msgs
            self.ts.register(
                get_types_from_msg(
                    "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
                )
            )
        if self.ros1:
            self.w = Writer1(path)
        else:
            plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
            self.w = Writer2(path, version=9, storage_plugin=plugin)
        self.w.open()
        self.conns = {}

    def add(self, topic, msgtype):
        self.conns[topic] = self.w.add_connection(topic, msgtype, typestore=self.ts)

    def write(self, topic, stamp, msg):
        conn = self.conns[topic]
        ser = self.ts.serialize_ros1 if self.ros1 else self.ts.serialize_cdr
        self.w.write(conn, round(stamp * 1e9), ser(msg, conn.msgtype))

    def close(self):
        self.w.close()

    # messages
    def T(self, name):
        return self.ts.types[name]

    def header(self, stamp, frame):
        sec = int(stamp)
        Time = self.T("builtin_interfaces/msg/Time")
        t = Time(sec=sec, nanosec=round((stamp - sec) * 1e9))
        H = self.T("std_msgs/msg/Header")
        return H(seq=0, stamp=t, frame_id=frame) if self.ros1 else H(stamp=t, frame_id=frame)

    def cloud(self, stamp, frame, local, *, dtype="<f8", pad=0, row_pad=0, height=1):
        """A PointCloud2 of ``local`` (N, 3) with an extra 'intensity' field and padding."""
        PF = self.T("sensor_msgs/msg/PointField")
        size = np.dtype(dtype).itemsize
        code = 7 if size == 4 else 8
        step = 4 + 3 * size + pad  # intensity (float32) first, then x y z, then padding
        n = len(local)
        width = n // height
        rec = np.zeros((height, width * step + row_pad), dtype=np.uint8)
        body = rec[:, : width * step].reshape(height, width, step)
        xyz = np.ascontiguousarray(local[: height * width].astype(dtype))
        body[:, :, 4 : 4 + 3 * size] = xyz.view(np.uint8).reshape(height, width, 3 * size)
        fields = [PF(name="intensity", offset=0, datatype=7, count=1)] + [
            PF(name=c, offset=4 + k * size, datatype=code, count=1) for k, c in enumerate("xyz")
        ]
        return self.T("sensor_msgs/msg/PointCloud2")(
            header=self.header(stamp, frame),
            height=height,
            width=width,
            fields=fields,
            is_bigendian=dtype.startswith(">"),
            point_step=step,
            row_step=width * step + row_pad,
            data=rec.reshape(-1),
            is_dense=False,
        )

    def _geo(self, T):
        q = Rotation.from_matrix(T[:3, :3]).as_quat()
        G = "geometry_msgs/msg/"
        return (
            self.T(G + "Vector3")(x=T[0, 3], y=T[1, 3], z=T[2, 3]),
            self.T(G + "Quaternion")(x=q[0], y=q[1], z=q[2], w=q[3]),
        )

    def tf(self, stamp, parent, child, T):
        v, q = self._geo(T)
        G = "geometry_msgs/msg/"
        tr = self.T(G + "TransformStamped")(
            header=self.header(stamp, parent),
            child_frame_id=child,
            transform=self.T(G + "Transform")(translation=v, rotation=q),
        )
        return self.T("tf2_msgs/msg/TFMessage")(transforms=[tr])

    def pose(self, stamp, T, kind="PoseStamped"):
        v, q = self._geo(T)
        G = "geometry_msgs/msg/"
        p = self.T(G + "Pose")(position=self.T(G + "Point")(x=v.x, y=v.y, z=v.z), orientation=q)
        if kind == "PoseStamped":
            return self.T(G + "PoseStamped")(header=self.header(stamp, "map"), pose=p)
        cov = self.T(G + "PoseWithCovariance")(pose=p, covariance=np.zeros(36))
        tw = self.T(G + "TwistWithCovariance")(
            twist=self.T(G + "Twist")(linear=v, angular=v), covariance=np.zeros(36)
        )
        return self.T("nav_msgs/msg/Odometry")(
            header=self.header(stamp, "map"), child_frame_id="sensor", pose=cov, twist=tw
        )


def locals_with_nans(pts, T):
    local = (pts - T[:3, 3]) @ T[:3, :3]
    with_nan = local.copy()
    with_nan[::7] = np.nan  # dropped by the reader, whatever is_dense says
    return local, with_nan


def write_bag(path, kind, scans, *, poses="tf", dtype="<f8", pose_type="PoseStamped", **cloud):
    w = BagWriter(path, kind)
    w.add("/cloud", "sensor_msgs/msg/PointCloud2")
    if poses == "tf":
        w.add("/tf", "tf2_msgs/msg/TFMessage")
        w.add("/tf_static", "tf2_msgs/msg/TFMessage")
        w.write("/tf_static", T0, w.tf(T0, "map", "odom", A))
        w.write("/tf_static", T0, w.tf(T0, "/base", "sensor", C))  # a ROS 1 style "/base"
    else:
        msgtype = "geometry_msgs/msg/PoseStamped"
        w.add("/pose", msgtype if pose_type == "PoseStamped" else "nav_msgs/msg/Odometry")
    for k, (pts, T) in enumerate(scans):
        t = T0 + 1 + k * DT
        if poses == "tf":
            # odom -> base at t ± 0.04 s, whose interpolation at t is B exactly
            B = np.linalg.inv(A) @ T @ np.linalg.inv(C)
            w_ = Rotation.from_rotvec([0.02, -0.05, 0.1])
            R0 = (Rotation.from_matrix(B[:3, :3]) * w_.inv()).as_matrix()
            R1 = (Rotation.from_matrix(B[:3, :3]) * w_).as_matrix()
            v = np.array([0.01, 0.03, -0.02])
            w.write("/tf", t - 0.04, w.tf(t - 0.04, "odom", "base", pose(R0, B[:3, 3] - v)))
            w.write("/tf", t + 0.04, w.tf(t + 0.04, "odom", "base", pose(R1, B[:3, 3] + v)))
        else:  # the right pose 0.01 s late, a wrong one 0.2 s later (not the nearest)
            w.write("/pose", t + 0.01, w.pose(t + 0.01, T, pose_type))
            w.write("/pose", t + 0.2, w.pose(t + 0.2, A @ T, pose_type))
        _, local = locals_with_nans(pts, T)
        w.write("/cloud", t, w.cloud(t, "sensor", local, dtype=dtype, **cloud))
    w.close()


def expected(pts, T, height=1):
    _, local = locals_with_nans(pts, T)
    n = len(local) // height * height
    keep = np.isfinite(local[:n]).all(axis=1)
    return pts[:n][keep]


@pytest.fixture(scope="module")
def scene_scans():
    return world_scans()


@pytest.mark.parametrize(
    ("kind", "name", "options"),
    [
        ("ros1", "a.bag", {}),
        ("sqlite3", "b", {"dtype": ">f8", "pad": 3, "row_pad": 5, "height": 2}),
        ("mcap", "c", {"dtype": "<f4", "pad": 4}),
    ],
)
def test_clouds_and_tf_chains_read_back_to_the_world_points(tmp_path, scene_scans, kind, name,
                                                            options):  # fmt: skip
    _, scans = scene_scans
    path = tmp_path / name
    write_bag(path, kind, scans, **options)
    inputs = [path]
    if kind != "ros1":  # the bag directory and its single storage file
        inputs.append(next(path.glob("*.db3" if kind == "sqlite3" else "*.mcap")))
    tol = 1e-6 if options.get("dtype") == "<f4" else 1e-9
    for p in inputs:
        seq = open_bag(p, "/cloud", frame="map")
        assert len(seq) == N_SCANS and seq.frame_ids == ["sensor"] * N_SCANS
        np.testing.assert_allclose(seq.stamps, T0 + 1 + DT * np.arange(N_SCANS), atol=1e-6)
        got = list(seq)
        assert len(got) == N_SCANS
        for (pts, T), (wp, origin) in zip(scans, got, strict=True):
            ref = expected(pts, T, options.get("height", 1))
            assert wp.shape == ref.shape
            np.testing.assert_allclose(wp, ref, atol=tol, rtol=0)
            np.testing.assert_allclose(origin, T[:3, 3], atol=1e-9, rtol=0)
        np.testing.assert_array_equal(seq[2][0], got[2][0])  # random access = iteration
        np.testing.assert_array_equal(seq[-1][1], got[-1][1])
    # The odom frame: the static map -> odom left out.
    wp, origin = open_bag(path, "/cloud", frame="odom")[0]
    Ainv = np.linalg.inv(A)
    np.testing.assert_allclose(origin, Ainv[:3, :3] @ scans[0][1][:3, 3] + Ainv[:3, 3], atol=1e-9)


@pytest.mark.parametrize(("kind", "pose_type"), [("ros1", "Odometry"), ("mcap", "PoseStamped")])
def test_a_pose_topic_gives_the_nearest_pose(tmp_path, scene_scans, kind, pose_type):
    _, scans = scene_scans
    path = tmp_path / ("p.bag" if kind == "ros1" else "p")
    write_bag(path, kind, scans, poses="topic", pose_type=pose_type)
    seq = open_bag(path, "/cloud", pose_topic="/pose", max_range=10.0)
    for (pts, T), (wp, origin) in zip(scans, seq, strict=True):
        np.testing.assert_allclose(wp, expected(pts, T), atol=1e-9, rtol=0)
        np.testing.assert_allclose(origin, T[:3, 3], atol=1e-9, rtol=0)
    # A tolerance below the 0.01 s offset leaves the clouds without a pose.
    with pytest.raises(FileFormatError, match=r"cloud 1 .*no pose on /pose within 0.005 s"):
        open_bag(path, "/cloud", pose_topic="/pose", tolerance=0.005)
    # max_range drops far points (in the sensor frame).
    near = open_bag(path, "/cloud", pose_topic="/pose", max_range=0.3)[0][0]
    pts, T = scans[0]
    d = np.linalg.norm(expected(pts, T) - T[:3, 3], axis=1)
    assert len(near) == int((d <= 0.3).sum()) and 0 < len(near) < len(d)


def test_cloud_points_decodes_fields_and_drops_nans():
    w = BagWriter.__new__(BagWriter)
    w.ros1, w.ts = False, get_typestore(Stores.ROS2_HUMBLE)
    local = np.random.default_rng(0).normal(size=(12, 3))
    local[3] = [np.nan, 0, 0]
    local[5] = [0, np.inf, 0]
    for opts in ({}, {"dtype": ">f4", "pad": 1}, {"height": 3, "row_pad": 2}):
        msg = w.cloud(1.0, "s", local, **opts)
        ref = local[np.isfinite(local).all(axis=1)]
        tol = 1e-6 if "f4" in opts.get("dtype", "") else 0
        np.testing.assert_allclose(bags.cloud_points(msg), ref, atol=tol, rtol=tol)
    msg = w.cloud(1.0, "s", local)
    msg.fields[1].datatype = 5  # INT32 x
    with pytest.raises(FileFormatError, match=r"'x' is INT32; only FLOAT32 and FLOAT64"):
        bags.cloud_points(msg)
    msg.fields = msg.fields[2:]
    with pytest.raises(FileFormatError, match=r"without field.* x"):
        bags.cloud_points(msg)
    msg = w.cloud(1.0, "s", local)
    msg.data = msg.data[:-1]
    with pytest.raises(FileFormatError, match=r"data bytes"):
        bags.cloud_points(msg)


def test_tf_interpolates_between_stamps_and_refuses_far_extrapolation():
    tree = bags.TransformTree()
    R0, R1 = Rotation.from_euler("z", 0, degrees=True), Rotation.from_euler("z", 90, degrees=True)
    tree.add("odom", "base", 0.0, pose(R0.as_matrix(), [0, 0, 0]), False)
    tree.add("odom", "base", 1.0, pose(R1.as_matrix(), [2, 0, 0]), False)
    T = tree.lookup("odom", "base", 0.25)
    np.testing.assert_allclose(T[:3, 3], [0.5, 0, 0], atol=1e-12)
    np.testing.assert_allclose(
        T[:3, :3], Rotation.from_euler("z", 22.5, degrees=True).as_matrix(), atol=1e-12
    )
    np.testing.assert_allclose(tree.lookup("base", "odom", 0.25), np.linalg.inv(T), atol=1e-12)
    np.testing.assert_allclose(tree.lookup("odom", "base", 1.04)[:3, 3], [2, 0, 0])  # clamped
    with pytest.raises(FileFormatError, match=r"no transform odom -> base at t = 1.5"):
        tree.lookup("odom", "base", 1.5)
    with pytest.raises(FileFormatError, match=r"no chain of /tf transforms from 'cam' to 'odom'"):
        tree.lookup("odom", "cam", 0.5)


def test_clear_errors(tmp_path, scene_scans, monkeypatch, capsys):
    _, scans = scene_scans
    path = tmp_path / "e.bag"
    write_bag(path, "ros1", scans[:1])
    with pytest.raises(FileFormatError, match=r"no topic /points .*the bag has: /cloud \(sensor"):
        open_bag(path, "/points", frame="map")
    with pytest.raises(FileFormatError, match=r"/tf .*is tf2_msgs/msg/TFMessage, expected geo"):
        open_bag(path, "/cloud", pose_topic="/tf")
    with pytest.raises(FileFormatError, match=r"/tf .*is tf2_msgs/msg/TFMessage, expected sensor"):
        open_bag(path, "/tf", frame="map")
    with pytest.raises(FileFormatError, match=r"no pose: no chain .* from 'sensor' to 'world'"):
        open_bag(path, "/cloud", frame="world")
    with pytest.raises(InputError, match=r"either a pose topic"):
        open_bag(path, "/cloud")
    bad = tmp_path / "junk.bag"
    bad.write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 4)
    with pytest.raises(FileFormatError, match=r"junk.bag: cannot read the bag"):
        open_bag(bad, "/cloud", frame="map")
    with pytest.raises(FileFormatError, match=r"no such bag"):
        open_bag(tmp_path / "none.bag", "/cloud", frame="map")
    # The CLI: one line, exit 2.
    out = str(tmp_path / "out")
    assert main(["map", "--bag", str(path), "--cloud-topic", "/x", "--frame", "map",
                 "--out", out]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert err.startswith("gpmap3d: error:") and "the bag has: /cloud" in err and "\n" not in err
    assert main(["map", "--bag", str(path), "--frame", "map", "--out", out]) == 2
    assert "--cloud-topic" in capsys.readouterr().err
    # Without the extra: MissingDependencyError naming it.
    monkeypatch.setitem(sys.modules, "rosbags.highlevel", None)
    with pytest.raises(MissingDependencyError, match=r"gpmap3d\[ros\]"):
        open_bag(path, "/cloud", frame="map")


def test_cli_maps_a_bag_onto_the_scene(tmp_path, capsys):
    scene, scans = world_scans(n_rays=(64, 64))
    path = tmp_path / "scene"
    write_bag(path, "sqlite3", scans, dtype="<f4")
    out = tmp_path / "out"
    argv = ["map", "--bag", str(path), "--cloud-topic", "/cloud", "--frame", "map",
            "--resolution", "0.004", "--block-size", "0.02", "--no-progress", "--no-pictures",
            "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    assert f"scan {N_SCANS}/{N_SCANS}" in capsys.readouterr().out  # a progress line per cloud
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scans"] == N_SCANS and summary["mesh_faces"] > 0
    assert summary["config"]["inputs"] == [str(path)]
    assert (out / "mesh.ply").is_file() and (out / "map.gpmap").is_file()
    import trimesh

    v = trimesh.load(out / "mesh.ply").vertices
    d = np.abs(scene.sdf(v))
    # 0.08 mm median, 0.36 mm 90th percentile, 3 mm worst when written (4 mm cells)
    assert np.median(d) < 0.001 and np.quantile(d, 0.9) < 0.004 and d.max() < 3 * 0.004


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_write_bag_round_trips_scans(tmp_path, scene_scans, storage):
    scans = [(pts, T[:3, 3]) for pts, T in scene_scans[1]]
    path = bags.write_bag(tmp_path / storage, scans, storage=storage, cloud_topic="/c")
    got = open_bag(path, "/c", pose_topic="/pose", tolerance=0.0)
    assert len(got) == len(scans) and got.frame_ids == ["sensor"] * len(scans)
    for (pts, o), (wp, wo) in zip(scans, got, strict=True):
        np.testing.assert_allclose(wp, pts, atol=1e-7, rtol=0)  # float32 in the sensor frame
        np.testing.assert_array_equal(wo, o)
    with pytest.raises(InputError, match="storage"):
        bags.write_bag(tmp_path / "x", scans, storage="bag")
