"""The la3dm benchmark (issue 7): GP map vs OctoMap on a 10 m world, local vs Dask.

Usage::

    .venv/bin/python benchmarks/bench_la3dm.py --data ../shared/data/la3dm --out la3dm_out \\
        [--world sim_structured] [--dask-workers 0]

Runs ``gpmap3d.experiments.la3dm.run_la3dm`` (the code behind ``gpmap3d la3dm``: the GP
map at the library's defaults against OctoMap on held-out rays, with coverage bounds of
the GP map's 95% intervals at the held-out hits) and prints the report.
"""

from __future__ import annotations

import argparse
import sys
import time

from gpmap3d.experiments.la3dm import LA3DMConfig, run_la3dm


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/la3dm")
    ap.add_argument("--out", default="la3dm_out")
    ap.add_argument("--world", default="sim_structured")
    ap.add_argument("--dask-workers", type=int, default=2, help="0: no Dask run")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    run_la3dm(
        LA3DMConfig(data=args.data, out=args.out, world=args.world, dask_workers=args.dask_workers),
        progress=lambda m: print(f"[{time.perf_counter() - t0:6.1f} s] {m}", flush=True),
    )
    print(open(f"{args.out}/report.md", encoding="utf-8").read())
    return 0


if __name__ == "__main__":
    sys.exit(main())
