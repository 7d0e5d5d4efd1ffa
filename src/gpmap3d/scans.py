"""Scans and the training data they give (Kim & Kim 2014, Sec. 4.1).

Sign convention: inside / occupied is positive, outside / free is negative.
Each hit x gets the target 0. One virtual *empty* point is placed ``gap`` metres
before it, towards the sensor, with target −gap.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ._validation import as_origins, as_points, check_positive
from .exceptions import InputError

__all__ = ["Scan", "training_data"]


@dataclasses.dataclass(frozen=True)
class Scan:
    """One range scan: hit points and the sensor origin of each.

    Attributes
    ----------
    points : (N, 3) float64 ndarray
        Hit points in the world frame, metres.
    origins : (N, 3) float64 ndarray
        Sensor origin of each hit, metres.
    """

    points: np.ndarray
    origins: np.ndarray

    @classmethod
    def from_arrays(cls, points, origin, *, gap: float = 0.0) -> Scan:
        """Validate and build a scan.

        Parameters
        ----------
        points : array_like, (N, 3)
            Hit points, metres.
        origin : array_like, (3,) or (N, 3)
            One sensor origin for the scan or one per point, metres.
        gap : float
            The virtual-point offset that will be used; a hit must be farther than this
            from its origin (a hit at its own origin has no ray direction).

        Raises
        ------
        InputError
            Bad shapes or dtypes, an empty scan, NaN/inf, or a hit within ``gap`` of its origin.
        """
        pts = as_points(points, "points")
        org = as_origins(origin, len(pts), "origin")
        ranges = np.linalg.norm(pts - org, axis=1)
        # Relative tolerance so that a hit "at" the origin up to round-off is caught too.
        scale = np.maximum(np.abs(pts).max(axis=1), 1.0)
        bad = ranges <= np.maximum(gap, 1e-12 * scale)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InputError(
                f"hit {i} at {pts[i].tolist()} lies {ranges[i]:.3g} m from its sensor origin "
                f"{org[i].tolist()}; every hit must be farther than gap={gap} m from its origin "
                f"({int(bad.sum())} such hits)"
            )
        return cls(pts, org)

    def __len__(self) -> int:
        return len(self.points)


def training_data(scan: Scan, gap: float) -> tuple[np.ndarray, np.ndarray]:
    """Training inputs and signed-distance targets of one scan.

    Parameters
    ----------
    scan : Scan
    gap : float
        Distance from each hit to its virtual empty point, metres.

    Returns
    -------
    X : (2N, 3) float64 ndarray
        The N hits followed by the N empty points.
    y : (2N,) float64 ndarray
        0 for hits, −gap for empty points.
    """
    gap = check_positive(gap, "gap")
    direction = scan.points - scan.origins
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    empty = scan.points - gap * direction
    X = np.concatenate([scan.points, empty])
    y = np.concatenate([np.zeros(len(scan)), np.full(len(scan), -gap)])
    return X, y
