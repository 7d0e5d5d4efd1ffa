"""Occupancy grids as NPZ: the predicted cells with mean, variance and probability."""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np

from ..exceptions import FileFormatError
from ._atomic import atomic_write
from ._npy import ZIP_ERRORS, read_npy

__all__ = ["read_occupancy", "write_occupancy"]

_KEYS = ("xyz", "mean", "variance", "occupancy", "resolution", "block_size")


def write_occupancy(
    path: str | os.PathLike,
    xyz: np.ndarray,
    mean: np.ndarray,
    variance: np.ndarray,
    occupancy: np.ndarray,
    *,
    resolution: float,
    block_size: float,
) -> None:
    """Write predicted cells to an NPZ (atomic).

    Arrays: ``xyz (C, 3)`` cell centres (m), ``mean (C,)`` (m), ``variance (C,)`` (m²),
    ``occupancy (C,)`` probability, and the scalars ``resolution``, ``block_size`` (m).
    """
    with atomic_write(path, suffix=".npz") as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(
            fh,
            xyz=xyz.astype(np.float64),
            mean=mean,
            variance=variance,
            occupancy=occupancy.astype(np.float32),
            resolution=np.float64(resolution),
            block_size=np.float64(block_size),
        )


def read_occupancy(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read an NPZ written by :func:`write_occupancy` (never unpickles).

    Raises
    ------
    FileFormatError
        Missing, not an NPZ archive, corrupted, missing arrays, or arrays whose shapes
        disagree (``xyz (C, 3)``, the others ``(C,)``, the two scalars ``()``).
    """
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"{path}: no such file")
    if not zipfile.is_zipfile(path):
        raise FileFormatError(f"{path}: not a gpmap3d occupancy grid (not an NPZ archive)")
    try:
        with zipfile.ZipFile(path) as z:
            infos = {i.filename.removesuffix(".npy"): i for i in z.infolist()}
            missing = [k for k in _KEYS if k not in infos]
            if missing:
                raise FileFormatError(f"{path}: not a gpmap3d occupancy grid (missing {missing})")
            out = {}
            for k in _KEYS:
                with z.open(infos[k]) as fh:  # zipfile stops at the declared size
                    out[k] = read_npy(fh, f"{path}: {k!r}", max_bytes=infos[k].file_size)
    except FileFormatError:
        raise
    except ZIP_ERRORS as exc:
        raise FileFormatError(f"{path}: cannot read occupancy grid: {exc}") from None
    c = out["xyz"].shape[0] if out["xyz"].ndim == 2 else -1
    want = {"xyz": (c, 3), "resolution": (), "block_size": ()}
    for k in _KEYS:
        if out[k].shape != want.get(k, (c,)):
            raise FileFormatError(
                f"{path}: occupancy grid array {k!r} has shape {out[k].shape}, expected "
                f"{want.get(k, (c,))}"
            )
    return out
