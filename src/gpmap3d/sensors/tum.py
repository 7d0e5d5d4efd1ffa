"""The TUM RGB-D layout: ``depth.txt``, ``groundtruth.txt`` and 16-bit depth PNGs.

Layout (Sturm et al., IROS 2012, https://cvg.cit.tum.de/data/datasets/rgbd-dataset/file_formats)::

    depth.txt          "timestamp filename" per line, e.g. "1305031102.16 depth/1305031102.16.png"
    groundtruth.txt    "timestamp tx ty tz qx qy qz qw" per line: the camera-to-world pose
    depth/*.png        16-bit depth, 5000 units per metre, 0 = no return
    intrinsics.json    (not part of TUM's files) fx, fy, cx, cy [, depth_scale]; or .yaml / .yml

Lines starting with ``#`` are comments. Each depth image takes the pose of the nearest
ground-truth timestamp, if it is within ``max_difference`` seconds (0.02 s, as TUM's
``associate.py``); images without one are left out. The quaternion ``(qx, qy, qz, qw)``
is Hamilton's, unit (normalised here), rotating camera axes into the world: the pose is
``T_wc = [R(q) t]``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..exceptions import FileFormatError
from .depth import DepthFrameRef, check_intrinsics

__all__ = [
    "TUM_DEPTH_SCALE",
    "associate",
    "quaternion_matrix",
    "read_file_list",
    "read_intrinsics",
    "read_trajectory",
    "tum_frames",
]

#: Raw depth units per metre of the TUM RGB-D depth PNGs.
TUM_DEPTH_SCALE = 5000.0
_INTRINSICS_NAMES = ("intrinsics.json", "intrinsics.yaml", "intrinsics.yml")


def _rows(path: Path, what: str) -> list[tuple[int, list[str]]]:
    if not path.is_file():
        raise FileFormatError(f"{path}: no such file ({what})")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise FileFormatError(f"{path}: cannot read the {what}: {exc}") from None
    return [
        (n, line.split())
        for n, line in enumerate(text.splitlines(), 1)
        if line.strip() and not line.lstrip().startswith("#")
    ]


def _number(path: Path, line: int, token: str) -> float:
    try:
        v = float(token)
    except ValueError:
        raise FileFormatError(f"{path}, line {line}: {token!r} is not a number") from None
    if not np.isfinite(v):
        raise FileFormatError(f"{path}, line {line}: {token!r} is not finite")
    return v


def read_file_list(path: str | os.PathLike) -> tuple[np.ndarray, list[str]]:
    """Timestamps (N,) and file names of a ``depth.txt`` / ``rgb.txt`` list, in file order.

    Raises
    ------
    FileFormatError
        Missing file, a line without two fields, a timestamp that is not a number, or
        no entry at all.
    """
    path = Path(path)
    stamps, names = [], []
    for n, fields in _rows(path, "file list"):
        if len(fields) < 2:
            raise FileFormatError(f"{path}, line {n}: expected 'timestamp filename'")
        stamps.append(_number(path, n, fields[0]))
        names.append(fields[1])
    if not stamps:
        raise FileFormatError(f"{path}: no entries")
    return np.array(stamps), names


def quaternion_matrix(q) -> np.ndarray:
    """The (3, 3) rotation of a unit quaternion ``(qx, qy, qz, qw)`` (normalised here)."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def read_trajectory(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Timestamps (N,) and camera-to-world poses (N, 4, 4) of a ``groundtruth.txt``,
    sorted by time.

    Raises
    ------
    FileFormatError
        Missing file, a line without 8 numbers, a zero quaternion, or no pose.
    """
    path = Path(path)
    stamps, poses = [], []
    for n, fields in _rows(path, "trajectory"):
        if len(fields) != 8:
            raise FileFormatError(
                f"{path}, line {n}: expected 'timestamp tx ty tz qx qy qz qw', "
                f"got {len(fields)} fields"
            )
        v = [_number(path, n, f) for f in fields]
        if np.linalg.norm(v[4:]) < 1e-9:
            raise FileFormatError(f"{path}, line {n}: the quaternion is zero")
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = quaternion_matrix(v[4:]), v[1:4]
        stamps.append(v[0])
        poses.append(T)
    if not stamps:
        raise FileFormatError(f"{path}: no poses")
    order = np.argsort(stamps, kind="stable")
    return np.array(stamps)[order], np.array(poses)[order]


def associate(stamps, reference, max_difference: float = 0.02) -> np.ndarray:
    """Index (N,) of the nearest ``reference`` timestamp (sorted) to each of ``stamps``,
    or -1 where the nearest is more than ``max_difference`` seconds away."""
    stamps = np.asarray(stamps, dtype=np.float64)
    reference = np.asarray(reference, dtype=np.float64)
    hi = np.clip(np.searchsorted(reference, stamps), 1, len(reference) - 1)
    lo = hi - 1
    if len(reference) == 1:
        lo = hi = np.zeros(len(stamps), dtype=np.int64)
    near = np.where(np.abs(reference[lo] - stamps) <= np.abs(reference[hi] - stamps), lo, hi)
    return np.where(np.abs(reference[near] - stamps) <= max_difference, near, -1)


def read_intrinsics(path: str | os.PathLike) -> tuple[np.ndarray, float | None]:
    """Pinhole matrix K (3, 3) and the depth scale (None if absent) of a JSON/YAML file.

    The file holds ``fx, fy, cx, cy`` (pixels) or ``K`` (a 3×3 list), and optionally
    ``depth_scale`` (raw units per metre), e.g. ``{"fx": 525.0, "fy": 525.0, "cx": 319.5,
    "cy": 239.5}``.

    Raises
    ------
    FileFormatError
        Missing or unparsable file, missing keys, or not a pinhole matrix.
    """
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"{path}: no such file (camera intrinsics)")
    try:
        text = path.read_text(encoding="utf-8")
        if path.suffix.lower() == ".json":
            doc = json.loads(text)
        elif path.suffix.lower() in (".yaml", ".yml"):
            import yaml

            doc = yaml.safe_load(text)
        else:
            raise FileFormatError(f"{path}: intrinsics must be a .json, .yaml or .yml file")
    except (OSError, UnicodeDecodeError, ValueError) as exc:  # JSONDecodeError is a ValueError
        raise FileFormatError(f"{path}: cannot read the camera intrinsics: {exc}") from None
    except Exception as exc:  # yaml.YAMLError
        if type(exc).__module__.startswith("yaml"):
            raise FileFormatError(f"{path}: cannot parse the camera intrinsics: {exc}") from None
        raise
    if not isinstance(doc, dict):
        raise FileFormatError(f"{path}: expected a mapping with fx, fy, cx, cy (or K)")
    try:
        if "K" in doc:
            K = np.array(doc["K"], dtype=np.float64)
        else:
            fx, fy, cx, cy = (float(doc[k]) for k in ("fx", "fy", "cx", "cy"))
            K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        scale = doc.get("depth_scale")
        scale = None if scale is None else float(scale)
    except KeyError as exc:
        raise FileFormatError(f"{path}: missing {exc} (need fx, fy, cx, cy or K)") from None
    except (TypeError, ValueError) as exc:
        raise FileFormatError(f"{path}: intrinsics must be numbers: {exc}") from None
    try:
        K = check_intrinsics(K)
    except ValueError as exc:
        raise FileFormatError(f"{path}: {exc}") from None
    if scale is not None and not (np.isfinite(scale) and scale > 0):
        raise FileFormatError(f"{path}: depth_scale must be a positive number, got {scale}")
    return K, scale


def tum_frames(
    folder: str | os.PathLike,
    intrinsics: str | os.PathLike | None = None,
    *,
    max_difference: float = 0.02,
) -> list[DepthFrameRef]:
    """The depth frames of a TUM RGB-D folder that have a pose, in ``depth.txt`` order.

    Parameters
    ----------
    folder : path-like
        Holds ``depth.txt``, ``groundtruth.txt`` and the PNGs they name.
    intrinsics : path-like, optional
        JSON/YAML intrinsics (:func:`read_intrinsics`); default: the folder's
        ``intrinsics.json``, ``.yaml`` or ``.yml``.
    max_difference : float
        Largest time between a depth image and its pose, seconds.

    Raises
    ------
    FileFormatError
        Missing or malformed files, no intrinsics, or no depth image with a pose.
    """
    root = Path(folder)
    if intrinsics is None:
        found = [root / n for n in _INTRINSICS_NAMES if (root / n).is_file()]
        if not found:
            raise FileFormatError(
                f"{root}: no intrinsics.json / intrinsics.yaml; pass the intrinsics file "
                "(fx, fy, cx, cy) with --intrinsics"
            )
        intrinsics = found[0]
    K, scale = read_intrinsics(intrinsics)
    stamps, names = read_file_list(root / "depth.txt")
    pose_stamps, poses = read_trajectory(root / "groundtruth.txt")
    match = associate(stamps, pose_stamps, max_difference)
    frames = [
        DepthFrameRef(Path(name).stem, root / name, K, poses[j], scale or TUM_DEPTH_SCALE)
        for name, j in zip(names, match, strict=True)
        if j >= 0
    ]
    if not frames:
        raise FileFormatError(
            f"{root}: no depth image has a ground-truth pose within {max_difference} s"
        )
    return frames
