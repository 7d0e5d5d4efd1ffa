"""Depth frames in the 3DMatch / 7-Scenes layout, back-projected to world points.

Layout (see ``../shared/data/3dmatch_seq01/SOURCE.md``)::

    camera-intrinsics.txt              3×3 pinhole matrix K, whitespace separated
    seq-01/frame-000000.depth.png      16-bit greyscale, depth along the optical axis
    seq-01/frame-000000.pose.txt       4×4 camera-to-world matrix T_wc (metres), row-major

Depth is in millimetres (``depth_scale = 1000`` raw units per metre); 0 means no return.
The camera frame is OpenCV's: x right, y down, z forward. A pixel ``(u, v)`` (column,
row) of depth ``d`` metres is the camera point ``d · K⁻¹ (u, v, 1)ᵀ`` and the world
point ``T_wc`` applied to it; its ray starts at the camera centre, the translation of
``T_wc``.
"""

from __future__ import annotations

import dataclasses
import os
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .._validation import check_int, check_positive
from ..exceptions import FileFormatError, InputError

__all__ = [
    "DepthFrame",
    "backproject",
    "frame_ids",
    "load_3dmatch",
    "read_depth_png",
    "read_intrinsics",
    "read_pose",
]

_FRAME = re.compile(r"frame-(\d+)\.depth\.png$")


@dataclasses.dataclass(frozen=True)
class DepthFrame:
    """One back-projected depth frame, ready for mapping.

    Attributes
    ----------
    name : str
        ``frame-NNNNNN``.
    points : (N, 3) float64 ndarray
        Hits in the world frame, metres (valid pixels only).
    origins : (N, 3) float64 ndarray
        The camera centre of the frame, repeated for every hit, metres.
    pixels : (N, 2) int64 ndarray
        ``(row, column)`` of each hit in the depth image.
    """

    name: str
    points: np.ndarray
    origins: np.ndarray
    pixels: np.ndarray

    def __iter__(self):  # unpacks as (points, origins), the form GPMap.update takes
        return iter((self.points, self.origins))

    @property
    def origin(self) -> np.ndarray:
        """(3,) camera centre, metres (``origins`` holds it once per hit)."""
        return self.origins[0] if len(self.origins) else np.full(3, np.nan)


def _read_matrix(path: Path, shape: tuple[int, int], what: str) -> np.ndarray:
    if not path.is_file():
        raise FileFormatError(f"{path}: no such file ({what})")
    try:
        rows = [
            line.split() for line in path.read_text(encoding="utf-8").splitlines() if line.strip()
        ]
        values = np.array([[float(v) for v in row] for row in rows], dtype=np.float64)
    except (OSError, UnicodeDecodeError) as exc:
        raise FileFormatError(f"{path}: cannot read the {what}: {exc}") from None
    except ValueError as exc:  # ragged rows or a token that is not a number
        raise FileFormatError(
            f"{path}: the {what} is not a {shape[0]}×{shape[1]} matrix of numbers ({exc})"
        ) from None
    if values.shape != shape:
        raise FileFormatError(
            f"{path}: the {what} must be a {shape[0]}×{shape[1]} matrix, got shape {values.shape}"
        )
    if not np.isfinite(values).all():
        raise FileFormatError(f"{path}: the {what} holds NaN or inf")
    return values


def read_intrinsics(path: str | os.PathLike) -> np.ndarray:
    """The (3, 3) pinhole matrix K of ``camera-intrinsics.txt``.

    Raises
    ------
    FileFormatError
        Missing file, not a 3×3 matrix of finite numbers, or not a pinhole matrix
        (positive focal lengths, last row ``0 0 1``).
    """
    path = Path(path)
    K = _read_matrix(path, (3, 3), "camera intrinsics")
    if not (K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], [0, 0, 1]) and K[1, 0] == 0):
        raise FileFormatError(
            f"{path}: not a pinhole matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0"
        )
    return K


