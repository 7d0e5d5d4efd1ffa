"""Exports for other tools: OctoMap trees, OBJ meshes, occupied cells as point clouds.

Every write is atomic (temporary file, then rename).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..exceptions import InputError, MissingDependencyError
from ..types import Mesh
from ._atomic import atomic_write
from .mesh import variance_colours, write_mesh_ply

__all__ = ["write_cells", "write_mesh", "write_octomap"]

#: Probabilities are clipped to [P_MIN, 1 - P_MIN] before the log-odds (OctoMap stores
#: float32 log-odds, and p = 0 or 1 would be infinite).
P_MIN = 1e-6


def write_octomap(
    path: str | os.PathLike, xyz: np.ndarray, p: np.ndarray, resolution: float
) -> Path:
    """Write cells and their occupancy probabilities as an OctoMap tree.

    Parameters
    ----------
    path : path-like
        ``.ot`` (full tree: each leaf keeps its log-odds, so the probabilities survive) or
        ``.bt`` (OctoMap's compact binary: only occupied / free per leaf).
    xyz : (C, 3) float64
        Cell centres, metres, on the grid ``(k + 0.5) * resolution`` (OctoMap's own).
    p : (C,) float64
        Occupancy probabilities.
    resolution : float
        Leaf size, metres.

    Notes
    -----
    The tree's clamping thresholds are widened to [P_MIN, 1 - P_MIN], so OctoMap does not
    clamp the probabilities to its default [0.12, 0.97]. Cells left out stay unknown.
    """
    try:
        import pyoctomap
    except ImportError as exc:  # pragma: no cover - the octomap extra is installed in CI
        raise MissingDependencyError(
            "OctoMap export needs pyoctomap: pip install 'gpmap3d[octomap]'"
        ) from exc
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".ot", ".bt"):
        raise InputError(f"OctoMap file {path} must end in .ot (probabilities) or .bt (binary)")
    xyz = np.ascontiguousarray(xyz, dtype=np.float64)
    p = np.clip(np.asarray(p, dtype=np.float64), P_MIN, 1.0 - P_MIN)
    tree = pyoctomap.OcTree(float(resolution))
    tree.setClampingThresMin(P_MIN)
    tree.setClampingThresMax(1.0 - P_MIN)
    logodds = np.log(p / (1.0 - p))
    update = tree.updateNode
    for point, lo in zip(xyz, logodds.tolist(), strict=True):
        update(point, lo, True)  # lazy: inner nodes once, below
    tree.updateInnerOccupancy()
    with atomic_write(path) as tmp:
        ok = tree.write(str(tmp)) if suffix == ".ot" else tree.writeBinary(str(tmp))
        if ok is False:
            raise InputError(f"OctoMap could not write {path}")
    return path


def write_mesh(path: str | os.PathLike, mesh: Mesh) -> Path:
    """Write a mesh by suffix: ``.ply`` (vertex property ``variance`` and colour) or ``.obj``.

    OBJ has no per-vertex properties, so there the variance is only a vertex colour
    (``v x y z r g b``, blue low, red high); keep the PLY for the numbers.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".ply":
        write_mesh_ply(path, mesh)
    elif suffix == ".obj":
        import trimesh

        tm = trimesh.Trimesh(
            mesh.vertices,
            mesh.faces,
            vertex_colors=variance_colours(mesh.vertex_variance),
            process=False,
        )
        with atomic_write(path) as tmp:
            tmp.write_text(tm.export(file_type="obj", include_color=True), encoding="utf-8")
    else:
        raise InputError(f"mesh file {path} must end in .ply or .obj")
    return path


def write_cells(path: str | os.PathLike, xyz: np.ndarray, p: np.ndarray, var: np.ndarray) -> Path:
    """Write cells as a point cloud with ``occupancy`` and ``variance`` per point.

    ``.ply`` (binary, via plyfile, with a colour by variance) or ``.pcd`` (ASCII, fields
    ``x y z occupancy variance``).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    if suffix == ".ply":
        import plyfile

        props = [("x", "f8"), ("y", "f8"), ("z", "f8"), ("occupancy", "f8"), ("variance", "f8")]
        props += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
        v = np.empty(len(xyz), dtype=props)
        v["x"], v["y"], v["z"] = xyz.T
        v["occupancy"], v["variance"] = p, var
        rgb = variance_colours(var)
        v["red"], v["green"], v["blue"] = rgb.T
        ply = plyfile.PlyData(
            [plyfile.PlyElement.describe(v, "vertex")],
            comments=["gpmap3d cells: occupancy probability, posterior variance (m^2)"],
        )
        with atomic_write(path) as tmp:
            ply.write(str(tmp))
    elif suffix == ".pcd":
        head = (
            "# .PCD v0.7 - gpmap3d cells: occupancy probability, posterior variance (m^2)\n"
            "VERSION 0.7\nFIELDS x y z occupancy variance\nSIZE 8 8 8 8 8\nTYPE F F F F F\n"
            f"COUNT 1 1 1 1 1\nWIDTH {len(xyz)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\n"
            f"POINTS {len(xyz)}\nDATA ascii\n"
        )
        table = np.column_stack([xyz, p, var])
        with atomic_write(path) as tmp:
            with open(tmp, "w", encoding="ascii") as fh:
                fh.write(head)
                np.savetxt(fh, table, fmt="%.9g")
    else:
        raise InputError(f"cell file {path} must end in .ply or .pcd")
    return path
