"""``gpmap3d reconstruct``: one object's GP implicit surface (:class:`gpmap3d.gpis.GPIS`)."""

from __future__ import annotations

import argparse

from ..experiments.gpis_study import write_reconstruction
from ..gpis import GPIS
from ..gpis.objects import add_noise
from .options import (
    check_object_options,
    defaults,
    non_negative,
    object_options,
    positive,
    positive_int,
    read_object,
)


def add_parser(sub) -> None:
    d = defaults(GPIS)
    p = sub.add_parser(
        "reconstruct",
        help="reconstruct one object with a GP implicit surface (exact GP or SGPR)",
        description="Fit a GPIS to an object (a point cloud, or points sampled from a mesh) "
        "and write its mesh (PLY with a variance property), a PNG, the grid (NPZ) and a summary.",
    )
    object_options(p)
    p.add_argument("--model", choices=("sgpr", "exact"), default=d["model"])
    p.add_argument("--kernel", choices=("matern52", "se", "thinplate"), default=d["kernel"])
    p.add_argument(
        "--inducing",
        type=positive_int,
        default=d["num_inducing"],
        help="inducing variables (default: min(1000, a third of the points))",
    )
    p.add_argument("--inducing-init", choices=("kmeans", "fps"), default=d["inducing_init"])
    p.add_argument("--optimize-inducing", action="store_true", help="optimise the inducing inputs")
    p.add_argument(
        "--topology", default=d["topology"], help="topology points (default %(default)s)"
    )
    p.add_argument(
        "--resolution",
        type=positive,
        default=None,
        help="grid cell in the object's units (default: 1/64 of its longest side)",
    )
    p.add_argument(
        "--noise",
        type=non_negative,
        default=0.0,
        help="add Gaussian noise, %% of the bounding-box diagonal (default 0)",
    )
    view = p.add_mutually_exclusive_group()
    view.add_argument(
        "--viewpoint",
        type=float,
        nargs=3,
        metavar=("X", "Y", "Z"),
        help="the sensor's position, in the object's units: the estimated normals face it "
        "(default: the sensor origins the point cloud file gives, e.g. a PCD VIEWPOINT)",
    )
    view.add_argument(
        "--no-viewpoints",
        action="store_true",
        help="ignore the file's sensor origins (normals oriented by guessed viewpoints)",
    )


def run(args: argparse.Namespace) -> int:
    check_object_options(args)
    obj = read_object(args)
    if args.noise:
        obj.points = add_noise(obj.points, args.noise / 100 * obj.diagonal, seed=args.seed)
    g = GPIS(
        kernel=args.kernel,
        model=args.model,
        num_inducing=args.inducing,
        inducing_init=args.inducing_init,
        optimize_inducing=args.optimize_inducing,
        topology=args.topology,
        seed=args.seed,
    )
    print(
        f"fitting {args.model} ({args.kernel}) to {len(obj.points)} points of {obj.name} ...",
        flush=True,
    )
    viewpoints = None
    if not (args.normals or args.no_viewpoints):
        viewpoints = obj.viewpoints if args.viewpoint is None else args.viewpoint
    if viewpoints is not None:
        print("normals oriented towards the sensor's position", flush=True)
    g.fit(obj.points, normals=obj.normals if args.normals else None, viewpoints=viewpoints)
    s = write_reconstruction(
        g,
        obj,
        args.out,
        resolution=args.resolution,
        pictures=not args.no_pictures,
        config=vars(args),
    )
    print(
        f"fit {s['fit_seconds']:.1f} s ({s['iterations']} iterations), "
        f"mesh {s['mesh_seconds']:.1f} s, {s['faces']} faces"
    )
    if "chamfer_l1" in s:
        print(
            f"against the reference: accuracy {s['accuracy_pct']:.2f}%, completeness "
            f"{s['completeness_pct']:.2f}%, Chamfer-L1 {s['chamfer_pct']:.2f}% of the diagonal, "
            f"F@1% {s['fscore_1pct']:.3f}"
        )
    print(f"wrote {', '.join(s['files'])} to {args.out}")
    return 0
