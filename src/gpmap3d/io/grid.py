"""Occupancy grids as NPZ: the predicted cells with mean, variance and probability."""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np

from ..exceptions import FileFormatError
from ._atomic import atomic_write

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
    """Read an NPZ written by :func:`write_occupancy` (never unpickles)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in _KEYS if k not in z.files]
            if missing:
                raise FileFormatError(f"{path}: not a gpmap3d occupancy grid (missing {missing})")
            return {k: z[k] for k in _KEYS}
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise FileFormatError(f"{path}: cannot read occupancy grid: {exc}") from None
