"""ROS bags without ROS: ``sensor_msgs/msg/PointCloud2`` clouds and their poses as scans.

Reads ROS 1 ``.bag`` files and ROS 2 bags (a ``.db3`` sqlite3 or ``.mcap`` file, or a
bag directory with ``metadata.yaml``) with the pure-Python `rosbags
<https://gitlab.com/ternaris/rosbags>`_ package (the optional extra ``ros``:
``pip install 'gpmap3d[ros]'``). Each cloud is one scan ``(points, origin)`` in the
world frame, read when it is asked for (:class:`BagScans`).

Poses come from either

* ``/tf`` and ``/tf_static`` (``tf2_msgs/msg/TFMessage``): the transforms are chained
  from the cloud's ``header.frame_id`` to a fixed ``frame`` (e.g. ``map`` or ``odom``).
  A dynamic transform is **interpolated** at the cloud's stamp (linear in translation,
  slerp in rotation), as tf2's ``lookupTransform`` does: transforms are usually
  published faster than the clouds but never at the same instants, and taking the
  nearest one would move every point by up to half a publishing period times the
  sensor's speed. A stamp outside a transform's time span is clamped to its end if
  within ``tolerance`` seconds (tf2 would refuse), else the cloud has no pose;
* a ``geometry_msgs/msg/PoseStamped``, ``PoseWithCovarianceStamped`` or
  ``nav_msgs/msg/Odometry`` topic, the pose of the sensor (the cloud's frame) in the
  world, taken at the **nearest** stamp within ``tolerance`` seconds
  (:func:`gpmap3d.sensors.tum.associate`, as for TUM ground truth).

Stamps are the messages' ``header.stamp`` (the bag's record time where it is zero).
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from .._validation import check_choice, check_positive
from ..exceptions import FileFormatError, InputError, MissingDependencyError
from .tum import associate, quaternion_matrix

__all__ = [
    "CLOUD_TYPE",
    "POSE_TYPES",
    "BagScans",
    "TransformTree",
    "cloud_points",
    "open_bag",
    "write_bag",
]

CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
TF_TYPE = "tf2_msgs/msg/TFMessage"
TF_TOPICS = ("/tf", "/tf_static")
#: Pose topic types :class:`BagScans` reads.
POSE_TYPES = (
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "nav_msgs/msg/Odometry",
)
_FLOATS = {7: "f4", 8: "f8"}  # sensor_msgs/PointField FLOAT32, FLOAT64
_DATATYPES = {1: "INT8", 2: "UINT8", 3: "INT16", 4: "UINT16", 5: "INT32", 6: "UINT32"}


def _rosbags():
    """``(AnyReader, default typestore)``, or MissingDependencyError naming the extra."""
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise MissingDependencyError(
            "reading ROS bags needs the 'rosbags' package: pip install 'gpmap3d[ros]'"
        ) from None
    return AnyReader, get_typestore(Stores.ROS2_HUMBLE)


def _open_reader(path: Path):
    AnyReader, store = _rosbags()
    reader = AnyReader([path], default_typestore=store)
    reader.open()
    return reader


def _stamp(header, fallback_ns: int) -> float:
    """Seconds of a ``std_msgs/Header`` stamp (``fallback_ns`` where it is zero)."""
    s = header.stamp
    return (s.sec + s.nanosec * 1e-9) if (s.sec or s.nanosec) else fallback_ns * 1e-9


def _frame(name: str) -> str:
    return name.lstrip("/")  # ROS 1 frames are often written "/map"


def _pose(t, q, where: str) -> np.ndarray:
    """4×4 pose from a translation (x, y, z) and a quaternion (x, y, z, w) message."""
    T = np.eye(4)
    qv = [q.x, q.y, q.z, q.w]
    if not np.isfinite(qv).all() or np.linalg.norm(qv) < 1e-9:
        raise FileFormatError(f"{where}: a zero or non-finite quaternion {qv}")
    T[:3, :3] = quaternion_matrix(qv)
    T[:3, 3] = t.x, t.y, t.z
    return T


def cloud_points(msg, where: str = "cloud") -> np.ndarray:
    """The finite points (N, 3) float64 of a ``sensor_msgs/msg/PointCloud2``, in its frame.

    Reads the ``x``, ``y``, ``z`` fields (FLOAT32 or FLOAT64, any offsets, ``point_step``,
    ``row_step`` and byte order); points with a NaN or infinite coordinate are dropped,
    whatever ``is_dense`` says.

    Raises
    ------
    FileFormatError
        Missing or non-float x/y/z fields, or fewer data bytes than the header implies.
    """
    fields = {f.name: f for f in msg.fields}
    if missing := [n for n in "xyz" if n not in fields]:
        raise FileFormatError(
            f"{where}: PointCloud2 without field(s) {', '.join(missing)} "
            f"(fields: {', '.join(fields) or 'none'})"
        )
    order = ">" if msg.is_bigendian else "<"
    formats, offsets = [], []
    for n in "xyz":
        f = fields[n]
        if f.datatype not in _FLOATS:
            name = _DATATYPES.get(f.datatype, str(f.datatype))
            raise FileFormatError(
                f"{where}: PointCloud2 field {n!r} is {name}; only FLOAT32 and FLOAT64 are read"
            )
        formats.append(order + _FLOATS[f.datatype])
        offsets.append(f.offset)
        if f.offset + int(_FLOATS[f.datatype][1]) > msg.point_step:
            raise FileFormatError(f"{where}: field {n!r} lies outside point_step {msg.point_step}")
    h, w, step, row = msg.height, msg.width, msg.point_step, msg.row_step
    data = np.asarray(msg.data, dtype=np.uint8)
    if h * w == 0:
        return np.empty((0, 3))
    if row < w * step or len(data) < (h - 1) * row + w * step:
        raise FileFormatError(
            f"{where}: {len(data)} data bytes for {h}×{w} points of {step} bytes, row_step {row}"
        )
    if row != w * step:  # padded rows: keep each row's points
        data = np.concatenate([data[i * row : i * row + w * step] for i in range(h)])
    dtype = np.dtype({"names": list("xyz"), "formats": formats, "offsets": offsets,
                      "itemsize": step})  # fmt: skip
    rec = np.frombuffer(np.ascontiguousarray(data[: h * w * step]), dtype=dtype, count=h * w)
    pts = np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(np.float64)
    return pts[np.isfinite(pts).all(axis=1)]


class TransformTree:
    """The transforms of ``/tf`` and ``/tf_static``: a tree of frames, each with one parent.

    :meth:`add` the ``geometry_msgs/TransformStamped`` messages, then :meth:`lookup`.
    """

    def __init__(self) -> None:
        self._edges: dict[str, tuple[str, bool, list[float], list[np.ndarray]]] = {}
        self._sorted: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # child: stamps, order

    @property
    def frames(self) -> set[str]:
        return set(self._edges) | {e[0] for e in self._edges.values()}

    def add(self, parent: str, child: str, stamp: float, T: np.ndarray, static: bool) -> None:
        """Record ``T`` (4, 4), the pose of ``child`` in ``parent``, at ``stamp`` seconds."""
        parent, child = _frame(parent), _frame(child)
        old = self._edges.get(child)
        if old is not None and old[1] and not static:
            return  # a child's static transform wins over dynamic ones
        if old is None or old[0] != parent or (static and not old[1]):
            old = self._edges[child] = (parent, static, [], [])
        old[2].append(stamp)
        old[3].append(T)
        self._sorted.pop(child, None)

    def _edge(self, child: str, t: float, tolerance: float) -> np.ndarray:
        parent, static, stamps, poses = self._edges[child]
        if static:
            return poses[-1]
        if child not in self._sorted:  # sorted once, not per lookup
            order = np.argsort(stamps, kind="stable")
            self._sorted[child] = np.asarray(stamps)[order], order
        s, order = self._sorted[child]
        if t < s[0] - tolerance or t > s[-1] + tolerance:
            raise FileFormatError(
                f"no transform {parent} -> {child} at t = {t:.6f} s (it spans "
                f"{s[0]:.6f} to {s[-1]:.6f} s; tolerance {tolerance} s)"
            )
        j = int(np.searchsorted(s, t))
        if j == 0 or j == len(s) or s[j] == t:
            return poses[order[min(j, len(s) - 1)]]
        a = (t - s[j - 1]) / (s[j] - s[j - 1])
        T0, T1 = poses[order[j - 1]], poses[order[j]]
        T = np.eye(4)
        T[:3, :3] = Slerp([0.0, 1.0], Rotation.from_matrix([T0[:3, :3], T1[:3, :3]]))(a).as_matrix()
        T[:3, 3] = (1 - a) * T0[:3, 3] + a * T1[:3, 3]
        return T

    def _chain(self, frame: str) -> list[str]:
        chain = [frame]
        while chain[-1] in self._edges and len(chain) <= len(self._edges):
            chain.append(self._edges[chain[-1]][0])
        return chain

    def lookup(self, target: str, source: str, t: float, tolerance: float = 0.05) -> np.ndarray:
        """The pose (4, 4) of frame ``source`` in frame ``target`` at ``t`` seconds.

        Raises
        ------
        FileFormatError
            No chain of transforms joins the frames, or one is not known at ``t``.
        """
        target, source = _frame(target), _frame(source)
        up, down = self._chain(source), self._chain(target)
        common = next((f for f in up if f in down), None)
        if common is None:
            raise FileFormatError(
                f"no chain of /tf transforms from {source!r} to {target!r} "
                f"(frames: {', '.join(sorted(self.frames)) or 'none'})"
            )

        def to_common(chain: list[str]) -> np.ndarray:
            T = np.eye(4)
            for child in chain[: chain.index(common)]:
                T = self._edge(child, t, tolerance) @ T
            return T

        return np.linalg.solve(to_common(down), to_common(up))


class BagScans(Sequence):
    """The clouds of a bag topic as scans ``(points, origin)`` in the world frame.

    Poses and the list of clouds are read when the bag is opened; a cloud's points only
    when it is asked for (iterating reads the bag once; ``scans[i]`` reads up to cloud
    ``i``). Use :func:`open_bag`.

    Attributes
    ----------
    stamps : (N,) ndarray
        Each cloud's time, seconds.
    frame_ids : list of str
        Each cloud's ``header.frame_id``.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        cloud_topic: str,
        *,
        pose_topic: str | None,
        frame: str | None,
        max_range: float | None,
        tolerance: float,
    ) -> None:
        self.path, self.cloud_topic = Path(path), cloud_topic
        self.pose_topic, self.frame = pose_topic, frame
        self.max_range, self.tolerance = max_range, tolerance
        self.tree = TransformTree()
        self._pose_stamps = np.empty(0)
        self._poses: list[np.ndarray] = []
        stamps, frame_ids = [], []
        with self._reader() as (reader, clouds):
            if pose_topic is not None:
                self._read_poses(reader)
            else:
                self._read_tf(reader)
            for _, msg, ns in self._messages(reader, clouds):
                stamps.append(_stamp(msg.header, ns))
                frame_ids.append(_frame(msg.header.frame_id))
        self.stamps, self.frame_ids = np.array(stamps, dtype=np.float64), frame_ids
        if not stamps:
            raise FileFormatError(f"{self.path}: topic {cloud_topic} has no messages")
        self.sensor_poses = [self._sensor_pose(i) for i in range(len(stamps))]

    # ------------------------------------------------------------------ reading
    @contextmanager
    def _reader(self):
        """The open reader and the cloud topic's connections."""
        try:
            reader = _open_reader(self.path)
        except MissingDependencyError:
            raise
        except Exception as exc:  # rosbags raises many kinds on a damaged file
            raise FileFormatError(f"{self.path}: cannot read the bag: {exc}") from None
        try:
            _check_topic(self.path, reader.topics, self.cloud_topic, (CLOUD_TYPE,), "--cloud-topic")
            yield reader, [c for c in reader.connections if c.topic == self.cloud_topic]
        finally:
            reader.close()

    def _messages(self, reader, connections):
        for conn, ns, raw in reader.messages(connections=connections):
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except Exception as exc:  # a truncated or corrupt message
                what = f"{self.path}: cannot decode a {conn.topic} message"
                raise FileFormatError(f"{what}: {exc}") from None
            yield conn, msg, ns

    def _read_poses(self, reader) -> None:
        _check_topic(self.path, reader.topics, self.pose_topic, POSE_TYPES, "--pose-topic")
        conns = [c for c in reader.connections if c.topic == self.pose_topic]
        stamps, poses = [], []
        for _, msg, ns in self._messages(reader, conns):
            p = msg.pose if hasattr(msg.pose, "position") else msg.pose.pose
            stamps.append(_stamp(msg.header, ns))
            poses.append(_pose(p.position, p.orientation, f"{self.path}: {self.pose_topic}"))
        if not stamps:
            raise FileFormatError(f"{self.path}: topic {self.pose_topic} has no messages")
        order = np.argsort(stamps, kind="stable")
        self._pose_stamps = np.asarray(stamps)[order]
        self._poses = [poses[k] for k in order]

    def _read_tf(self, reader) -> None:
        topics = reader.topics
        present = [t for t in TF_TOPICS if t in topics]
        if not present:
            raise FileFormatError(
                f"{self.path}: no /tf or /tf_static topic for --frame {self.frame}; give "
                f"--pose-topic (topics: {_topic_list(topics)})"
            )
        for t in present:
            _check_topic(self.path, topics, t, (TF_TYPE,), "tf topic")
        conns = [c for c in reader.connections if c.topic in present]
        for conn, msg, _ in self._messages(reader, conns):
            for tr in msg.transforms:
                where = f"{self.path}: {conn.topic} {tr.header.frame_id} -> {tr.child_frame_id}"
                T = _pose(tr.transform.translation, tr.transform.rotation, where)
                stamp = _stamp(tr.header, 0)
                static = conn.topic == "/tf_static"
                self.tree.add(tr.header.frame_id, tr.child_frame_id, stamp, T, static)

    def _sensor_pose(self, i: int) -> np.ndarray:
        t, where = self.stamps[i], f"{self.path}: cloud {i + 1} (t = {self.stamps[i]:.6f} s)"
        if self.pose_topic is None:
            try:
                return self.tree.lookup(self.frame, self.frame_ids[i], t, self.tolerance)
            except FileFormatError as exc:
                raise FileFormatError(f"{where}: no pose: {exc}") from None
        j = associate([t], self._pose_stamps, self.tolerance)[0]
        if j < 0:
            raise FileFormatError(
                f"{where}: no pose on {self.pose_topic} within {self.tolerance} s "
                f"(poses span {self._pose_stamps[0]:.6f} to {self._pose_stamps[-1]:.6f} s)"
            )
        return self._poses[j]

    # ------------------------------------------------------------------ Sequence
    def __len__(self) -> int:
        return len(self.stamps)

    def _scan(self, i: int, msg) -> tuple[np.ndarray, np.ndarray]:
        local = cloud_points(msg, f"{self.path}: cloud {i + 1} on {self.cloud_topic}")
        if self.max_range is not None:
            local = local[np.linalg.norm(local, axis=1) <= self.max_range]
        T = self.sensor_poses[i]
        return local @ T[:3, :3].T + T[:3, 3], T[:3, 3].copy()

    def __iter__(self) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        with self._reader() as (reader, clouds):
            for i, (_, msg, _ns) in enumerate(self._messages(reader, clouds)):
                if i < len(self):
                    yield self._scan(i, msg)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"cloud index {i} out of range for {n} clouds")
        i %= n
        for k, scan in enumerate(self):
            if k == i:
                return scan
        raise IndexError(i)  # pragma: no cover - the bag changed under us


