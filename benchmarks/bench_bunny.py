"""The bunny experiment (issue 3) plus repeated timings for medians.

Usage::

    .venv/bin/python benchmarks/bench_bunny.py --data ../shared/data/stanford_bunny \\
        --out bunny_out [--repeats 3]

First runs ``gpmap3d.experiments.run_bunny`` once (the same code as ``gpmap3d bunny``:
training, the three maps, per-scan metrics, figures, ``report.md``, ``results.json``).
Then it repeats the timing of OctoMap insertion and the GP map with cell updates over
the four scans ``--repeats`` more times, interleaved, with the trained hyperparameters,
and prints the medians and the median ratio.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

from gpmap3d.datasets.stanford import load_bunny
from gpmap3d.experiments import BunnyConfig, run_bunny
from gpmap3d.experiments.timing import map_kwargs, time_gpmap, time_octomap


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-block", action="store_true")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    r = run_bunny(
        BunnyConfig(data=args.data, out=args.out, block_update=not args.no_block),
        progress=lambda msg: print(f"[{time.perf_counter() - t0:6.1f} s] {msg}", flush=True),
    )
    cfg = r["config"]
    scans = load_bunny(args.data, tuple(cfg["scans"]), frac=cfg["frac"], seed=cfg["seed"])
    octo, cell = [r["totals"]["octomap_seconds"]], [r["totals"]["gp_cell_seconds"]]
    kw = map_kwargs(cfg, r["hyperparameters"])
    for _ in range(args.repeats):
        octo.append(time_octomap(scans, cfg["resolution"])["seconds"])
        cell.append(time_gpmap(scans, **kw)["seconds"])
    ratios = [c / o for c, o in zip(cell, octo, strict=True)]
    timing = {
        "octomap_seconds": octo,
        "gp_cell_seconds": cell,
        "ratio": ratios,
        "median_octomap_seconds": statistics.median(octo),
        "median_gp_cell_seconds": statistics.median(cell),
        "median_ratio": statistics.median(ratios),
    }
    Path(args.out, "timing_repeats.json").write_text(json.dumps(timing, indent=2))
    print(json.dumps(timing, indent=2))
    f = r["final"]
    for k, o in f["occupancy"].items():
        s = f["surface"][k]
        print(
            f"{k:9s} AUC {o['auc']:.3f} F1 {o['f1']:.3f} Brier {o['brier']:.3f} "
            f"acc {s['accuracy'] * 1e3:.2f} mm comp {s['completeness'] * 1e3:.2f} mm "
            f"F@1 {s['fscore']['1mm']:.3f} F@2 {s['fscore']['2mm']:.3f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
