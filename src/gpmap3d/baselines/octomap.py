"""OctoMap, the real C++ library through ``pyoctomap``, behind GPMap's interface.

``update(points, origin)`` inserts a scan with ray casting from its sensor origin(s),
using OctoMap's default sensor model (hit 0.7, miss 0.4, clamping 0.1192 / 0.971) unless
told otherwise; ``occupancy(xyz)`` returns the probability of the leaf holding each
point, 0.5 where the tree knows nothing.
"""

from __future__ import annotations

import time

import numpy as np

from .._validation import as_points, check_positive
from ..exceptions import MissingDependencyError
from ..scans import Scan

__all__ = ["OctoMapBaseline"]


def _pyoctomap():
    try:
        import pyoctomap
    except ImportError as exc:  # optional dependency: fail on use, naming the extra
        raise MissingDependencyError(
            "the OctoMap baseline needs pyoctomap: pip install 'gpmap3d[octomap]'"
        ) from exc
    return pyoctomap


class OctoMapBaseline:
    """An OctoMap occupancy tree at ``resolution`` metres.

    Parameters
    ----------
    resolution : float
        Leaf size, metres.
    prob_hit, prob_miss : float, optional
        Sensor model; OctoMap's defaults when None.
    max_range : float
        Rays are truncated at this range (−1: unlimited, OctoMap's default).
    """

    def __init__(
        self,
        resolution: float,
        *,
        prob_hit: float | None = None,
        prob_miss: float | None = None,
        max_range: float = -1.0,
    ) -> None:
        octomap = _pyoctomap()
        self.resolution = check_positive(resolution, "resolution")
        self.tree = octomap.OcTree(self.resolution)
        if prob_hit is not None:
            self.tree.setProbHit(float(prob_hit))
        if prob_miss is not None:
            self.tree.setProbMiss(float(prob_miss))
        self.max_range = float(max_range)
        self.n_updates = 0

    def update(self, points, origin) -> float:
        """Insert one scan; returns the wall time of OctoMap's insertion, seconds.

        Per-point origins are inserted as one cloud per distinct origin (OctoMap's
        ``insertPointCloud`` takes one origin), with the inner nodes updated once at the
        end of the scan rather than after every cloud.
        """
        scan = Scan.from_arrays(points, origin)
        origins, inverse = np.unique(scan.origins, axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        order = np.argsort(inverse, kind="stable")
        bounds = np.searchsorted(inverse[order], np.arange(len(origins) + 1))
        t0 = time.perf_counter()
        for i, o in enumerate(origins):
            pts = np.ascontiguousarray(scan.points[order[bounds[i] : bounds[i + 1]]])
            self.tree.insertPointCloud(
                pts, np.ascontiguousarray(o), max_range=self.max_range, lazy_eval=True
            )
        self.tree.updateInnerOccupancy()
        self.n_updates += 1
        return time.perf_counter() - t0

    def occupancy(self, xyz) -> np.ndarray:
        """Occupancy probability (M,) of the leaf holding each point; 0.5 if unknown."""
        xyz = as_points(xyz, "xyz", allow_empty=True)
        out = np.full(len(xyz), 0.5)
        search = self.tree.search
        for i, x in enumerate(xyz):
            node = search(x)
            if node is not None:
                out[i] = node.getOccupancy()
        return out

    @property
    def n_leaves(self) -> int:
        """Number of leaf nodes in the tree."""
        return int(self.tree.getNumLeafNodes())
