"""The bunny experiment's data: subsampled scans, the zippered mesh, labelled band cells."""

from __future__ import annotations

import dataclasses

import numpy as np

from ... import evaluation as ev
from ...datasets.stanford import StanfordScan, load_bunny, load_bunny_mesh
from .config import BunnyConfig

__all__ = ["BunnyData", "prepare"]


@dataclasses.dataclass(frozen=True)
class BunnyData:
    """What every map is built from and scored against.

    Attributes
    ----------
    scans : list of StanfordScan
        The scans in insertion order (points and per-point sensor origins, metres).
    vertices : (V, 3) float64
        The zippered reference mesh, metres.
    faces : (F, 3) int64
    band : BandCells
        The lattice cells within ``cfg.band`` of the reference surface with their
        ground-truth labels (occupied when the signed distance is ≥ −resolution/2).
    """

    scans: list[StanfordScan]
    vertices: np.ndarray
    faces: np.ndarray
    band: ev.BandCells


def prepare(cfg: BunnyConfig) -> BunnyData:
    """Load the scans and the reference mesh of ``cfg`` and label the band cells."""
    scans = load_bunny(cfg.data, cfg.scans, frac=cfg.frac, seed=cfg.seed)
    V, F = load_bunny_mesh(cfg.data)
    return BunnyData(scans, V, F, ev.band_cells(V, F, cfg.resolution, cfg.band))
