"""Folders of depth frames (3DMatch / 7-Scenes or TUM RGB-D) as lazy sequences of scans.

:class:`DepthSequence` reads a frame only when it is asked for, so that
:func:`gpmap3d.outputs.run_mapping` (``gpmap3d map --depth DIR``) holds one frame at a
time; each frame is one scan ``(points, origin)`` (:func:`~gpmap3d.sensors.depth.depth_points`).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from .._validation import check_choice, check_int, check_positive
from ..datasets import threedmatch as _tdm
from ..exceptions import FileFormatError
from . import tum
from .depth import DepthFrameRef, depth_points

__all__ = ["LAYOUTS", "DepthSequence", "detect_layout", "open_depth_folder"]

#: Folder layouts :func:`open_depth_folder` reads.
LAYOUTS = ("3dmatch", "tum")


class DepthSequence(Sequence):
    """The frames of a folder as scans ``(points, origin)``, each read when it is asked
    for (a frame is one :meth:`GPMap.update <gpmap3d.GPMap.update>`).

    Parameters
    ----------
    frames : sequence of DepthFrameRef
    stride : int
        Pixel stride (rows and columns).
    max_range : float, optional
        Drop returns farther than this from the camera, metres.
    """

    def __init__(self, frames, *, stride: int = 1, max_range: float | None = None) -> None:
        self.frames = list(frames)
        self.stride = check_int(stride, "stride")
        self.max_range = None if max_range is None else check_positive(max_range, "max_range")

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return DepthSequence(self.frames[i], stride=self.stride, max_range=self.max_range)
        f = self.frames[i]
        raw = _tdm.read_depth_png(f.depth_path, depth_scale=1.0)
        points, origin = depth_points(
            raw,
            f.K,
            f.T_wc,
            depth_scale=f.depth_scale,
            max_range=self.max_range,
            stride=self.stride,
        )
        if not len(points):
            raise FileFormatError(f"{f.depth_path}: no valid depth pixel")
        return points, origin


def detect_layout(folder: str | os.PathLike) -> str:
    """``"3dmatch"`` (``camera-intrinsics.txt``) or ``"tum"`` (``depth.txt``).

    Raises
    ------
    FileFormatError
        If the folder holds neither.
    """
    root = Path(folder)
    if (root / "camera-intrinsics.txt").is_file():
        return "3dmatch"
    if (root / "depth.txt").is_file():
        return "tum"
    raise FileFormatError(
        f"{root}: neither a 3DMatch / 7-Scenes folder (camera-intrinsics.txt) nor a TUM "
        "RGB-D folder (depth.txt); pass --layout"
    )


def open_depth_folder(
    folder: str | os.PathLike,
    layout: str | None = None,
    *,
    intrinsics: str | os.PathLike | None = None,
    stride: int = 1,
    max_range: float | None = None,
    sequence: str = "seq-01",
) -> DepthSequence:
    """The depth frames of a folder, as a lazy sequence of scans.

    Parameters
    ----------
    folder : path-like
    layout : {"3dmatch", "tum"}, optional
        Default: :func:`detect_layout`.
    intrinsics : path-like, optional
        3DMatch: a ``camera-intrinsics.txt``-style file (default the folder's). TUM: a
        JSON/YAML file with ``fx fy cx cy`` (default ``intrinsics.{json,yaml,yml}`` in
        the folder; :func:`gpmap3d.sensors.tum.read_intrinsics`).
    stride : int
        Pixel stride.
    max_range : float, optional
        Drop returns farther than this from the camera, metres.
    sequence : str
        3DMatch sequence folder.

    Raises
    ------
    FileFormatError
        Missing or malformed files (named in the message).
    InputError
        A bad ``layout``, ``stride`` or ``max_range``.
    """
    layout = detect_layout(folder) if layout is None else check_choice(layout, "layout", LAYOUTS)
    root = Path(folder)
    if layout == "tum":
        frames = tum.tum_frames(root, intrinsics)
    else:
        K = _tdm.read_intrinsics(
            root / "camera-intrinsics.txt" if intrinsics is None else intrinsics
        )
        frames = []
        for i in _tdm.frame_ids(root, sequence):
            stem = root / sequence / f"frame-{i:06d}"
            T = _tdm.read_pose(stem.with_name(stem.name + ".pose.txt"))
            frames.append(
                DepthFrameRef(stem.name, stem.with_name(stem.name + ".depth.png"), K, T, 1000.0)
            )
    return DepthSequence(frames, stride=stride, max_range=max_range)
