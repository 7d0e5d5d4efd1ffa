"""``gpmap3d cluster``: cluster objects by shape (:mod:`gpmap3d.experiments.clustering`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..exceptions import InputError
from ..experiments.clustering import (
    ClusterConfig,
    benchmark_meshes,
    cluster_meshes,
    labels_for,
    object_mesh,
    read_labels,
)
from ..shape.features import DEFAULT_RADIUS, FEATURE_METHODS, NOISE_RADIUS
from .options import (
    bandwidth,
    check_inputs,
    check_out,
    defaults,
    fraction,
    natural,
    non_negative,
    positive,
    positive_int,
)
from .progress import Status


def add_parser(sub) -> None:
    d = defaults(ClusterConfig)
    p = sub.add_parser(
        "cluster",
        help="cluster objects by shape (GPIS meshes, curvature features, spectral clustering)",
        description="Reconstruct each object with GPIS (or read the files as meshes with "
        "--meshes), compute principal-curvature features, MMD distances and spectral "
        "clusters; write clusters.json, report.md and pictures.",
    )
    p.add_argument("files", nargs="*", help="object files (meshes or point clouds)")
    p.add_argument("--out", required=True)
    p.add_argument(
        "--clusters",
        type=positive_int,
        default=d["n_clusters"],
        help="number of clusters (default: eigengap)",
    )
    p.add_argument("--labels", help="CSV of 'file,label' rows, for scores")
    p.add_argument(
        "--meshes",
        action="store_true",
        help="use the files as meshes (no GPIS); with --benchmark: the generated meshes at "
        "random resolutions with noisy vertices",
    )
    p.add_argument(
        "--benchmark",
        type=positive_int,
        default=None,
        metavar="N",
        help="instead of files: N generated boxes, cylinders and ellipsoids each, scanned "
        "under random conditions (800-3000 points, 0.25-1%% noise, full or 1-3 views)",
    )
    p.add_argument(
        "--uniform-scans",
        action="store_true",
        help="benchmark: every object sampled all round at --points with --noise (the "
        "original benchmark)",
    )
    p.add_argument(
        "--no-viewpoints",
        action="store_true",
        help="fit clouds without their sensors' positions (the benchmark's partial views' "
        "cameras, a file's sensor origins)",
    )
    p.add_argument(
        "--noise",
        type=non_negative,
        default=defaults(benchmark_meshes)["noise_pct"],
        help="--uniform-scans: noise, %% of each object's diagonal (default %(default)s)",
    )
    p.add_argument(
        "--sample-noise",
        type=non_negative,
        default=d["sample_noise"],
        help="files through GPIS: Gaussian noise std added to the samples, input units "
        "(default %(default)s)",
    )
    p.add_argument(
        "--features",
        choices=FEATURE_METHODS,
        default=d["features"],
        help="curvature features: 'quadric' (default; quadric fits in a ball, independent "
        "of the triangulation) or 'vertex' (libigl per vertex, the thesis's)",
    )
    p.add_argument(
        "--radius",
        type=fraction,
        default=d["relative_radius"],
        help=f"curvature neighbourhood radius, fraction of each object's bounding-box "
        f"diagonal (default {DEFAULT_RADIUS} for quadric, 0.025 for vertex; through GPIS "
        f"at least {NOISE_RADIUS} x sqrt(noise / diagonal))",
    )
    p.add_argument(
        "--compression",
        type=positive,
        default=d["compression"],
        help="features enter the kernel as arcsinh(k / C), C in 1 / diagonal (default %(default)s)",
    )
    p.add_argument(
        "--raw-curvatures",
        action="store_true",
        help="no compression: the kernel sees the curvatures themselves",
    )
    p.add_argument(
        "--points",
        type=positive_int,
        default=d["n_points"],
        help="points per object (default %(default)s)",
    )
    p.add_argument(
        "--bandwidth",
        type=bandwidth,
        default=d["bandwidth"],
        help="feature kernel bandwidth, or 'median' (default; 1 is the thesis's exp(-G))",
    )
    p.add_argument("--seed", type=natural, default=d["seed"])
    p.add_argument("--no-pictures", action="store_true")
    p.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    cfg = ClusterConfig(
        n_clusters=args.clusters,
        bandwidth=args.bandwidth,
        n_points=args.points,
        sample_noise=args.sample_noise,
        features=args.features,
        relative_radius=args.radius,
        compression=None if args.raw_curvatures else args.compression,
        seed=args.seed,
        pictures=not args.no_pictures,
        viewpoints=not args.no_viewpoints,
    )
    if bool(args.files) == (args.benchmark is not None):
        raise InputError("give object files or --benchmark N (one of the two)")
    check_out(args.out)
    check_inputs(*args.files, option="object")
    check_inputs(args.labels, option="--labels")
    with Status("cluster", enabled=not args.no_progress) as status:
        if args.benchmark is not None:
            names, labels, meshes = benchmark_meshes(
                args.benchmark,
                cfg,
                realistic=not args.uniform_scans,
                as_mesh=args.meshes,
                noise_pct=args.noise,
                progress=status,
            )
        else:
            names = [Path(f).name for f in args.files]
            labels = labels_for(args.files, read_labels(args.labels)) if args.labels else None
            meshes = []
            for f in args.files:
                status(f"{'reading' if args.meshes else 'GPIS of'} {Path(f).name}")
                meshes.append(object_mesh(f, as_mesh=args.meshes, cfg=cfg))
        r = cluster_meshes(names, meshes, args.out, cfg, labels=labels, progress=status)
    print(f"{len(names)} objects in {r['n_clusters']} clusters:")
    for n in names:
        print(
            f"  {n:24s} cluster {r['assignments'][n]}"
            + (f"  (label {r['labels'][n]})" if "labels" in r else "")
        )
    if "scores" in r:
        s = r["scores"]
        print(f"ARI {s['ari']:.3f}, NMI {s['nmi']:.3f}, purity {s['purity']:.3f}")
    print(f"wrote clusters.json, report.md and figures to {args.out}")
    return 0