def read_pose(path: str | os.PathLike) -> np.ndarray:
    """The (4, 4) camera-to-world matrix of a ``frame-NNNNNN.pose.txt`` file, metres.

    Raises
    ------
    FileFormatError
        Missing file, not a 4×4 matrix of finite numbers, last row not ``0 0 0 1``, or a
        rotation block that is not orthonormal (to 1e-3).
    """
    path = Path(path)
    T = _read_matrix(path, (4, 4), "camera pose")
    R = T[:3, :3]
    if not np.allclose(T[3], [0, 0, 0, 1]) or not np.allclose(R.T @ R, np.eye(3), atol=1e-3):
        raise FileFormatError(
            f"{path}: not a rigid camera-to-world transform (last row 0 0 0 1, orthonormal "
            "rotation)"
        )
    return T


def read_depth_png(path: str | os.PathLike, depth_scale: float = 1000.0) -> np.ndarray:
    """A 16-bit depth PNG as an (H, W) float64 array of metres (0 where there is no return).

    Parameters
    ----------
    path : path-like
    depth_scale : float
        Raw units per metre (1000: millimetres, the 3DMatch / 7-Scenes unit).

    Raises
    ------
    FileFormatError
        Missing or unreadable file, or not a single-channel 16-bit image.
    """
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    depth_scale = check_positive(depth_scale, "depth_scale")
    if not path.is_file():
        raise FileFormatError(f"{path}: no such file (depth image)")
    try:
        with Image.open(path) as im:
            mode = im.mode
            raw = np.asarray(im)
    # PIL raises SyntaxError for a broken PNG chunk (issue 17 fuzzing), and
    # DecompressionBombError for a header of billions of pixels.
    except (
        OSError,
        UnidentifiedImageError,
        ValueError,
        SyntaxError,
        Image.DecompressionBombError,
    ) as exc:
        raise FileFormatError(f"{path}: cannot read the depth image: {exc}") from None
    if raw.ndim != 2 or mode not in ("I;16", "I;16B", "I;16L", "I"):
        raise FileFormatError(
            f"{path}: expected a single-channel 16-bit depth image, got mode {mode!r} "
            f"with shape {raw.shape}"
        )
    return raw.astype(np.float64) / depth_scale


