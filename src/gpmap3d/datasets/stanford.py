"""The Stanford Bunny: Cyberware range scans, ``bun.conf`` and the zippered mesh.

Conventions, verified in ``shared/data/stanford_bunny/SOURCE.md``:

- ``bun.conf`` lines ``bmesh FILE tx ty tz qi qj qk qr`` store the quaternion imaginary
  part first; the mapping into the common (bun000) frame is ``p = R(q)ᵀ p_scan + t``,
  with R(q) the usual Hamilton rotation matrix.
- The scanner looks along −z of each scan frame, from +z. It sweeps linearly in x, one
  column per 0.5 mm, and every column is a fan of rays in its own y–z plane. The
  dataset gives no sensor position. We use SOURCE.md's estimate: each point's ray
  starts at ``(x_point, 0.18, 1.3)`` m in its scan frame, about 1.3 m from the object.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from ..exceptions import FileFormatError, InputError

__all__ = [
    "PAPER_SCANS",
    "RangeScan",
    "StanfordScan",
    "load_bunny",
    "load_bunny_mesh",
    "read_conf",
    "read_range_ply",
]

PAPER_SCANS = ("bun000", "bun090", "bun180", "bun270")
SENSOR_YZ = (0.18, 1.3)


@dataclasses.dataclass(frozen=True)
class RangeScan:
    """One Cyberware range scan in its own frame.

    Attributes
    ----------
    points : (N, 3) float64 ndarray
        Vertices, metres, scan frame.
    grid_index : (N,) int64 ndarray
        ``row * num_cols + col`` of each vertex in the range grid.
    num_rows, num_cols : int
    """

    points: np.ndarray
    grid_index: np.ndarray
    num_rows: int
    num_cols: int


@dataclasses.dataclass(frozen=True)
class StanfordScan:
    """A scan in the common frame, ready for mapping.

    Attributes
    ----------
    name : str
    points : (N, 3) float64 ndarray
        Hits, metres.
    origins : (N, 3) float64 ndarray
        Estimated sensor origin of each hit's ray, metres.
    """

    name: str
    points: np.ndarray
    origins: np.ndarray

    def __iter__(self):  # unpacks as (points, origins), the form GPMap.update takes
        return iter((self.points, self.origins))


def read_range_ply(path: str | os.PathLike) -> RangeScan:
    """Read a Stanford range-scan PLY (ASCII, ``vertex`` then ``range_grid``).

    Raises
    ------
    FileFormatError
        Missing file, a malformed header or body; the message names the file and line.
    """
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"{path}: no such file")
    with open(path, encoding="ascii", errors="replace") as fh:
        lines = fh.read().split("\n")
    if not lines or lines[0].strip() != "ply":
        raise FileFormatError(f"{path}, line 1: not a PLY file (expected 'ply')")
    info: dict[str, str] = {}
    elements: list[tuple[str, int, list[str]]] = []
    end = None
    for i, raw in enumerate(lines[1:], start=2):
        tok = raw.split()
        if not tok:
            continue
        if tok[0] == "format":
            if tok[1:] != ["ascii", "1.0"]:
                raise FileFormatError(f"{path}, line {i}: only 'format ascii 1.0' is supported")
        elif tok[0] == "obj_info" and len(tok) >= 3:
            info[tok[1]] = tok[2]
        elif tok[0] == "element":
            try:
                elements.append((tok[1], int(tok[2]), []))
            except (IndexError, ValueError):
                raise FileFormatError(f"{path}, line {i}: malformed element line {raw!r}") from None
        elif tok[0] == "property":
            if not elements:
                raise FileFormatError(f"{path}, line {i}: property before any element")
            elements[-1][2].append(tok[-1])
        elif tok[0] == "end_header":
            end = i
            break
        elif tok[0] not in ("comment", "obj_info"):
            raise FileFormatError(f"{path}, line {i}: unexpected header line {raw!r}")
    if end is None:
        raise FileFormatError(f"{path}: PLY header has no end_header")
    names = [e[0] for e in elements]
    if names[:2] != ["vertex", "range_grid"] or elements[0][2][:3] != ["x", "y", "z"]:
        raise FileFormatError(
            f"{path}: not a range scan (expected elements vertex(x, y, z) and range_grid, "
            f"got {names})"
        )
    try:
        n_rows, n_cols = int(info["num_rows"]), int(info["num_cols"])
    except (KeyError, ValueError):
        raise FileFormatError(f"{path}: header lacks obj_info num_rows / num_cols") from None
    n_vert, n_grid = elements[0][1], elements[1][1]
    if n_grid != n_rows * n_cols:
        raise FileFormatError(f"{path}: range_grid has {n_grid} cells, not {n_rows} x {n_cols}")
    body = lines[end : end + n_vert + n_grid]
    if len(body) < n_vert + n_grid:
        raise FileFormatError(
            f"{path}: file ends at line {len(lines)}, before its {n_vert} vertices and "
            f"{n_grid} grid cells"
        )
    points = np.empty((n_vert, 3))
    for k, raw in enumerate(body[:n_vert]):
        tok = raw.split()
        try:
            points[k] = [float(tok[0]), float(tok[1]), float(tok[2])]
        except (IndexError, ValueError):
            raise FileFormatError(f"{path}, line {end + 1 + k}: malformed vertex {raw!r}") from None
    grid_index = np.full(n_vert, -1, dtype=np.int64)
    for cell, raw in enumerate(body[n_vert:]):
        if raw[:1] == "0":
            continue
        tok = raw.split()
        try:
            count, vid = int(tok[0]), int(tok[1])
        except (IndexError, ValueError):
            raise FileFormatError(
                f"{path}, line {end + 1 + n_vert + cell}: malformed range_grid cell {raw!r}"
            ) from None
        if count != 1 or not 0 <= vid < n_vert or grid_index[vid] >= 0:
            raise FileFormatError(
                f"{path}, line {end + 1 + n_vert + cell}: a range_grid cell must hold one "
                "vertex index not used before"
            )
        grid_index[vid] = cell
    if (grid_index < 0).any():
        raise FileFormatError(
            f"{path}: {int((grid_index < 0).sum())} vertices are not in the range grid"
        )
    if not np.isfinite(points).all():
        raise FileFormatError(f"{path}: non-finite vertex coordinates")
    return RangeScan(points, grid_index, n_rows, n_cols)


def read_conf(path: str | os.PathLike) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Read ``bun.conf``: ``{file name: (R (3, 3), t (3,))}`` with ``p = R p_scan + t``.

    ``R`` is already ``R(q)ᵀ`` (see the module notes).
    """
    from scipy.spatial.transform import Rotation

    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"{path}: no such file (the registration of the scans)")
    poses = {}
    for i, raw in enumerate(path.read_text(encoding="ascii", errors="replace").split("\n"), 1):
        tok = raw.split()
        if not tok or tok[0] == "camera":
            continue
        if tok[0] != "bmesh" or len(tok) != 9:
            raise FileFormatError(
                f"{path}, line {i}: expected 'bmesh FILE tx ty tz qi qj qk qr', got {raw!r}"
            )
        try:
            t = np.array([float(v) for v in tok[2:5]])
            q = np.array([float(v) for v in tok[5:9]])  # qi qj qk qr: scipy's scalar-last order
        except ValueError:
            raise FileFormatError(f"{path}, line {i}: non-numeric pose in {raw!r}") from None
        norm = np.linalg.norm(q)
        if not np.isfinite(norm) or abs(norm - 1) > 1e-3:
            raise FileFormatError(
                f"{path}, line {i}: quaternion is not unit length (|q| = {norm:.6g})"
            )
        R = Rotation.from_quat(q / norm).as_matrix()
        poses[tok[1]] = (R.T, t)
    if not poses:
        raise FileFormatError(f"{path}: no 'bmesh' lines")
    return poses


