"""``gpmap3d demo``: map the built-in synthetic scene (:mod:`gpmap3d.experiments.demo`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..experiments.demo import run_demo
from ..gpmap import GPMap
from ..viewer import write_html
from .map import print_summary
from .options import (
    MAPPING_FILES,
    check_map_options,
    check_out,
    defaults,
    map_options,
    map_params,
    non_negative,
    positive_int,
)
from .progress import Status


def add_parser(sub) -> None:
    d = defaults(run_demo)
    p = sub.add_parser(
        "demo",
        help="map the built-in synthetic scene",
        description="Scan a built-in scene of analytic shapes by ray casting, map it "
        "scan by scan and write the mesh, occupancy grid, pictures and a summary.",
    )
    p.add_argument(
        "--scans",
        type=positive_int,
        default=d["n_scans"],
        help="number of scans (default %(default)s)",
    )
    p.add_argument(
        "--rays",
        type=positive_int,
        default=d["n_rays"],
        help="rays per axis per scan (default %(default)s)",
    )
    p.add_argument(
        "--noise",
        type=non_negative,
        default=d["noise_std"],
        help="range noise std, m (default %(default)s)",
    )
    map_options(p)


def run(args: argparse.Namespace) -> int:
    check_out(args.out, (*MAPPING_FILES, "map.html"))
    check_map_options(args)
    with Status("demo", enabled=not args.no_progress) as status:
        summary = run_demo(
            args.out,
            n_scans=args.scans,
            n_rays=args.rays,
            noise_std=args.noise,
            seed=args.seed,
            params=map_params(args),
            fit=args.fit,
            pictures=not args.no_pictures,
            config=vars(args),
            log=status.note,
            progress=status,
        )
    print_summary(summary, args.out)
    out = Path(args.out)
    print(f"viewer: {write_html(GPMap.load(out / 'map.gpmap'), out / 'map.html')}")
    err = summary["mesh_error_m"]
    print(
        "mesh distance to the true surface: median {:.2f} mm, 95% {:.2f} mm, max {:.2f} mm".format(
            *(1e3 * err[k] for k in ("median", "p95", "max"))
        )
    )
    return 0
