"""The la3dm simulated worlds (Wang & Englot 2016; Doherty et al. 2019): 12 scans each.

See ``../shared/data/la3dm/SOURCE.md``. Each ``<world>_<i>.pcd`` (i = 1..12) holds
3,500 world-frame points as binary float32 ``x y z intensity`` followed by zero padding,
and its ``VIEWPOINT`` is the sensor origin (:func:`gpmap3d.io.points.read_pcd` reads
both). Scans 1-3, 4-6, 7-9 and 10-12 share an origin.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..exceptions import FileFormatError
from ..io.points import read_pcd
from ..scans import Scan

__all__ = ["WORLDS", "heldout_labels", "load_la3dm", "within_range"]

WORLDS = ("sim_structured", "sim_unstructured")


def load_la3dm(folder: str | os.PathLike, world: str = "sim_structured") -> list[Scan]:
    """The 12 scans of ``world`` in order, each with its sensor origin per point.

    Parameters
    ----------
    folder : path-like
        The ``la3dm`` folder (holding ``sim_structured/`` and ``sim_unstructured/``).
    world : {"sim_structured", "sim_unstructured"}

    Raises
    ------
    FileFormatError
        If a scan file is missing or has no ``VIEWPOINT``.
    """
    if world not in WORLDS:
        raise FileFormatError(f"unknown la3dm world {world!r}; expected one of {WORLDS}")
    d = Path(folder) / world
    scans = []
    for i in range(1, 13):
        path = d / f"{world}_{i}.pcd"
        if not path.is_file():
            raise FileFormatError(f"la3dm scan {path} is missing")
        points, origin = read_pcd(path)
        if origin is None:
            raise FileFormatError(f"{path}: no VIEWPOINT, so no sensor origin")
        scans.append(Scan(points, np.broadcast_to(origin, points.shape).copy()))
    return scans


def within_range(scan: Scan, max_range: float) -> Scan:
    """The hits of ``scan`` at most ``max_range`` metres from their origin."""
    keep = np.linalg.norm(scan.points - scan.origins, axis=1) <= max_range
    return Scan(scan.points[keep], scan.origins[keep])


def heldout_labels(
    scans: list[Scan], margin: float, per_ray: int = 2, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Labelled test points from held-out rays: hits occupied, points before them free.

    Parameters
    ----------
    scans : list of Scan
    margin : float
        Free points are drawn uniformly on each ray between the origin and ``margin``
        metres before the hit (two cells, say), so they are free beyond doubt.
    per_ray : int
        Free points per ray.

    Returns
    -------
    xyz : (M, 3) float64
    labels : (M,) int8, 1 occupied, 0 free
    """
    rng = np.random.default_rng(seed)
    xyz, lab = [], []
    for s in scans:
        ray = s.points - s.origins
        r = np.linalg.norm(ray, axis=1)
        ok = r > margin
        u = rng.uniform(0.0, 1.0, (int(ok.sum()), per_ray))
        t = u * ((r[ok] - margin) / r[ok])[:, None]  # fraction of the ray
        free = s.origins[ok, None, :] + t[..., None] * ray[ok, None, :]
        xyz += [s.points, free.reshape(-1, 3)]
        lab += [np.ones(len(s.points), np.int8), np.zeros(free.shape[0] * per_ray, np.int8)]
    return np.concatenate(xyz), np.concatenate(lab)
