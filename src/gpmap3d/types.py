"""Result types shared by the estimators (GPMap, GPIS) and their outputs.

This module imports no estimator, so every other module may import it.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

__all__ = ["CellTable", "FieldSample", "Mesh", "Prediction", "RayHits", "UpdateStats"]


class Prediction(NamedTuple):
    """Posterior of the signed distance at query points.

    Attributes
    ----------
    mean : (M,) float64 ndarray
        Metres; positive inside / occupied.
    var : (M,) float64 ndarray
        m²; the prior variance ``sigma_f**2`` where nothing was predicted.
    """

    mean: np.ndarray
    var: np.ndarray


class CellTable(NamedTuple):
    """Every predicted cell of the map.

    Attributes
    ----------
    xyz : (C, 3) float64 ndarray
        Cell centres, metres.
    mean, var : (C,) float64 ndarray
        Fused posterior of each cell.
    """

    xyz: np.ndarray
    mean: np.ndarray
    var: np.ndarray


@dataclasses.dataclass(frozen=True)
class UpdateStats:
    """What one :meth:`GPMap.update` did.

    Attributes
    ----------
    scan : int
        0-based number of the update.
    n_points : int
        Hits in the scan.
    n_train : int
        Training points (hits and virtual empty points).
    n_blocks : int
        Blocks predicted by this scan.
    n_new_blocks : int
        Of those, blocks the map did not hold yet.
    n_chunks : int
        Local GPs (chunks) solved.
    max_chunk : int
        Largest chunk, in points.
    jitter : float
        Largest absolute jitter added to any factorised matrix (0 if none).
    predict_seconds, update_seconds, seconds : float
        Wall time of the local GP predictions, of the BCM fusion, and in total. Block
        updates defer each block's posterior to its next query (see :meth:`GPMap.refresh`).
    """

    scan: int
    n_points: int
    n_train: int
    n_blocks: int
    n_new_blocks: int
    n_chunks: int
    max_chunk: int
    jitter: float
    predict_seconds: float
    update_seconds: float
    seconds: float

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


class Mesh(NamedTuple):
    """A triangle mesh with a variance per vertex.

    Attributes
    ----------
    vertices : (V, 3) float64 ndarray
        World coordinates, metres.
    faces : (F, 3) int64 ndarray
        Vertex indices, counter-clockwise seen from outside (normals point outwards,
        towards free space).
    vertex_variance : (V,) float64 ndarray
        Posterior variance of the signed distance at each vertex, m².
    """

    vertices: np.ndarray
    faces: np.ndarray
    vertex_variance: np.ndarray


class FieldSample(NamedTuple):
    """The continuous field at query points (:meth:`GPMap.field <gpmap3d.GPMap.field>`).

    Attributes
    ----------
    mean : (M,) float64 ndarray
        Interpolated signed distance, metres; positive inside / occupied.
    variance : (M,) float64 ndarray
        Interpolated variance, m² (trilinear: it stays between its corners' values).
    gradient : (M, 3) float64 ndarray
        Gradient of ``mean``, metres per metre; near the surface it points inwards, so
        the outward normal is ``-gradient / |gradient|``.
    observed : (M,) bool ndarray
        ``variance`` below the map's unknown threshold
        (:meth:`GPMap.unknown_variance <gpmap3d.GPMap.unknown_variance>`).
    """

    mean: np.ndarray
    variance: np.ndarray
    gradient: np.ndarray
    observed: np.ndarray


class RayHits(NamedTuple):
    """First crossings of the surface by rays (:meth:`GPMap.cast_ray <gpmap3d.GPMap.cast_ray>`).

    Attributes
    ----------
    hit : (R,) bool ndarray
        Whether the ray crosses the zero level set in observed space within its range.
    distance : (R,) float64 ndarray
        Distance from the origin to the crossing along the unit direction, metres;
        ``inf`` where ``hit`` is False.
    point : (R, 3) float64 ndarray
        The crossing, metres; NaN where ``hit`` is False.
    normal : (R, 3) float64 ndarray
        Unit outward normal there (towards free space, ``-gradient / |gradient|``);
        NaN where ``hit`` is False.
    variance : (R,) float64 ndarray
        Variance of the field at the crossing, m²; NaN where ``hit`` is False.
    """

    hit: np.ndarray
    distance: np.ndarray
    point: np.ndarray
    normal: np.ndarray
    variance: np.ndarray
