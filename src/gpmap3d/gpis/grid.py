"""The regular grid of cells around an object on which GPIS evaluates its posterior."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..config import settings
from ..exceptions import InputError

__all__ = ["CELLS_PER_SIDE", "GridPrediction", "cell_lattice", "lattice_bounds", "near_level"]

#: The default cell of a GPIS lattice: this many along the object's longest side.
CELLS_PER_SIDE = 64


class GridPrediction(NamedTuple):
    """The posterior on a regular grid of cell centres.

    Attributes
    ----------
    ijk : (C, 3) int64
        Lattice indices; centres at ``(ijk + 0.5) * resolution``.
    xyz : (C, 3) float64
        Cell centres, input units.
    mean, var : (C,) float64
        Implicit function (positive inside), input units, and its variance.
    occupancy : (C,) float64
        p(inside) = Φ(mean / sqrt(var)).
    resolution : float
    shape : tuple of int
        Cells per axis.
    """

    ijk: np.ndarray
    xyz: np.ndarray
    mean: np.ndarray
    var: np.ndarray
    occupancy: np.ndarray
    resolution: float
    shape: tuple


def lattice_bounds(
    points: np.ndarray, resolution: float, padding: float
) -> tuple[np.ndarray, np.ndarray, tuple[int, int, int]]:
    """First and last lattice index (3,) of the cells covering ``points`` plus a margin.

    Parameters
    ----------
    points : (N, 3) array
        Input units.
    resolution : float
        Cell edge, input units.
    padding : float
        Margin, as a fraction of the box's longest side.

    Returns
    -------
    a, b : (3,) int64
        Lowest and highest cell index per axis (inclusive).
    shape : tuple of int
        Cells per axis, ``b - a + 1``.

    Raises
    ------
    InputError
        If a dense grid of that box would need more than ``config.settings.max_grid_bytes``
        (the estimate is in the message).
    """
    lo, hi = points.min(axis=0), points.max(axis=0)
    pad = padding * float((hi - lo).max())
    a = np.floor((lo - pad) / resolution).astype(np.int64)
    b = np.ceil((hi + pad) / resolution).astype(np.int64)
    shape = tuple(int(v) for v in (b - a + 1))
    n_cells = int(np.prod(shape, dtype=np.float64))
    need = n_cells * 8 * 12  # ijk, xyz, mean, var, occupancy and temporaries, float64
    if need > settings.max_grid_bytes:
        raise InputError(
            f"a grid of {shape[0]}x{shape[1]}x{shape[2]} = {n_cells:,} cells at resolution "
            f"{resolution:g} needs about {need / 2**30:.1f} GiB (limit "
            f"{settings.max_grid_bytes / 2**30:.1f} GiB, config.settings.max_grid_bytes): "
            "use a coarser resolution"
        )
    return a, b, shape


def cell_lattice(
    points: np.ndarray, resolution: float, padding: float
) -> tuple[np.ndarray, np.ndarray, tuple[int, int, int]]:
    """Cells covering the bounding box of ``points`` (N, 3) plus a margin.

    Parameters
    ----------
    points : (N, 3) array
        Input units.
    resolution : float
        Cell edge, input units.
    padding : float
        Margin, as a fraction of the box's longest side.

    Returns
    -------
    ijk : (C, 3) int64
        In ``i``-major order (the last axis fastest).
    xyz : (C, 3) float64
        Cell centres ``(ijk + 0.5) * resolution``.
    shape : tuple of int
        Cells per axis; ``C = prod(shape)``.

    Raises
    ------
    InputError
        As :func:`lattice_bounds`.
    """
    a, b, shape = lattice_bounds(points, resolution, padding)
    axes = [np.arange(a[k], b[k] + 1) for k in range(3)]
    ijk = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    return ijk, (ijk + 0.5) * resolution, shape


def near_level(mean: np.ndarray, level: float = 0.0) -> np.ndarray:
    """Cells of a grid (same shape as ``mean``) with a 26-neighbour across ``level``.

    A cell is marked when it or one of its neighbours is above ``level`` and the other
    is not, or when it lies exactly on ``level``: the cells marching cubes reads.
    """
    above = mean > level
    near = mean == level
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                near |= above != np.roll(above, (dx, dy, dz), axis=(0, 1, 2))
    return near
