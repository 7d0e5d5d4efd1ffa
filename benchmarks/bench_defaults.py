"""How the map's defaults were chosen (issue 12): fusion × chunking × PLSC × mesh cut on the bunny.

Usage::

    .venv/bin/python benchmarks/bench_defaults.py [--data ../shared/data/stanford_bunny]
        [--variants '[{}, {"fusion": "bcm", "chunking": "random"}]']

The bunny protocol (bun000/090/180/270, seeded 10%, 2 mm cells, 2 cm blocks, the paper's
hyperparameters, one origin per scan; ``--trained``: the map's own scale-aware start and
``fit_hyperparameters`` at its defaults instead). For every variant of ``GPMap`` keyword arguments
(default: the table of the README's "How the defaults were chosen") it prints, on the
142,885 band cells within 1 cm of the zippered mesh: occupancy AUC / F1 / Brier with the
map's own PLSC and with α = 1000, β = 0 fixed; the 95% coverage and NLPD of the true
signed distances on observed cells; and the mean / median accuracy and F@1 / F@2 mm of
``mesh()`` against the zippered mesh; and under ``"reach"`` what bounds that mesh's recall:
the share of the reference within 2 / 5 mm of a hit point and the recall of the mesh
with no variance cut.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
from scipy.spatial import cKDTree

from gpmap3d import GPMap
from gpmap3d import evaluation as ev
from gpmap3d.experiments.bunny.config import PAPER, BunnyConfig
from gpmap3d.experiments.bunny.prepare import prepare
from gpmap3d.occupancy import plsc

VARIANTS = [
    {"fusion": "bcm", "chunking": "random"},
    {"fusion": "rbcm", "chunking": "random"},
    {"fusion": "gpoe", "chunking": "random"},
    {"fusion": "bcm", "chunking": "compact"},
    {"max_points_per_gp": None},
    {},
]


def score(m: GPMap, data) -> dict:
    band = data.band
    mean, var = m.predict(band.xyz)
    out = {}
    s = ev.occupancy_scores(m.occupancy(band.xyz), band.occupied)
    out["own_plsc"] = {"auc": s.auc, "f1": s.f1, "brier": s.brier}
    out["alpha_beta"] = [m.occupancy_alpha, m.occupancy_beta]
    s = ev.occupancy_scores(plsc(mean, var, 1000.0, 0.0), band.occupied)
    out["alpha1000"] = {"auc": s.auc, "f1": s.f1, "brier": s.brier}
    u = ev.uncertainty_scores(mean, var, band.sd, unknown_variance=m.unknown_variance())
    out["coverage95"], out["nlpd"] = u.coverage95, u.nlpd
    mesh = m.mesh()
    s = ev.surface_scores(mesh.vertices, mesh.faces, data.vertices, data.faces)
    out["mesh_mm"] = {"mean": s.accuracy * 1e3, "median": s.accuracy_median * 1e3}
    out["F1mm"], out["F2mm"] = s.fscore[0.001], s.fscore[0.002]
    out["reach"] = reach(m, data)
    return out


def reach(m: GPMap, data) -> dict:
    """What bounds the mesh's recall: the reference surface within 2 / 5 mm of a hit point,
    and the recall at 1 / 2 mm of the mesh with no variance cut (every zero crossing)."""
    ref = ev.sample_surface(data.vertices, data.faces, 100_000, seed=1)
    hits = np.concatenate([scan.points for scan in data.scans])
    near = cKDTree(hits).query(ref)[0]
    uncut = m.mesh(variance_threshold=None)
    d = ev.point_mesh_distance(ref, uncut.vertices, uncut.faces)
    return {
        "ref_within_2mm_of_a_hit": float(np.mean(near < 0.002)),
        "ref_within_5mm_of_a_hit": float(np.mean(near < 0.005)),
        "recall_uncut": [float(np.mean(d < 0.001)), float(np.mean(d < 0.002))],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/stanford_bunny")
    ap.add_argument("--variants", default=None, help="JSON list of GPMap keyword dicts")
    ap.add_argument(
        "--trained",
        action="store_true",
        help="train from the map's own start (fit_hyperparameters) instead of the paper's values",
    )
    args = ap.parse_args(argv)
    data = prepare(BunnyConfig(data=args.data, out=""))
    variants = VARIANTS if args.variants is None else json.loads(args.variants)
    for kw in variants:
        if args.trained:
            scans = [(scan.points, scan.origins) for scan in data.scans]
            m = GPMap(0.002, 0.02, **kw).fit_hyperparameters(scans)
        else:
            m = GPMap(0.002, 0.02, hyperparameters=PAPER["hyperparameters"], **kw)
        t0 = time.perf_counter()
        for scan in data.scans:
            m.update(scan.points, scan.origins)
        seconds = time.perf_counter() - t0
        row = {"variant": kw, "trained": args.trained, "update_seconds": seconds}
        row.update(hyperparameters=m.hyperparameters, **score(m, data))
        print(json.dumps(row, default=float), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
