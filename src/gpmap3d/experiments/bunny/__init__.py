"""Kim & Kim (2014), Sec. 7, on the real Stanford Bunny, against OctoMap and Poisson in one run.

Four scans (bun000, bun090, bun180, bun270), a seeded 10% subsample, 2 mm cells and
2 cm blocks. The scans are inserted one by one into the GP map at the library's
defaults (the headline), optional variants (block updates, whole extended blocks) and
OctoMap, with the same points and sensor origins; after each scan Open3D's Poisson
reconstruction meshes all points so far (normals oriented to the sensors). After every
scan, each map is scored on the cells within 1 cm of the zippered surface (occupancy,
and for the GP maps the coverage of their predictive intervals and the NLPD of the
true signed distance) and each mesh against the zippered mesh (mean and median
distances, F-scores). Every number goes to ``results.json``; ``report.md`` embeds the
figures and the tables, with the paper's figures beside ours.

The stages, one module each: :mod:`.config` (the settings and the paper's numbers),
:mod:`.prepare` (scans, reference mesh, labelled band cells), :mod:`.mapping`
(training, scan-by-scan insertion and scoring), :mod:`.figures` and :mod:`.markdown`
(the report), and :mod:`.run` (the pipeline calling them in order).
"""

from .config import PAPER, BunnyConfig
from .run import run_bunny

__all__ = ["PAPER", "BunnyConfig", "run_bunny"]