def load_bunny(
    data_dir: str | os.PathLike,
    scans: tuple[str, ...] = PAPER_SCANS,
    *,
    frac: float = 0.1,
    seed: int = 0,
    sensor_yz: tuple[float, float] = SENSOR_YZ,
) -> list[StanfordScan]:
    """Load Stanford Bunny scans in the common frame with per-point sensor origins.

    Parameters
    ----------
    data_dir : path
        The folder holding ``data/`` (scans, ``bun.conf``) and ``reconstruction/``, or
        the ``data/`` folder itself.
    scans : tuple of str
        Scan names (default: the four of Kim & Kim 2014).
    frac : float
        Seeded random subsample per scan, ``round(frac * N)`` points without replacement
        (0.1 gives 4026, 3038, 4025 and 3170 points for the paper's scans).
    seed : int
    sensor_yz : (float, float)
        y and z of the sensor line in each scan frame, metres (an estimate; see above).
    """
    if not 0 < frac <= 1:
        raise InputError(f"`frac` must be in (0, 1], got {frac}")
    root = Path(data_dir)
    data = root / "data" if (root / "data").is_dir() else root
    if not data.is_dir():
        raise FileFormatError(f"{root}: no such folder (expected the Stanford Bunny data)")
    poses = read_conf(data / "bun.conf")
    rng = np.random.default_rng(seed)
    out = []
    for name in scans:
        file = f"{name}.ply"
        if file not in poses:
            raise FileFormatError(f"{data / 'bun.conf'}: no 'bmesh {file}' line for scan {name!r}")
        if not (data / file).is_file():
            raise FileFormatError(f"{data / file}: scan named in bun.conf is missing")
        rs = read_range_ply(data / file)
        n = len(rs.points)
        idx = np.sort(rng.choice(n, size=round(frac * n), replace=False))
        p = rs.points[idx]
        o = np.column_stack([p[:, 0], np.full(len(p), sensor_yz[0]), np.full(len(p), sensor_yz[1])])
        R, t = poses[file]
        out.append(StanfordScan(name, p @ R.T + t, o @ R.T + t))
    return out


def load_bunny_mesh(data_dir: str | os.PathLike, name: str = "bun_zipper.ply"):
    """The zippered reconstruction (ground truth): ``(vertices (V, 3), faces (F, 3))``."""
    from ..io.mesh import read_mesh

    root = Path(data_dir)
    path = root / "reconstruction" / name
    if not path.is_file():
        path = root.parent / "reconstruction" / name
    return read_mesh(path)
