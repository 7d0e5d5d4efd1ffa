"""``gpmap3d study``: the thesis's GPIS comparisons on one object (:mod:`~gpmap3d.experiments`)."""

from __future__ import annotations

import argparse

from ..exceptions import InputError
from ..experiments.gpis_study import StudyConfig, run_study
from .options import (
    check_object_options,
    defaults,
    non_negative,
    object_options,
    positive_int,
    read_object,
)
from .progress import Status


def add_parser(sub) -> None:
    d = defaults(StudyConfig)
    p = sub.add_parser(
        "study",
        help="the thesis's comparisons on one object (kernels, sparse/full, inducing, noise, gaps)",
        description="Kernels (SE / Matérn 5/2 / thin-plate), sparse vs full GP, the number of "
        "inducing variables, robustness to noise and to a removed side, on one object with a "
        "reference mesh; writes study.md, study.json and plots.",
    )
    object_options(p)
    p.add_argument("--inducing", type=positive_int, nargs="+", default=list(d["inducing"]))
    p.add_argument(
        "--noise",
        type=non_negative,
        nargs="+",
        default=list(d["noise_pct"]),
        help="noise levels, %% of the diagonal",
    )


def run(args: argparse.Namespace) -> int:
    check_object_options(args)
    obj = read_object(args)
    if obj.reference is None:
        raise InputError("a study needs a reference mesh: give a mesh file or --reference MESH")
    cfg = StudyConfig(
        inducing=tuple(args.inducing),
        noise_pct=tuple(args.noise),
        use_normals=args.normals,
        seed=args.seed,
        pictures=not args.no_pictures,
    )
    with Status(f"study {obj.name}", enabled=not args.no_progress) as status:
        r = run_study(obj, args.out, cfg, progress=status)
    for k in r["kernels"]:
        print(
            f"  {k['kernel']:9s} Chamfer-L1 {k['chamfer_pct']:.2f}% of diagonal, "
            f"{k['seconds']:.1f} s"
        )
    inc = r["incomplete"]
    print(f"  removed side: variance {inc['variance_ratio']:.1f}x higher than on the observed side")
    print(f"study took {r['seconds']:.0f} s; wrote study.md, study.json and figures to {args.out}")
    return 0
