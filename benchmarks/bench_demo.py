"""Time the demo scene: GP map (cell / block updates) against OctoMap on the same scans.

Usage::

    .venv/bin/python benchmarks/bench_demo.py [--repeats 3] [--block] [--out results.json]

Every configuration maps the six demo scans (80 × 80 rays, 0.2 mm noise) at 2 mm cells
and 2 cm blocks, in one process, ``--repeats`` times; the table gives the median total
time, the ratio to OctoMap's insertion measured in the same run, and the mesh error
against the analytic scene.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from gpmap3d import GPMap
from gpmap3d._machine import describe
from gpmap3d.baselines import OctoMapBaseline
from gpmap3d.datasets import synthetic


def run_gp(scans, scene, **kw) -> dict:
    m = GPMap(**kw)
    t0 = time.perf_counter()
    stats = [m.update(p, o).last_update_ for p, o in scans]
    total = time.perf_counter() - t0
    v, _, _ = m.mesh()
    err = np.abs(scene.signed_distance(v))
    return {
        "seconds": total,
        "predict_seconds": sum(s.predict_seconds for s in stats),
        "update_seconds": sum(s.update_seconds for s in stats),
        "mesh_median_mm": 1e3 * float(np.median(err)),
        "mesh_max_mm": 1e3 * float(err.max()),
        "blocks": m.n_blocks,
    }


def run_octomap(scans) -> dict:
    om = OctoMapBaseline(0.002)
    return {"seconds": sum(om.update(p, o) for p, o in scans)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--block", action="store_true", help="also time update='block' (slow)")
    ap.add_argument("--out", help="write the figures as JSON")
    args = ap.parse_args(argv)
    scene = synthetic.demo_scene()
    scans = synthetic.demo_scans(scene)
    configs = {
        "OctoMap insert": lambda: run_octomap(scans),
        "GP cell, whole extended blocks (demo default)": lambda: run_gp(
            scans, scene, max_points_per_gp=None
        ),
        "GP cell, 100-point chunks (library default)": lambda: run_gp(scans, scene),
    }
    if args.block:
        configs["GP block, whole extended blocks"] = lambda: run_gp(
            scans, scene, max_points_per_gp=None, update="block"
        )
    runs: dict[str, list[dict]] = {k: [] for k in configs}
    for _ in range(args.repeats):
        for name, fn in configs.items():  # interleaved, so drift hits every config alike
            runs[name].append(fn())
    octo = statistics.median(r["seconds"] for r in runs["OctoMap insert"])
    rows = []
    print(
        f"| configuration | median s (of {args.repeats}) | runs | / OctoMap "
        "| mesh error median / max |"
    )
    print("|---|---|---|---|---|")
    for name, rs in runs.items():
        med = statistics.median(r["seconds"] for r in rs)
        err = (
            f"{rs[0]['mesh_median_mm']:.2f} / {rs[0]['mesh_max_mm']:.2f} mm"
            if "mesh_max_mm" in rs[0]
            else "–"
        )
        allr = ", ".join(f"{r['seconds']:.2f}" for r in rs)
        print(f"| {name} | {med:.2f} | {allr} | {med / octo:.1f}× | {err} |")
        rows.append(
            {"name": name, "median_seconds": med, "ratio_to_octomap": med / octo, "runs": rs}
        )
    print("\nmachine:", json.dumps(describe()))
    if args.out:
        Path(args.out).write_text(json.dumps({"machine": describe(), "results": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
