"""``gpmap3d bunny``: Kim & Kim (2014) Sec. 7 on the Stanford Bunny (:mod:`gpmap3d.experiments`)."""

from __future__ import annotations

import argparse

from ..experiments import BunnyConfig, run_bunny
from .options import cap, check_inputs, check_out, defaults, fraction, natural
from .progress import Status


def add_parser(sub) -> None:
    d = defaults(BunnyConfig)
    p = sub.add_parser(
        "bunny",
        help="reproduce Kim & Kim (2014) Sec. 7 on the Stanford Bunny against OctoMap",
        description="Map the real Stanford Bunny scans with GP maps (cell and block updates) "
        "and OctoMap in the same run; score them against the zippered mesh after every scan; "
        "write results.json, report.md and figures.",
    )
    p.add_argument("--data", required=True, help="the stanford_bunny folder")
    p.add_argument("--out", required=True, help="output directory (created)")
    p.add_argument(
        "--frac", type=fraction, default=d["frac"], help="subsample per scan (default %(default)s)"
    )
    p.add_argument("--seed", type=natural, default=d["seed"])
    p.add_argument(
        "--scans", nargs="+", default=None, help="scan names (default: the paper's four)"
    )
    p.add_argument(
        "--max-points-per-gp",
        type=cap,
        default=argparse.SUPPRESS,
        help="chunk cap of the GP maps, or 'none' (default: the library's)",
    )
    p.add_argument(
        "--paper-hyperparameters",
        action="store_true",
        help="use the paper's hyperparameters instead of training",
    )
    p.add_argument("--no-block", action="store_true", help="skip the (slow) block-update map")
    p.add_argument(
        "--no-whole-blocks", action="store_true", help="skip the cell-update map without chunking"
    )
    p.add_argument("--no-pictures", action="store_true")
    p.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    check_out(args.out)
    check_inputs(args.data, option="--data", directory=True)
    cfg = BunnyConfig(
        data=args.data,
        out=args.out,
        frac=args.frac,
        seed=args.seed,
        map_options=(
            {"max_points_per_gp": args.max_points_per_gp} if "max_points_per_gp" in args else {}
        ),
        train=not args.paper_hyperparameters,
        block_update=not args.no_block,
        whole_blocks=not args.no_whole_blocks,
        pictures=not args.no_pictures,
    )
    if args.scans:
        cfg.scans = tuple(args.scans)
    with Status("bunny", enabled=not args.no_progress) as status:
        r = run_bunny(cfg, status)
    f = r["final"]
    print(f"after {len(r['per_scan'])} scans (band of {r['band']['cells']} cells):")
    for k, o in f["occupancy"].items():
        s = f["surface"][k]
        print(
            f"  {k:9s} AUC {o['auc']:.3f}  F1 {o['f1']:.3f}  Brier {o['brier']:.3f}  "
            f"mesh accuracy {s['accuracy'] * 1e3:.2f} mm  F@2mm {s['fscore']['2mm']:.3f}"
        )
    t = r["totals"]
    print(
        f"time: OctoMap {t['octomap_seconds']:.2f} s, GP cell {t['gp_cell_seconds']:.2f} s "
        f"({t['gp_cell_over_octomap']:.1f}x)"
        + (f", GP block {t['gp_block_seconds']:.1f} s" if "gp_block_seconds" in t else "")
    )
    print(f"wrote results.json, report.md and figures to {args.out}")
    return 0
