"""Settings of the bunny experiment and the paper's figures to compare with."""

from __future__ import annotations

import dataclasses
from typing import Any

from ...datasets.stanford import PAPER_SCANS

__all__ = ["LABELS", "MIN", "PAPER", "BunnyConfig"]

#: One minute, seconds (the paper gives its slow timings in minutes).
MIN = 60.0
#: The paper's figures (Kim & Kim 2014, Sec. 7 and Table 2; times in seconds).
PAPER = {
    "hyperparameters": {
        "sigma_f": 0.1078,
        "ell_m": 0.05894,
        "ell_s": 0.06704,
        "noise_std": 2.616e-4,
    },
    "points": [4026, 3038, 4026, 3171],
    "octomap_seconds": [1.186, 0.764, 1.061, 1.014],
    "dependent_predict_seconds": [11.50 * MIN, 9.55 * MIN, 11.31 * MIN, 9.38 * MIN],
    "dependent_update_seconds": [10.10 * MIN, 9.14 * MIN, 11.96 * MIN, 9.64 * MIN],
    "independent_predict_seconds": [1.648 * MIN, 1.249 * MIN, 1.688 * MIN, 1.282 * MIN],
    "independent_update_seconds": [0.078, 0.062, 0.062, 0.047],
    "variance_threshold": 4e-4,
    "machine": "Intel Core i7-2630QM 2.0 GHz, 8 GB (C++)",
}
#: Display name of every map and mesh of the experiment, in report order. ``gp_cell``
#: is the library's default map (the headline row); ``gp_cell_paper_threshold`` is its
#: field meshed at the paper's variance threshold; ``poisson`` is a mesh only.
LABELS = {
    "octomap": "OctoMap",
    "gp_cell": "GP map, library defaults",
    "gp_cell_paper_threshold": "GP map, library defaults, mesh at the paper's variance threshold",
    "gp_block": "GP map, block updates",
    "gp_cell_whole": "GP map, whole extended blocks (no chunking)",
    "poisson": "Open3D Poisson, same points",
    "poisson_trimmed": "Open3D Poisson, same points, low-density vertices trimmed",
}


@dataclasses.dataclass
class BunnyConfig:
    """Settings of the bunny experiment (defaults: the paper's protocol).

    Attributes
    ----------
    data : str
        The ``stanford_bunny`` folder (holding ``data/`` and ``reconstruction/``).
    out : str
        Output folder.
    scans : tuple of str
        Scan names, inserted in this order.
    frac : float
        Seeded random subsample of each scan (0.1: the paper's point counts).
    seed : int
        Seed of the subsample, the chunking, the training blocks and the surface samples.
    resolution : float
        Cell size, metres.
    block_size : float
        Block size, metres.
    map_options : dict
        Keyword arguments of every GP map beyond ``resolution``, ``block_size`` and
        ``hyperparameters`` (e.g. ``{"max_points_per_gp": 50}``). Empty (default): the
        library's defaults, which is what the report is meant to show.
    train : bool
        Train the hyperparameters (else use the paper's).
    train_blocks : int
        Blocks used by the training.
    block_update : bool
        Also run the GP map with block updates (the slow, dependent path).
    whole_blocks : bool
        Also run a GP map with cell updates and no chunking (``max_points_per_gp=None``):
        each extended block is one GP.
    poisson : bool
        Also mesh the same points with Open3D's Poisson reconstruction after every scan
        (skipped, and said so in the report, when Open3D is not installed).
    poisson_depth : int
        Octree depth of the Poisson reconstruction.
    poisson_trim : float
        Also report the Poisson mesh with the vertices of this lowest density quantile
        removed (0: no trimmed row). The default, 0.01, is the value of Open3D's Poisson
        tutorial, not one tuned here.
    band : float
        Evaluation cells are those within this distance of the reference surface, metres.
    variance_ratio : float
        Cells with a variance above this fraction of the prior are removed from the
        pictures and from the extra "paper's variance threshold" mesh (the GP maps' own
        meshes use ``GPMap.mesh()``'s default). The default, 4e-4 / 0.1078², is the
        paper's threshold (4e-4 m² with σ_f = 0.1078) relative to its prior, so that it
        means the same with trained hyperparameters.
    mesh_samples : int
        Surface samples per mesh for the surface scores.
    pictures : bool
        Draw the figures.
    """

    data: str
    out: str
    scans: tuple[str, ...] = PAPER_SCANS
    frac: float = 0.1
    seed: int = 0
    resolution: float = 0.002
    block_size: float = 0.02
    map_options: dict[str, Any] = dataclasses.field(default_factory=dict)
    train: bool = True
    train_blocks: int = 256
    block_update: bool = True
    whole_blocks: bool = True
    poisson: bool = True
    poisson_depth: int = 8
    poisson_trim: float = 0.01
    band: float = 0.01
    variance_ratio: float = 4e-4 / 0.1078**2
    mesh_samples: int = 100_000
    pictures: bool = True
