"""Depth images into a map: pinhole back-projection, checks, and folders of frames.

Conventions (OpenCV pinhole, as :mod:`gpmap3d.datasets.threedmatch`): pixel ``(u, v)``
is column ``u``, row ``v``, at integer coordinates; the camera looks along +z, x right,
y down. A pixel of depth ``z`` metres (along the optical axis) is the camera point
``z · K⁻¹ (u, v, 1)ᵀ`` and the world point ``R x_c + t`` with ``T_wc = [R t]``
(camera-to-world). Its ray starts at the camera centre ``t``. Raw depth values are
divided by ``depth_scale`` (1000 for millimetres, 5000 for TUM RGB-D); 0, negative or
non-finite values are no return.
Folders of frames: :mod:`gpmap3d.sensors.folders`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from .._validation import _as_real_array, check_int, check_positive
from ..datasets import threedmatch as _tdm
from ..exceptions import InputError

__all__ = [
    "DepthFrameRef",
    "check_intrinsics",
    "check_pose",
    "depth_points",
    "integrate_depth",
]

#: Largest |RᵀR − I| entry accepted for a rotation (poses read from text files carry
#: a few digits only).
ROTATION_TOLERANCE = 1e-3


def check_intrinsics(K) -> np.ndarray:
    """``K`` as a (3, 3) float64 pinhole matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``.

    Raises
    ------
    InputError
        Not 3×3, not finite, or not a pinhole matrix with fx, fy > 0.
    """
    K = _real(K, "K")
    if K.shape != (3, 3):
        raise InputError(f"`K` must be a 3×3 pinhole matrix, got shape {K.shape}")
    if not np.isfinite(K).all():
        raise InputError(f"`K` holds NaN or inf: {K.tolist()}")
    if not (K[0, 0] > 0 and K[1, 1] > 0 and K[1, 0] == 0 and np.allclose(K[2], [0, 0, 1])):
        raise InputError(
            "`K` must be a pinhole matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with "
            f"fx, fy > 0, got {K.tolist()}"
        )
    return K


def check_pose(T_wc) -> np.ndarray:
    """``T_wc`` as a (4, 4) float64 rigid camera-to-world transform.

    Raises
    ------
    InputError
        Not 4×4, not finite, last row not ``0 0 0 1``, or a rotation block that is not
        orthonormal with determinant +1 (to :data:`ROTATION_TOLERANCE`).
    """
    T = _real(T_wc, "T_wc")
    if T.shape != (4, 4):
        raise InputError(f"`T_wc` must be a 4×4 camera-to-world matrix, got shape {T.shape}")
    if not np.isfinite(T).all():
        raise InputError(f"`T_wc` holds NaN or inf: {T.tolist()}")
    if not np.allclose(T[3], [0, 0, 0, 1]):
        raise InputError(f"`T_wc` must have last row [0, 0, 0, 1], got {T[3].tolist()}")
    R = T[:3, :3]
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > ROTATION_TOLERANCE or np.linalg.det(R) < 0:
        raise InputError(
            "the rotation block of `T_wc` is not a rotation (orthonormal, determinant +1): "
            f"max |RᵀR − I| = {err:.3g}, det = {np.linalg.det(R):.4g}"
        )
    return T


def _real(value, name: str) -> np.ndarray:
    """``value`` as a float64 array, or InputError naming ``name``."""
    return _as_real_array(value, name).astype(np.float64)


def depth_points(
    depth,
    K,
    T_wc,
    *,
    depth_scale: float = 1000.0,
    max_range: float | None = None,
    stride: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """World hit points and the camera centre of one depth image.

    Parameters
    ----------
    depth : (H, W) array
        Raw depth along the optical axis (``depth / depth_scale`` metres); 0, negative
        or non-finite = no return.
    K : (3, 3) array
        Pinhole intrinsics, pixels.
    T_wc : (4, 4) array
        Camera-to-world transform, metres.
    depth_scale : float
        Raw units per metre (1000: millimetres; 1 for depth already in metres).
    max_range : float, optional
        Drop returns farther than this from the camera centre, metres.
    stride : int
        Use every ``stride``-th row and column, from pixel (0, 0).

    Returns
    -------
    points : (N, 3) float64
        Hits, world frame, metres, in row-major pixel order.
    origin : (3,) float64
        The camera centre (the translation of ``T_wc``), the origin of every ray.

    Raises
    ------
    InputError
        ``depth`` not a 2-D real array; bad ``K``, ``T_wc`` (:func:`check_intrinsics`,
        :func:`check_pose`), ``depth_scale``, ``max_range`` or ``stride``.
    """
    depth = _real(depth, "depth")
    if depth.ndim != 2 or 0 in depth.shape:
        raise InputError(f"`depth` must be a non-empty (H, W) image, got shape {depth.shape}")
    K, T = check_intrinsics(K), check_pose(T_wc)
    depth_scale = check_positive(depth_scale, "depth_scale")
    stride = check_int(stride, "stride")
    with np.errstate(invalid="ignore"):
        metres = depth / depth_scale
    points, _ = _tdm.backproject(metres, K, T, stride=stride)
    origin = T[:3, 3].copy()
    if max_range is not None:
        far = np.linalg.norm(points - origin, axis=1) > check_positive(max_range, "max_range")
        points = points[~far]
    return points, origin


def integrate_depth(
    m,
    depth,
    K,
    T_wc,
    *,
    depth_scale: float = 1000.0,
    max_range: float | None = None,
    stride: int = 1,
):
    """Fuse one depth image into map ``m`` (:meth:`GPMap.update <gpmap3d.GPMap.update>`
    with the image's hits and camera centre); returns ``m``. Arguments as
    :func:`depth_points`.

    Raises
    ------
    InputError
        Bad arguments (:func:`depth_points`), or an image without a valid return.

    Examples
    --------
    >>> import numpy as np
    >>> from gpmap3d import GPMap
    >>> from gpmap3d.sensors import integrate_depth
    >>> K = np.array([[50.0, 0, 16], [0, 50.0, 12], [0, 0, 1]])
    >>> depth = np.full((24, 32), 500)            # a wall 0.5 m ahead, in mm
    >>> m = GPMap(resolution=0.01, block_size=0.1)
    >>> m = integrate_depth(m, depth, K, np.eye(4))   # m.integrate_depth(depth, K, T_wc)
    >>> m.last_update_.n_points
    768
    """
    points, origin = depth_points(
        depth, K, T_wc, depth_scale=depth_scale, max_range=max_range, stride=stride
    )
    if not len(points):
        raise InputError("the depth image has no valid return (all 0, non-finite or too far)")
    return m.update(points, origin)


@dataclasses.dataclass(frozen=True)
class DepthFrameRef:
    """One frame of a folder, not read yet: its depth file, intrinsics and pose."""

    name: str
    depth_path: Path
    K: np.ndarray
    T_wc: np.ndarray
    depth_scale: float
