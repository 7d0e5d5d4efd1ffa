"""``gpmap3d la3dm``: GP map vs OctoMap on the la3dm world (:mod:`gpmap3d.experiments.la3dm`)."""

from __future__ import annotations

import argparse

from ..experiments.la3dm import LA3DMConfig, run_la3dm
from .options import check_inputs, check_out, defaults, positive_int
from .progress import Status


def add_parser(sub) -> None:
    d = defaults(LA3DMConfig)
    p = sub.add_parser(
        "la3dm",
        help="the la3dm 10 m world: GP map vs OctoMap on held-out rays, local vs Dask",
        description="Map 8 of the 12 la3dm scans with a GP map (trained hyperparameters) "
        "and OctoMap at 0.1 m, score both on the rays of the held-out scans 1, 4, 7, 10, "
        "and time the GP map on a local 2-worker Dask cluster; write results.json, "
        "report.md and figures.",
    )
    p.add_argument("--data", required=True, help="the la3dm folder")
    p.add_argument("--out", required=True, help="output directory (created)")
    p.add_argument("--world", choices=("sim_structured", "sim_unstructured"), default=d["world"])
    p.add_argument(
        "--workers",
        type=positive_int,
        default=d["dask_workers"],
        help="Dask workers (default %(default)s)",
    )
    p.add_argument("--no-pictures", action="store_true")


def run(args: argparse.Namespace) -> int:
    check_out(args.out)
    check_inputs(args.data, option="--data", directory=True)
    cfg = LA3DMConfig(
        data=args.data,
        out=args.out,
        world=args.world,
        dask_workers=args.workers,
        pictures=not args.no_pictures,
    )
    with Status("la3dm", enabled=False) as status:  # a long run: timestamped lines
        r = run_la3dm(cfg, progress=status)
    for k, sc in r["scores"].items():
        print(f"{k:20s} AUC {sc['auc']:.3f} F1 {sc['f1']:.3f} Brier {sc['brier']:.3f}")
    t = r["totals"]
    print(
        f"time, 8 scans: OctoMap {t['octomap_seconds']:.2f} s, GP {t['gp_seconds']:.2f} s; "
        f"wrote results.json and report.md to {args.out}"
    )
    return 0
