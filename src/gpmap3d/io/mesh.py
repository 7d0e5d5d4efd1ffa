"""Mesh writing: PLY with a per-vertex variance property and a colour by variance."""

from __future__ import annotations

import os

import numpy as np

from ..types import Mesh
from ._atomic import atomic_write

__all__ = ["read_mesh", "variance_colours", "write_mesh_ply"]


def variance_colours(
    variance: np.ndarray, vmax: float | None = None, cmap: str = "jet"
) -> np.ndarray:
    """RGB (V, 3) uint8 colours: blue low variance, red high (``vmax``, default 99th pct)."""
    from matplotlib import colormaps

    v = np.asarray(variance, dtype=np.float64)
    if vmax is None:
        vmax = float(np.percentile(v, 99)) if len(v) else 1.0
    t = np.clip(v / max(vmax, np.finfo(float).tiny), 0.0, 1.0)
    return (colormaps[cmap](t)[:, :3] * 255).round().astype(np.uint8)


def write_mesh_ply(
    path: str | os.PathLike, mesh: Mesh, *, colour: bool = True, binary: bool = True
) -> None:
    """Write a mesh to PLY with vertex properties ``x y z variance`` (and ``red green blue``).

    The write is atomic.
    """
    import plyfile

    v, f, var = mesh
    props = [("x", "f8"), ("y", "f8"), ("z", "f8"), ("variance", "f8")]
    if colour:
        props += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    vert = np.empty(len(v), dtype=props)
    vert["x"], vert["y"], vert["z"] = v[:, 0], v[:, 1], v[:, 2]
    vert["variance"] = var
    if colour:
        rgb = variance_colours(var)
        vert["red"], vert["green"], vert["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    face = np.empty(len(f), dtype=[("vertex_indices", "i4", (3,))])
    face["vertex_indices"] = f
    ply = plyfile.PlyData(
        [plyfile.PlyElement.describe(vert, "vertex"), plyfile.PlyElement.describe(face, "face")],
        text=not binary,
        comments=["gpmap3d mesh; vertex property 'variance' is the posterior variance in m^2"],
    )
    with atomic_write(path) as tmp:
        ply.write(str(tmp))


def read_mesh(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh (PLY, OBJ, OFF, STL via trimesh): ``(vertices (V, 3), faces (F, 3))``.

    Raises
    ------
    FileFormatError
        Missing or unreadable file, or one without triangles.
    """
    from pathlib import Path

    import trimesh

    from ..exceptions import FileFormatError

    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"{path}: no such file")
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for bad files
        raise FileFormatError(f"{path}: cannot read as a mesh: {exc}") from None
    if not len(getattr(mesh, "faces", ())):
        raise FileFormatError(f"{path}: no triangles")
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