def _topic_list(topics) -> str:
    return ", ".join(f"{k} ({v.msgtype})" for k, v in sorted(topics.items())) or "none"


def _check_topic(path, topics, topic, types, option) -> None:
    if topic not in topics:
        raise FileFormatError(
            f"{path}: no topic {topic} ({option}); the bag has: {_topic_list(topics)}"
        )
    if topics[topic].msgtype not in types:
        raise FileFormatError(
            f"{path}: topic {topic} ({option}) is {topics[topic].msgtype}, "
            f"expected {' or '.join(types)}"
        )


def open_bag(
    path: str | os.PathLike,
    cloud_topic: str,
    *,
    pose_topic: str | None = None,
    frame: str | None = None,
    max_range: float | None = None,
    tolerance: float = 0.05,
) -> BagScans:
    """The PointCloud2 messages of a ROS bag topic, as a lazy sequence of world-frame scans.

    Parameters
    ----------
    path : path-like
        ROS 1 ``.bag``, ROS 2 ``.db3`` / ``.mcap`` file or ROS 2 bag directory.
    cloud_topic : str
        A ``sensor_msgs/msg/PointCloud2`` topic.
    pose_topic : str, optional
        A PoseStamped / PoseWithCovarianceStamped / Odometry topic: the sensor's pose in
        the world (nearest stamp within ``tolerance``).
    frame : str, optional
        The world frame of ``/tf`` (e.g. ``"map"``, ``"odom"``); give it or ``pose_topic``.
    max_range : float, optional
        Drop points farther than this from the sensor, metres.
    tolerance : float
        Largest time between a cloud and its pose, seconds (/tf: beyond a transform's
        time span).

    Raises
    ------
    MissingDependencyError
        Without the ``ros`` extra (``rosbags``).
    FileFormatError
        An unreadable bag, a missing topic (the message lists the bag's topics), a wrong
        message type, or a cloud without a pose.
    InputError
        Neither or both of ``pose_topic`` and ``frame``, or a bad number.
    """
    if (pose_topic is None) == (frame is None):
        raise InputError("give either a pose topic (--pose-topic) or a /tf world frame (--frame)")
    if max_range is not None:
        max_range = check_positive(max_range, "max_range")
    tolerance = check_positive(tolerance, "tolerance", allow_zero=True)
    _rosbags()  # the missing extra first, before the path
    if not Path(path).exists():
        raise FileFormatError(f"{path}: no such bag")
    return BagScans(
        path, cloud_topic, pose_topic=pose_topic, frame=frame, max_range=max_range,
        tolerance=tolerance,
    )  # fmt: skip


