"""Where the bunny map's variance is honest: each new scan's hits under the map before it.

Usage::

    .venv/bin/python benchmarks/bench_prequential.py [--data ../shared/data/stanford_bunny]

The bunny protocol (bun000/090/180/270, seeded 10%, 2 mm cells, 2 cm blocks, the paper's
hyperparameters, the library's defaults otherwise). Before each scan after the first is
fused, the map predicts the signed distance at 2,000 of that scan's hits (true value 0:
held-out data the map has not seen) and reports z² = μ²/σ² on the observed ones (an
honest variance gives a mean z² of 1). Then it scores the 95% / 50% interval coverage
of the true signed distance on the observed band cells within 1 cm of the surface, raw
and with the variance scaled by the mean z² (a global recalibration). Last, the share of
100,000 samples of the reference surface within 1, 2, 3 and 5 mm of any scanned point (the
protocol's 10% and all points of the four scans): the ceiling of a mesh's recall that puts
surface only where a scan saw it.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from gpmap3d import GPMap
from gpmap3d import evaluation as ev
from gpmap3d.datasets.stanford import load_bunny
from gpmap3d.experiments.bunny.config import PAPER, BunnyConfig
from gpmap3d.experiments.bunny.prepare import prepare


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/stanford_bunny")
    ap.add_argument("--samples", type=int, default=2000)
    args = ap.parse_args(argv)
    data = prepare(BunnyConfig(data=args.data, out=""))
    m = GPMap(0.002, 0.02, hyperparameters=PAPER["hyperparameters"])
    rng = np.random.default_rng(0)
    z2 = []
    for i, scan in enumerate(data.scans):
        if i:
            n = min(args.samples, len(scan.points))
            hits = scan.points[rng.choice(len(scan.points), n, replace=False)]
            mu, var = m.predict(hits)
            seen = var < m.unknown_variance()
            z2.append(mu[seen] ** 2 / var[seen])
            row = {"scan": i, "observed_hits": int(seen.sum()), "mean_z2": float(np.mean(z2[-1]))}
            print(json.dumps(row | {"median_z2": float(np.median(z2[-1]))}), flush=True)
        m.update(scan.points, scan.origins)
    kappa = float(np.mean(np.concatenate(z2)))
    mean, var = m.predict(data.band.xyz)
    for name, k in (("raw", 1.0), ("scaled by mean z2", kappa)):
        u = ev.uncertainty_scores(
            mean, var * k, data.band.sd, unknown_variance=m.unknown_variance() * k
        )
        row = {"variance": name, "kappa": k, "coverage95": u.coverage95}
        print(json.dumps(row | {"coverage50": u.coverage50, "nlpd": u.nlpd}), flush=True)
    reference = trimesh.Trimesh(data.vertices, data.faces, process=False)
    samples, _ = trimesh.sample.sample_surface(reference, 100_000, seed=0)
    every = load_bunny(args.data, frac=1.0, seed=0)
    for name, scans in (("protocol points", data.scans), ("all scan points", every)):
        d, _ = cKDTree(np.concatenate([s.points for s in scans])).query(samples)
        share = {f"{t * 1e3:g} mm": float(np.mean(d <= t)) for t in (0.001, 0.002, 0.003, 0.005)}
        print(json.dumps({"surface_within": name, **share}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
