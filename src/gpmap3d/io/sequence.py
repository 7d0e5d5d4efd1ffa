"""Scan sequences: a small JSON or YAML file listing scan files and sensor origins.

Format (paths relative to the sequence file)::

    scans:
      - points: scan000.ply
        origin: [0.0, 0.0, 1.3]
      - points: scan001.pcd          # origin from the file (PCD VIEWPOINT, ox/oy/oz columns)
      - points: scan002.npy
        origin: [0, 0, 0]
        pose: [[1,0,0,0],[0,1,0,0],[0,0,1,0.5],[0,0,0,1]]   # sensor -> world, applied to both

A top-level list is accepted in place of the ``scans`` mapping.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..exceptions import FileFormatError
from .points import read_points

__all__ = ["load_scan", "read_sequence"]


def load_scan(
    path: str | os.PathLike, origin=None, pose=None, *, where: str = ""
) -> tuple[np.ndarray, np.ndarray]:
    """Read one scan file and resolve its origin (given, or from the file), then apply ``pose``.

    Raises
    ------
    FileFormatError
        If neither ``origin`` nor the file gives a sensor origin, or the pose is malformed.
    """
    cloud = read_points(path)
    where = where or str(path)
    if origin is not None:
        o = _floats(origin)
        if o is None or o.shape != (3,) or not np.isfinite(o).all():
            raise FileFormatError(f"{where}: `origin` must be three finite numbers, got {origin!r}")
    elif cloud.origins is not None:
        o = cloud.origins
    else:
        raise FileFormatError(
            f"{where}: no sensor origin; give one (--origin X Y Z, or 'origin:' in the sequence "
            "file) or use a format that carries it (PCD VIEWPOINT, ox/oy/oz columns)"
        )
    pts = cloud.points
    if pose is not None:
        T = _floats(pose)
        if T is None or T.shape != (4, 4) or not np.isfinite(T).all():
            raise FileFormatError(f"{where}: `pose` must be a finite 4x4 matrix")
        pts = pts @ T[:3, :3].T + T[:3, 3]
        o = o @ T[:3, :3].T + T[:3, 3]
    return pts, o


def _floats(value) -> np.ndarray | None:
    """``value`` as a float64 array, or None if it is not a (nested) list of numbers."""
    if isinstance(value, str | bytes | dict):
        return None
    try:
        arr = np.asarray(value)
        if arr.dtype.kind not in "iuf":  # bools, strings, ragged lists (object)
            return None
        return arr.astype(np.float64)
    except (TypeError, ValueError, OverflowError):
        return None


def read_sequence(path: str | os.PathLike) -> list[tuple[np.ndarray, np.ndarray]]:
    """Read a sequence file (``.json``, ``.yaml`` or ``.yml``) into ``(points, origin)`` pairs."""
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"{path}: no such file")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise FileFormatError(f"{path}: not UTF-8 text: {exc}") from None
    try:
        if path.suffix.lower() == ".json":
            doc = json.loads(text)
        elif path.suffix.lower() in (".yaml", ".yml"):
            import yaml

            doc = yaml.safe_load(text)  # safe_load builds plain data only, never objects
        else:
            raise FileFormatError(f"{path}: a sequence file must end in .json, .yaml or .yml")
    except json.JSONDecodeError as exc:
        raise FileFormatError(f"{path}, line {exc.lineno}: invalid JSON: {exc.msg}") from None
    except Exception as exc:
        if isinstance(exc, FileFormatError):
            raise
        mark = getattr(exc, "problem_mark", None)
        line = f", line {mark.line + 1}" if mark is not None else ""
        raise FileFormatError(f"{path}{line}: invalid YAML: {exc}") from None
    entries = doc.get("scans") if isinstance(doc, dict) else doc
    if not isinstance(entries, list) or not entries:
        raise FileFormatError(f"{path}: expected a non-empty list of scans (under 'scans:')")
    out = []
    for i, e in enumerate(entries):
        where = f"{path}, scan {i}"
        if isinstance(e, str):
            e = {"points": e}
        if not isinstance(e, dict) or "points" not in e:
            raise FileFormatError(f"{where}: each scan needs a 'points' file")
        unknown = set(e) - {"points", "origin", "pose"}
        if unknown:
            raise FileFormatError(f"{where}: unknown keys {sorted(map(str, unknown))}")
        if not isinstance(e["points"], str) or not e["points"]:
            raise FileFormatError(f"{where}: 'points' must be a file name, got {e['points']!r}")
        file = Path(e["points"])
        if not file.is_absolute():
            file = path.parent / file
        out.append(load_scan(file, e.get("origin"), e.get("pose"), where=f"{where} ({file})"))
    return out