def backproject(
    depth: np.ndarray,
    K: np.ndarray,
    T_wc: np.ndarray,
    *,
    stride: int = 1,
    max_depth: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """World points of the valid pixels of a depth image (pinhole model, OpenCV frame).

    Parameters
    ----------
    depth : (H, W) array
        Depth along the optical axis, metres; 0, negative or non-finite = no return.
    K : (3, 3) array
        Pinhole intrinsics.
    T_wc : (4, 4) array
        Camera-to-world transform.
    stride : int
        Keep every ``stride``-th row and column, from pixel (0, 0).
    max_depth : float, optional
        Drop pixels deeper than this, metres.

    Returns
    -------
    points : (N, 3) float64
        World points, metres, in row-major pixel order.
    pixels : (N, 2) int64
        ``(row, column)`` of each point.
    """
    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim != 2:
        raise InputError(f"`depth` must be an (H, W) array, got shape {depth.shape}")
    K = np.asarray(K, dtype=np.float64)
    T_wc = np.asarray(T_wc, dtype=np.float64)
    if K.shape != (3, 3) or T_wc.shape != (4, 4):
        raise InputError(f"`K` must be 3×3 and `T_wc` 4×4, got {K.shape} and {T_wc.shape}")
    if not (np.isfinite(K).all() and np.isfinite(T_wc).all()):
        raise InputError("`K` and `T_wc` must be finite")
    stride = check_int(stride, "stride")
    rows = np.arange(0, depth.shape[0], stride)
    cols = np.arange(0, depth.shape[1], stride)
    d = depth[np.ix_(rows, cols)]
    ok = np.isfinite(d) & (d > 0)
    if max_depth is not None:
        ok &= d <= check_positive(max_depth, "max_depth")
    r, c = np.nonzero(ok)
    v, u, z = rows[r], cols[c], d[r, c]
    # Pixel (u, v, 1) -> camera ray K⁻¹ (u, v, 1)ᵀ, scaled to depth z.
    pix = np.column_stack([u, v, np.ones(len(u))]).astype(np.float64)
    cam = np.linalg.solve(K, pix.T).T * z[:, None]  # (N, 3)
    points = cam @ T_wc[:3, :3].T + T_wc[:3, 3]
    return points, np.column_stack([v, u]).astype(np.int64)


def frame_ids(folder: str | os.PathLike, sequence: str = "seq-01") -> list[int]:
    """The frame numbers of the depth images of ``folder/sequence``, in increasing order.

    Raises
    ------
    FileFormatError
        If the sequence folder is missing or holds no ``frame-NNNNNN.depth.png``.
    """
    d = Path(folder) / sequence
    if not d.is_dir():
        raise FileFormatError(f"{d}: no such folder (expected a 3DMatch / 7-Scenes sequence)")
    ids = sorted(int(m.group(1)) for p in d.iterdir() if (m := _FRAME.match(p.name)))
    if not ids:
        raise FileFormatError(f"{d}: no frame-NNNNNN.depth.png files")
    return ids


def load_3dmatch(
    folder: str | os.PathLike,
    frames: Sequence[int] | None = None,
    *,
    sequence: str = "seq-01",
    stride: int = 1,
    depth_scale: float = 1000.0,
    max_depth: float | None = None,
    intrinsics: str | os.PathLike | None = None,
) -> list[DepthFrame]:
    """Read and back-project depth frames of a 3DMatch / 7-Scenes folder.

    Parameters
    ----------
    folder : path-like
        Holds ``camera-intrinsics.txt`` and the ``sequence`` folder.
    frames : sequence of int, optional
        Frame numbers (default: every frame of the sequence, in order).
    sequence : str
        Sequence folder name.
    stride : int
        Pixel stride of the back-projection (rows and columns).
    depth_scale : float
        Raw depth units per metre (1000 for millimetres).
    max_depth : float, optional
        Drop pixels deeper than this, metres.
    intrinsics : path-like, optional
        Intrinsics file (default ``folder/camera-intrinsics.txt``).

    Returns
    -------
    list of DepthFrame
        In the order of ``frames``; each unpacks as ``(points, origins)``.

    Raises
    ------
    FileFormatError
        Missing or malformed intrinsics, pose or depth file (the message names it).
    InputError
        Invalid ``stride``, ``depth_scale`` or ``max_depth``, or an empty ``frames``.

    Examples
    --------
    >>> from gpmap3d.datasets.threedmatch import load_3dmatch
    >>> frames = load_3dmatch("../shared/data/3dmatch_seq01", [0, 1], stride=6)  # doctest: +SKIP
    >>> points, origins = frames[0]  # doctest: +SKIP
    """
    root = Path(folder)
    stride = check_int(stride, "stride")
    depth_scale = check_positive(depth_scale, "depth_scale")
    if max_depth is not None:
        max_depth = check_positive(max_depth, "max_depth")
    K = read_intrinsics(root / "camera-intrinsics.txt" if intrinsics is None else intrinsics)
    ids = (
        frame_ids(root, sequence)
        if frames is None
        else [check_int(f, "frame", minimum=0) for f in frames]
    )
    if not ids:
        raise InputError("`frames` is empty")
    out = []
    for i in ids:
        stem = root / sequence / f"frame-{i:06d}"
        T = read_pose(stem.with_name(stem.name + ".pose.txt"))
        depth = read_depth_png(stem.with_name(stem.name + ".depth.png"), depth_scale)
        points, pixels = backproject(depth, K, T, stride=stride, max_depth=max_depth)
        origins = np.broadcast_to(T[:3, 3], points.shape).copy()
        out.append(DepthFrame(stem.name, points, origins, pixels))
    return out
