"""``gpmap3d nbv``: rank candidate depth-camera poses by expected information gain.

The candidates file holds one camera-to-world pose per line (OpenCV camera frame: x
right, y down, +z forward), in either form, told apart by the number of values:

- 16 numbers: the 4×4 matrix, row-major;
- 7 numbers ``x y z qx qy qz qw`` or 8 numbers ``t x y z qx qy qz qw`` (TUM style;
  the timestamp ``t`` is ignored): the camera centre and a unit quaternion.

Blank lines and text after ``#`` are ignored.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ..exceptions import FileFormatError, InputError
from ..gpmap import GPMap
from ..nbv import ranking, view_gain
from ..sensors.tum import quaternion_matrix

__all__ = ["add_parser", "read_poses", "run"]

#: Default pinhole camera: TUM RGB-D's nominal 640 × 480 intrinsics.
DEFAULT_K = (525.0, 525.0, 319.5, 239.5)
DEFAULT_SIZE = (640, 480)


def read_poses(path) -> np.ndarray:
    """Candidate poses (P, 4, 4) from a text file (see the module notes).

    Raises
    ------
    FileFormatError
        Missing file, a line of another length or with a non-number, a zero quaternion,
        or no pose at all.
    """
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"{path}: no such candidates file")
    poses = []
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        tokens = line.split("#", 1)[0].split()
        if not tokens:
            continue
        try:
            v = np.array([float(t) for t in tokens])
        except ValueError:
            raise FileFormatError(f"{path}, line {n}: not all numbers: {line.strip()!r}") from None
        if not np.isfinite(v).all():
            raise FileFormatError(f"{path}, line {n}: NaN or inf")
        if len(v) == 16:
            poses.append(v.reshape(4, 4))
            continue
        if len(v) not in (7, 8):
            raise FileFormatError(
                f"{path}, line {n}: {len(v)} values; a pose is 16 (4×4 row-major), "
                "7 (x y z qx qy qz qw) or 8 (t x y z qx qy qz qw)"
            )
        v = v[-7:]
        if not np.linalg.norm(v[3:]) > 0:
            raise FileFormatError(f"{path}, line {n}: the quaternion is zero")
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = quaternion_matrix(v[3:]), v[:3]
        poses.append(T)
    if not poses:
        raise FileFormatError(f"{path}: no pose")
    return np.stack(poses)


def add_parser(sub) -> None:
    p = sub.add_parser(
        "nbv",
        help="rank candidate camera poses by the information a depth image would add",
        description="Read a saved map and a file of candidate camera-to-world poses and "
        "print them ranked by expected information gain (GPMap.view_gain). Poses: one per "
        "line, 16 numbers (4x4 row-major) or x y z qx qy qz qw (TUM, optional leading "
        "timestamp); # starts a comment.",
    )
    p.add_argument("map", help="a .gpmap file")
    p.add_argument("--candidates", required=True, help="text file of candidate poses")
    p.add_argument(
        "--K",
        nargs=4,
        type=float,
        metavar=("FX", "FY", "CX", "CY"),
        default=DEFAULT_K,
        help="pinhole intrinsics, pixels (default: 525 525 319.5 239.5)",
    )
    p.add_argument(
        "--size",
        nargs=2,
        type=int,
        metavar=("W", "H"),
        default=DEFAULT_SIZE,
        help="image width and height, pixels (default 640 480)",
    )
    p.add_argument("--max-range", type=float, default=4.0, help="sensor range, m (default 4)")
    p.add_argument("--stride", type=int, default=8, help="one ray per S pixels (default 8)")
    p.add_argument("--top", type=int, default=None, help="print only the best N")
    p.add_argument(
        "--explore",
        action="store_true",
        help="count every cell a ray crosses up to its hit or max range (visibility off: "
        "views into unknown space gain most); default: the information at the surfaces "
        "the rays would meet (refining an object)",
    )


def run(args: argparse.Namespace) -> int:
    if not Path(args.map).is_file():
        raise FileFormatError(f"{args.map}: no such map file")
    poses = read_poses(args.candidates)
    if args.top is not None and args.top < 1:
        raise InputError(f"--top must be at least 1, got {args.top}")
    fx, fy, cx, cy = args.K
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    m = GPMap.load(args.map)
    size, visibility = tuple(args.size), not args.explore
    gains = view_gain(
        m, poses, K, size, max_range=args.max_range, stride=args.stride, visibility=visibility
    )
    order = ranking(gains)[: args.top]
    print("rank\tindex\tgain\tx\ty\tz")
    for rank, i in enumerate(order, start=1):
        x, y, z = poses[i, :3, 3]
        print(f"{rank}\t{i}\t{gains[i]:.6g}\t{x:.4f}\t{y:.4f}\t{z:.4f}")
    return 0