def write_bag(
    path: str | os.PathLike,
    scans,
    *,
    cloud_topic: str = "/cloud",
    pose_topic: str = "/pose",
    storage: str = "sqlite3",
    period: float = 0.1,
) -> Path:
    """Write scans ``(points, origin)`` as a ROS 2 bag directory (``storage`` "sqlite3" or
    "mcap"): a FLOAT32 PointCloud2 per scan in frame ``sensor`` (axes along the world's,
    at the origin) and its ``PoseStamped`` on ``pose_topic``, ``period`` seconds apart.

    For examples and for handing gpmap3d's scans to ROS tools; read it back with
    ``open_bag(path, cloud_topic, pose_topic=pose_topic)``. Returns ``path``.
    """
    _, ts = _rosbags()
    from rosbags.rosbag2 import StoragePlugin, Writer

    T, G, path = ts.types, "geometry_msgs/msg/", Path(path)
    storage = check_choice(storage, "storage", ("sqlite3", "mcap"))
    plugin = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}[storage]
    xyz = [T["sensor_msgs/msg/PointField"](name=n, offset=4 * k, datatype=7, count=1)
           for k, n in enumerate("xyz")]  # fmt: skip
    with Writer(path, version=9, storage_plugin=plugin) as w:
        clouds = w.add_connection(cloud_topic, CLOUD_TYPE, typestore=ts)
        poses = w.add_connection(pose_topic, POSE_TYPES[0], typestore=ts)
        for k, (points, origin) in enumerate(scans):
            ns = (k + 1) * round(period * 1e9)
            stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
            local = (np.asarray(points, np.float64) - origin).astype("<f4")
            cloud = T[CLOUD_TYPE](
                T["std_msgs/msg/Header"](stamp=stamp, frame_id="sensor"),
                1, len(local), xyz, False, 12, 12 * len(local), local.view(np.uint8).ravel(), True,
            )  # fmt: skip
            where = T[G + "Point"](x=origin[0], y=origin[1], z=origin[2])
            p = T[G + "Pose"](position=where, orientation=T[G + "Quaternion"](0.0, 0.0, 0.0, 1.0))
            pose = T[POSE_TYPES[0]](T["std_msgs/msg/Header"](stamp=stamp, frame_id="map"), p)
            w.write(clouds, ns, ts.serialize_cdr(cloud, CLOUD_TYPE))
            w.write(poses, ns, ts.serialize_cdr(pose, POSE_TYPES[0]))
    return path
