"""Point-cloud readers: PLY, PCD (ASCII and binary), XYZ text and NPY.

Each returns the points and, where the file carries them, sensor origins: per-point
``ox oy oz`` columns (PLY properties, XYZ/NPY columns 4-6) or a PCD ``VIEWPOINT``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .._validation import as_points
from ..exceptions import FileFormatError, InputError
from ._npy import read_npy

__all__ = ["SUFFIXES", "PointCloud", "check_ply_header", "read_pcd", "read_points"]

SUFFIXES = (".ply", ".pcd", ".xyz", ".txt", ".csv", ".npy")


class PointCloud(NamedTuple):
    """Points read from a file.

    Attributes
    ----------
    points : (N, 3) float64 ndarray
    origins : (3,) or (N, 3) float64 ndarray, or None
        Sensor origin(s) given by the file, if any.
    """

    points: np.ndarray
    origins: np.ndarray | None


def read_points(path: str | os.PathLike) -> PointCloud:
    """Read a point cloud, choosing the format by the file suffix.

    Raises
    ------
    FileFormatError
        Missing, unreadable or malformed file, unknown suffix, or non-finite values;
        the message names the file (and the line, for text formats).
    """
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"{path}: no such file")
    suffix = path.suffix.lower()
    readers = {".ply": _read_ply, ".pcd": read_pcd, ".npy": _read_npy}
    reader = readers.get(suffix, _read_text if suffix in (".xyz", ".txt", ".csv") else None)
    if reader is None:
        raise FileFormatError(
            f"{path}: unknown point-cloud format {suffix!r}; use one of {SUFFIXES}"
        )
    try:
        points, origins = reader(path)
    except (FileFormatError, MemoryError):
        raise
    except (OSError, ValueError, KeyError, IndexError, TypeError, UnicodeDecodeError) as exc:
        raise FileFormatError(f"{path}: cannot read as {suffix[1:].upper()}: {exc}") from None
    try:
        points = as_points(points, f"points in {path}")
        if origins is not None:
            origins = np.asarray(origins, dtype=np.float64)
            if not np.isfinite(origins).all():
                raise InputError(f"sensor origins in {path} are not all finite")
    except InputError as exc:
        raise FileFormatError(str(exc)) from None
    return PointCloud(points, origins)


def _split(arr: np.ndarray, path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    if arr.ndim != 2 or arr.shape[1] not in (3, 6):
        raise FileFormatError(
            f"{path}: expected 3 columns (x y z) or 6 (x y z ox oy oz), got shape {arr.shape}"
        )
    return arr[:, :3], (arr[:, 3:6] if arr.shape[1] == 6 else None)


def _read_npy(path: Path):
    with open(path, "rb") as fh:
        arr = read_npy(fh, str(path), max_bytes=path.stat().st_size)
    if arr.dtype.kind not in "iuf":
        raise FileFormatError(f"{path}: expected a numeric array, got dtype {arr.dtype}")
    return _split(arr.astype(np.float64), path)


def _read_text(path: Path):
    rows = []
    with open(path, encoding="utf-8") as fh:
        for lineno, line in enumerate(fh, 1):
            s = line.split("#", 1)[0].replace(",", " ").strip()
            if not s:
                continue
            try:
                vals = [float(v) for v in s.split()]
            except ValueError:
                raise FileFormatError(
                    f"{path}, line {lineno}: not a row of numbers: {line.strip()!r}"
                ) from None
            if len(vals) not in (3, 6) or (rows and len(vals) != len(rows[0])):
                raise FileFormatError(
                    f"{path}, line {lineno}: expected 3 or 6 numbers like the first row, "
                    f"got {len(vals)}"
                )
            rows.append(vals)
    if not rows:
        raise FileFormatError(f"{path}: no points")
    return _split(np.asarray(rows), path)


#: Bytes of each PLY scalar type (the PLY 1.0 names and their sized aliases).
_PLY_SIZES = {
    **dict.fromkeys(("char", "uchar", "int8", "uint8"), 1),
    **dict.fromkeys(("short", "ushort", "int16", "uint16"), 2),
    **dict.fromkeys(("int", "uint", "float", "int32", "uint32", "float32"), 4),
    **dict.fromkeys(("double", "float64"), 8),
}


def check_ply_header(path: Path) -> None:
    """Check that a PLY header's element counts fit in the file, before any parser
    allocates or loops over them: each row needs at least its scalars' bytes (binary) or
    one character and a separator per property (ASCII).

    Raises
    ------
    FileFormatError
        A header without ``end_header`` in its first 64 kB, a malformed element or
        property line, or a count the data cannot hold.
    """
    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(1 << 16)
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        raise FileFormatError(f"{path}: not a PLY file (no 'ply' ... 'end_header' header)")
    data = size - head.find(b"\n", end) - 1
    ascii_ = b"format ascii" in head[:end]
    elements: list[list] = []  # [name, count, minimum bytes per row]
    for lineno, raw in enumerate(head[:end].split(b"\n"), 1):
        tok = raw.decode("ascii", errors="replace").split()
        try:
            if tok[:1] == ["element"]:
                count = int(tok[2])
                if count < 0:
                    raise ValueError(f"negative count {count}")
                elements.append([tok[1], count, 0])
            elif tok[:1] == ["property"] and elements:
                kind = tok[2] if tok[1] == "list" else tok[1]
                elements[-1][2] += 2 if ascii_ else _PLY_SIZES[kind]
        except (IndexError, ValueError, KeyError) as exc:
            raise FileFormatError(
                f"{path}, line {lineno}: malformed PLY header line {raw[:80]!r} ({exc})"
            ) from None
    for name, count, row in elements:
        if count * max(row, 1) > data:
            raise FileFormatError(
                f"{path}: PLY element {name!r} declares {count} rows, more than the "
                f"{max(data, 0)} bytes of data can hold"
            )


def _read_ply(path: Path):
    import plyfile

    check_ply_header(path)
    try:
        ply = plyfile.PlyData.read(str(path))
    except MemoryError:
        raise
    except Exception as exc:  # plyfile raises many types for malformed data
        raise FileFormatError(f"{path}: malformed PLY: {exc}") from None
    if "vertex" not in ply:
        raise FileFormatError(f"{path}: PLY has no 'vertex' element")
    v = ply["vertex"].data
    names = v.dtype.names or ()
    missing = [c for c in ("x", "y", "z") if c not in names]
    if missing:
        raise FileFormatError(f"{path}: PLY vertices lack properties {missing}")
    points = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)
    origins = None
    if all(c in names for c in ("ox", "oy", "oz")):
        origins = np.stack([v["ox"], v["oy"], v["oz"]], axis=1).astype(np.float64)
    return points, origins


_PCD_TYPES = {
    ("F", 4): "<f4",
    ("F", 8): "<f8",
    ("I", 1): "<i1",
    ("I", 2): "<i2",
    ("I", 4): "<i4",
    ("I", 8): "<i8",
    ("U", 1): "<u1",
    ("U", 2): "<u2",
    ("U", 4): "<u4",
    ("U", 8): "<u8",
}


def read_pcd(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray | None]:
    """Read a PCD v0.7 file (``DATA ascii`` or ``binary``).

    Returns the x, y, z fields and the ``VIEWPOINT`` translation as the sensor origin
    (None if the viewpoint is absent). Points are returned as stored: the la3dm data,
    for instance, store world-frame points and the sensor origin as the viewpoint. Bytes
    after the last binary record (la3dm pads its files with zeros) are ignored.
    """
    path = Path(path)
    raw = path.read_bytes()
    header: dict[str, list[str]] = {}
    pos = 0
    lineno = 0
    while True:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise FileFormatError(f"{path}: PCD header has no DATA line")
        lineno += 1
        line = raw[pos:end].decode("ascii", errors="replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        header[key.upper()] = vals
        if key.upper() == "DATA":
            break
    try:
        fields = header["FIELDS"]
        sizes = [int(s) for s in header["SIZE"]]
        types = header["TYPE"]
        counts = [int(c) for c in header.get("COUNT", ["1"] * len(fields))]
        n = (
            int(header["POINTS"][0])
            if "POINTS" in header
            else (int(header["WIDTH"][0]) * int(header.get("HEIGHT", ["1"])[0]))
        )
    except (KeyError, ValueError, IndexError) as exc:
        raise FileFormatError(f"{path}: malformed PCD header (line {lineno}): {exc}") from None
    if not (len(fields) == len(sizes) == len(types) == len(counts)):
        raise FileFormatError(f"{path}: PCD FIELDS, SIZE, TYPE and COUNT have different lengths")
    for c in ("x", "y", "z"):
        if c not in fields:
            raise FileFormatError(f"{path}: PCD has no field {c!r}")
    mode = header["DATA"][0].lower() if header["DATA"] else ""
    dtype_fields = []
    for f, s, t, c in zip(fields, sizes, types, counts, strict=True):
        if (t.upper(), s) not in _PCD_TYPES:
            raise FileFormatError(f"{path}: PCD field {f!r} has unsupported TYPE/SIZE {t}/{s}")
        dtype_fields.append((f, _PCD_TYPES[(t.upper(), s)], (c,) if c > 1 else ()))
    if mode == "binary":
        dt = np.dtype(dtype_fields)
        need = n * dt.itemsize
        if len(raw) - pos < need:
            raise FileFormatError(
                f"{path}: PCD is truncated: {n} points need {need} bytes of data, "
                f"found {len(raw) - pos}"
            )
        data = np.frombuffer(raw, dtype=dt, count=n, offset=pos)
        cols = {f: data[f].astype(np.float64) for f in ("x", "y", "z")}
    elif mode == "ascii":
        lines = raw[pos:].decode("ascii", errors="replace").split("\n")
        lines = [s for s in lines if s.strip()]
        if len(lines) < n:
            raise FileFormatError(
                f"{path}: PCD declares {n} points but holds {len(lines)} data lines"
            )
        width = sum(counts)
        try:
            table = np.array([[float(v) for v in s.split()] for s in lines[:n]])
        except ValueError as exc:
            raise FileFormatError(f"{path}: malformed PCD data: {exc}") from None
        if table.shape != (n, width):
            raise FileFormatError(f"{path}: PCD data rows must have {width} values")
        offsets = np.cumsum([0, *counts])
        cols = {f: table[:, offsets[i]] for i, f in enumerate(fields) if f in ("x", "y", "z")}
    else:
        raise FileFormatError(
            f"{path}: PCD DATA {mode!r} is not supported (use ascii or binary; "
            "pcl_convert_pcd_ascii_binary converts binary_compressed files)"
        )
    points = np.stack([cols["x"], cols["y"], cols["z"]], axis=1)
    # PCL writes NaN for invalid points of organised clouds; drop them.
    points = points[np.isfinite(points).all(axis=1)]
    origin = None
    if "VIEWPOINT" in header:
        try:
            origin = np.array([float(v) for v in header["VIEWPOINT"][:3]])
        except ValueError:
            raise FileFormatError(
                f"{path}: malformed PCD VIEWPOINT {header['VIEWPOINT']}"
            ) from None
    return points, origin
