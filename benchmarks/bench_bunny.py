"""The bunny experiment (issues 3 and 12) plus repeated timings for medians.

Usage::

    .venv/bin/python benchmarks/bench_bunny.py --data ../shared/data/stanford_bunny \\
        --out bunny_out [--repeats 3] [--no-block] [--no-whole-blocks] \\
        [--paper-hyperparameters]

First runs ``gpmap3d.experiments.run_bunny`` once (the same code as ``gpmap3d bunny``:
training, the GP maps at the library's defaults, OctoMap and Open3D Poisson, per-scan
metrics, figures, ``report.md``, ``results.json``). Then it repeats the timing of
OctoMap insertion and the default GP map over the four scans ``--repeats`` more times,
interleaved, with the run's hyperparameters, and prints the medians and the median
ratio, and the summary row of every map (the issue-12 table).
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
from gpmap3d.experiments.timing import time_gpmap, time_octomap


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-block", action="store_true")
    ap.add_argument("--no-whole-blocks", action="store_true")
    ap.add_argument("--paper-hyperparameters", action="store_true")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    cfg = BunnyConfig(
        data=args.data,
        out=args.out,
        block_update=not args.no_block,
        whole_blocks=not args.no_whole_blocks,
        train=not args.paper_hyperparameters,
    )
    r = run_bunny(
        cfg,
        progress=lambda msg: print(f"[{time.perf_counter() - t0:6.1f} s] {msg}", flush=True),
    )
    cfg = r["config"]
    scans = load_bunny(args.data, tuple(cfg["scans"]), frac=cfg["frac"], seed=cfg["seed"])
    octo, cell = [r["totals"]["octomap_seconds"]], [r["totals"]["gp_cell_seconds"]]
    kw = dict(
        resolution=cfg["resolution"],
        block_size=cfg["block_size"],
        hyperparameters=r["hyperparameters"],
        **cfg["map_options"],
    )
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
    for k, srf in f["surface"].items():
        o, u = f["occupancy"].get(k), f["uncertainty"].get(k)
        occ = f"AUC {o['auc']:.3f} F1 {o['f1']:.3f} Brier {o['brier']:.3f} " if o else ""
        unc = f" cov95 {u['coverage95']:.4f} NLPD {u['nlpd']:.2f}" if u else ""
        print(
            f"{k:24s} {occ}acc {srf['accuracy'] * 1e3:.2f} mm (median "
            f"{srf['accuracy_median'] * 1e3:.2f}) comp {srf['completeness'] * 1e3:.2f} mm "
            f"F@1 {srf['fscore']['1mm']:.3f} F@2 {srf['fscore']['2mm']:.3f}{unc}"
        )
    print("poisson:", json.dumps(r["poisson"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
