"""Object inputs for GPIS: point-cloud files, or meshes sampled by area (seeded).

Mesh files (OBJ, OFF, STL, or PLY with faces) are sampled uniformly by area; the mesh
is then the reference for distances, and its face normals are available. Point
files (PLY without faces, PCD, XYZ, NPY) are read as they are; PLY properties
``nx ny nz`` give normals.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from .._validation import check_int
from ..exceptions import FileFormatError, InputError

__all__ = ["ObjectData", "add_noise", "load_object", "remove_side"]

MESH_SUFFIXES = (".obj", ".off", ".stl")


@dataclasses.dataclass
class ObjectData:
    """An object cloud, with normals and a reference mesh when known.

    Attributes
    ----------
    name : str
    points : (N, 3) float64
    normals : (N, 3) float64 or None
    reference : (V (K, 3), F (L, 3)) or None
        Ground-truth mesh.
    viewpoints : (3,) or (N, 3) float64 or None
        The sensor origin(s) a point cloud file gives (PCD ``VIEWPOINT``, ...).
    """

    name: str
    points: np.ndarray
    normals: np.ndarray | None
    reference: tuple[np.ndarray, np.ndarray] | None
    viewpoints: np.ndarray | None = None

    @property
    def diagonal(self) -> float:
        """Bounding-box diagonal of the reference (or of the points), input units."""
        v = self.reference[0] if self.reference is not None else self.points
        return float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))


def _ply_has_faces(path: Path) -> bool:
    with open(path, "rb") as fh:
        head = fh.read(4096).split(b"end_header")[0]
    return b"element face" in head


def load_object(
    path: str | os.PathLike,
    *,
    n_points: int = 2000,
    seed: int = 0,
    reference: str | os.PathLike | None = None,
) -> ObjectData:
    """Read an object: sample ``n_points`` from a mesh, or read a point cloud.

    Parameters
    ----------
    path : path
        Mesh (OBJ/OFF/STL/PLY with faces) or point cloud (PLY/PCD/XYZ/NPY).
    n_points : int
        Samples drawn from a mesh (area-weighted, seeded).
    reference : path, optional
        Ground-truth mesh for distances (default: the mesh itself, for mesh inputs).
    """
    import trimesh

    from ..io.mesh import read_mesh
    from ..io.points import read_points

    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"{path}: no such file")
    n_points = check_int(n_points, "n_points", minimum=4)
    suffix = path.suffix.lower()
    is_mesh = suffix in MESH_SUFFIXES or (suffix == ".ply" and _ply_has_faces(path))
    ref = read_mesh(reference) if reference is not None else None
    if is_mesh:
        V, F = read_mesh(path)
        mesh = trimesh.Trimesh(V, F)  # merges duplicated (UV-seam) vertices
        pts, face = trimesh.sample.sample_surface(mesh, n_points, seed=seed)
        normals = np.asarray(mesh.face_normals[face], dtype=np.float64)
        return ObjectData(
            path.stem,
            np.asarray(pts, dtype=np.float64),
            normals,
            ref if ref is not None else (np.asarray(mesh.vertices), np.asarray(mesh.faces)),
        )
    cloud = read_points(path)
    normals = None
    if suffix == ".ply":
        import plyfile

        v = plyfile.PlyData.read(str(path))["vertex"].data
        if all(c in (v.dtype.names or ()) for c in ("nx", "ny", "nz")):
            normals = np.stack([v["nx"], v["ny"], v["nz"]], axis=1).astype(np.float64)
    return ObjectData(path.stem, cloud.points, normals, ref, cloud.origins)


def add_noise(points: np.ndarray, std: float, seed: int = 0) -> np.ndarray:
    """Points plus isotropic Gaussian noise of ``std`` (input units), seeded."""
    if std < 0:
        raise InputError(f"noise std must be non-negative, got {std}")
    return points + std * np.random.default_rng(seed).normal(size=points.shape)


def remove_side(points: np.ndarray, fraction: float = 0.3, axis: int | None = None) -> np.ndarray:
    """Mask (N,) of the points kept when the ``fraction`` with the largest coordinate
    along ``axis`` (default: the longest extent) is removed — one side of the object."""
    if not 0 < fraction < 1:
        raise InputError(f"`fraction` must be in (0, 1), got {fraction}")
    if axis is None:
        axis = int(np.argmax(points.max(axis=0) - points.min(axis=0)))
    cut = np.quantile(points[:, axis], 1 - fraction)
    return points[:, axis] < cut
