"""TSDF fusion of depth images (Open3D), the depth-camera peer of the GP map.

Open3D's ``VoxelBlockGrid`` (tensor API; Curless & Levoy 1996, as in KinectFusion): each
depth image is integrated with its pose into a sparse grid of voxel blocks holding a
truncated signed distance and a weight (1 per observation), and
``extract_triangle_mesh`` runs marching cubes on the voxels whose weight exceeds
``weight_threshold``. The voxel is the peer's resolution; the truncation distance
defaults to 4 voxels. (Open3D 0.20's legacy ``ScalableTSDFVolume`` returned empty meshes
on the 3DMatch frames here, so the tensor grid is used.)

Open3D is an optional benchmark dependency: ``pip install 'gpmap3d[bench]'``.
"""

from __future__ import annotations

import time

import numpy as np

from .._validation import check_int, check_positive
from ..exceptions import InputError, MissingDependencyError, NotFittedError
from ..types import Mesh

__all__ = ["TSDFBaseline"]


def _open3d():
    try:
        import open3d
    except ImportError as exc:  # optional dependency: fail on use, naming the extra
        raise MissingDependencyError(
            "the TSDF baseline needs Open3D: pip install 'gpmap3d[bench]'"
        ) from exc
    return open3d


class TSDFBaseline:
    """Open3D's TSDF voxel-block grid at ``voxel`` metres.

    Parameters
    ----------
    voxel : float
        Voxel edge, metres.
    sdf_trunc : float, optional
        Truncation distance of the signed distance, metres (default ``4 * voxel``).
    max_depth : float, optional
        Pixels deeper than this are ignored, metres (default: none are).
    weight_threshold : float
        The mesh keeps the voxels whose weight (one per image that observed them) exceeds
        this (default 0.5: every observed voxel, as the GP map meshes every observed
        cell; Open3D's own default, 3, needs four images).
    block_count : int
        Voxel blocks (16³ voxels each) Open3D reserves; the grid grows past it if needed.

    Examples
    --------
    >>> import numpy as np
    >>> from gpmap3d.baselines.tsdf import TSDFBaseline
    >>> K = np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])
    >>> peer = TSDFBaseline(0.02)  # doctest: +SKIP
    >>> seconds = peer.integrate(np.full((48, 64), 1.0), K, np.eye(4))  # doctest: +SKIP
    >>> mesh = peer.mesh()  # a patch of the plane z = 1  # doctest: +SKIP
    """

    def __init__(
        self,
        voxel: float,
        *,
        sdf_trunc: float | None = None,
        max_depth: float | None = None,
        weight_threshold: float = 0.5,
        block_count: int = 20000,
    ) -> None:
        o3d = _open3d()
        self.voxel = check_positive(voxel, "voxel")
        self.sdf_trunc = (
            4.0 * self.voxel if sdf_trunc is None else check_positive(sdf_trunc, "sdf_trunc")
        )
        self.max_depth = None if max_depth is None else check_positive(max_depth, "max_depth")
        self.weight_threshold = check_positive(weight_threshold, "weight_threshold")
        self._device = o3d.core.Device("CPU:0")
        f32 = o3d.core.float32
        self._grid = o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight"),
            attr_dtypes=(f32, f32),
            attr_channels=(1, 1),
            voxel_size=self.voxel,
            block_resolution=16,
            block_count=check_int(block_count, "block_count"),
            device=self._device,
        )
        self.n_updates = 0

    def integrate(self, depth, K, T_wc) -> float:
        """Fuse one depth image; returns the wall time of Open3D's integration, seconds.

        Parameters
        ----------
        depth : (H, W) array_like
            Depth along the optical axis, metres; 0 or non-finite = no return.
        K : (3, 3) array_like
            Pinhole intrinsics.
        T_wc : (4, 4) array_like
            Camera-to-world transform.
        """
        o3d = _open3d()
        depth = np.asarray(depth, dtype=np.float64)
        K = np.asarray(K, dtype=np.float64)
        T_wc = np.asarray(T_wc, dtype=np.float64)
        if depth.ndim != 2 or K.shape != (3, 3) or T_wc.shape != (4, 4):
            raise InputError(
                "`depth` must be (H, W), `K` 3×3 and `T_wc` 4×4, got "
                f"{depth.shape}, {K.shape} and {T_wc.shape}"
            )
        ok = np.isfinite(depth) & (depth > 0)
        if not ok.any():
            raise InputError("`depth` has no valid pixel")
        depth = np.where(ok, depth, 0.0).astype(np.float32)
        far = float(depth.max()) + 1.0 if self.max_depth is None else self.max_depth
        image = o3d.t.geometry.Image(o3d.core.Tensor(np.ascontiguousarray(depth[..., None])))
        intrinsic = o3d.core.Tensor(K, o3d.core.float64)
        extrinsic = o3d.core.Tensor(np.linalg.inv(T_wc), o3d.core.float64)  # world -> camera
        t0 = time.perf_counter()
        blocks = self._grid.compute_unique_block_coordinates(
            image, intrinsic, extrinsic, 1.0, far, self.sdf_trunc / self.voxel
        )
        self._grid.integrate(
            blocks, image, intrinsic, extrinsic, 1.0, far, self.sdf_trunc / self.voxel
        )
        seconds = time.perf_counter() - t0
        self.n_updates += 1
        return seconds

    def mesh(self) -> Mesh:
        """Marching cubes of the fused TSDF (Open3D's), as a :class:`~gpmap3d.types.Mesh`
        (``vertex_variance`` is NaN: the TSDF has none)."""
        if not self.n_updates:
            raise NotFittedError("the TSDF holds no image yet: call integrate() first")
        try:
            m = self._grid.extract_triangle_mesh(weight_threshold=self.weight_threshold)
        except RuntimeError:  # Open3D raises on an empty mesh
            return Mesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0))
        V = m.vertex.positions.numpy().astype(np.float64)
        F = m.triangle.indices.numpy().astype(np.int64)
        return Mesh(V, F, np.full(len(V), np.nan))
