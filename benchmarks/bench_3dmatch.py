"""Real depth frames (3DMatch, issue 12 item 7): trained GP map vs Open3D TSDF, same voxel.

Usage::

    .venv/bin/python benchmarks/bench_3dmatch.py --data ../shared/data/3dmatch_seq01 \\
        --out 3dmatch_out.json [--sets 0,1,2 116,422] [--untrained]
        [--train sigma_f,ell_m,ell_s,noise_std] [--select-gradient]

For each frame set: the frames are read with :func:`gpmap3d.datasets.threedmatch.load_3dmatch`
and back-projected at a stride of 6 pixels (one hit in 36) for the GP map, which is built
as a new user would: ``GPMap(resolution=0.02, block_size=0.2, gap=0.02)`` with the
library's defaults, ``fit_hyperparameters`` on the frames' scans, ``update`` per frame and
``mesh()`` at the default variance threshold. The peer is Open3D's TSDF voxel-block grid
(:class:`gpmap3d.baselines.TSDFBaseline`) at the same 2 cm voxel on all pixels (truncation
4 voxels, every observed voxel meshed). Both meshes are scored against the frames' depth
points at a stride of 2 (the reference): accuracy (distance from each mesh vertex to the
nearest depth point: median, 90th percentile), completeness (distance from every 10th
reference point to the nearest vertex) and the F-score at 2 cm. Times are per frame:
``update`` for the GP map (training apart), Open3D's integration for the TSDF.

Frames 0-2 were used while choosing the training's bounds and prior; 116 and 422 (later
views of the same room, the data's frames 3 and 4) were kept aside, so the set 116, 422
is the held-out check, with the same defaults. ``--train`` names the hyperparameters
``fit_hyperparameters`` trains (default: its own default, the noise);
``--select-gradient`` then chooses G by held-out occupancy log-loss
(:mod:`gpmap3d.gradientselect`; its candidates and losses are in the JSON under
``training.gradient_selection``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import torch
from scipy.spatial import cKDTree

from gpmap3d import GPMap
from gpmap3d._machine import describe
from gpmap3d.baselines import TSDFBaseline
from gpmap3d.datasets import threedmatch as tm
from gpmap3d.kernels import Hyperparameters


def scores(vertices: np.ndarray, ref: np.ndarray, tol: float = 0.02) -> dict:
    """Accuracy, completeness (mm) and F-score at ``tol`` of mesh vertices against points."""
    if len(vertices) == 0:
        inf = float("inf")
        keys = (
            "accuracy_median_mm",
            "accuracy_p90_mm",
            "completeness_median_mm",
            "completeness_p90_mm",
        )
        return {
            "vertices": 0,
            **dict.fromkeys(keys, inf),
            "precision_2cm": 0.0,
            "recall_2cm": 0.0,
            "f_2cm": 0.0,
        }
    acc, _ = cKDTree(ref).query(vertices)
    comp, _ = cKDTree(vertices).query(ref[::10])
    p, r = float((acc < tol).mean()), float((comp < tol).mean())
    return {
        "vertices": len(vertices),
        "accuracy_median_mm": 1e3 * float(np.median(acc)),
        "accuracy_p90_mm": 1e3 * float(np.percentile(acc, 90)),
        "completeness_median_mm": 1e3 * float(np.median(comp)),
        "completeness_p90_mm": 1e3 * float(np.percentile(comp, 90)),
        "precision_2cm": p,
        "recall_2cm": r,
        "f_2cm": 2 * p * r / (p + r) if p + r else 0.0,
    }


def gp_run(frames, args, train: bool) -> dict:
    grid = dict(resolution=args.resolution, block_size=args.block, gap=args.gap)
    if args.fusion:
        grid["fusion"] = args.fusion
    m = GPMap(**grid)
    out: dict = {}
    scaled = Hyperparameters.for_grid(args.resolution, args.block, args.gap)
    if m.hyperparameters != scaled.to_dict():
        # Until GPMap's default hyperparameters are the scale-aware ones (issue 12), pass
        # them: the map's own defaults are then the bunny's, at 10x too small a scale.
        out["note"] = "GPMap's default hyperparameters are not Hyperparameters.for_grid; passed"
        m = GPMap(**grid, hyperparameters=scaled)
    if train:
        t0 = time.perf_counter()
        options = {"train": args.train.split(",")} if args.train else {}
        if args.select_gradient:
            options["select_gradient"] = True
        fit = m.fit_hyperparameters(frames, **options).hyperparameter_fit_
        out["training"] = {
            "seconds": time.perf_counter() - t0,
            "trained": fit.trained,
            "gradient": fit.gradient,
            "lml": fit.lml,
            "heldout_lml": fit.heldout_lml,
            "bounds": fit.bounds,
            "starts": fit.starts,
            "message": fit.message,
            "gradient_selection": fit.gradient_selection,
        }
    out["hyperparameters"] = m.hyperparameters
    seconds = [m.update(*f).last_update_.seconds for f in frames]
    t0 = time.perf_counter()
    mesh = m.mesh()
    out["mesh_seconds"] = time.perf_counter() - t0
    out["seconds_per_frame"] = seconds
    out["variance_threshold"] = m.surface_variance()
    out["mesh"] = mesh
    return out


def tsdf_run(folder, ids, args) -> dict:
    K = tm.read_intrinsics(f"{folder}/camera-intrinsics.txt")
    peer = TSDFBaseline(args.resolution)
    seconds = []
    for i in ids:
        stem = f"{folder}/seq-01/frame-{i:06d}"
        depth = tm.read_depth_png(f"{stem}.depth.png")
        seconds.append(peer.integrate(depth, K, tm.read_pose(f"{stem}.pose.txt")))
    t0 = time.perf_counter()
    mesh = peer.mesh()
    return {"seconds_per_frame": seconds, "mesh_seconds": time.perf_counter() - t0, "mesh": mesh}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/3dmatch_seq01")
    ap.add_argument("--out", default="3dmatch_out.json")
    ap.add_argument("--sets", nargs="+", default=["0,1,2", "116,422"])
    ap.add_argument("--train", default="", help="names to train, comma-separated")
    ap.add_argument(
        "--select-gradient",
        action="store_true",
        help="choose G by held-out occupancy log-loss (fit_hyperparameters' select_gradient)",
    )
    ap.add_argument("--fusion", default=None, help="GPMap's fusion rule (default: the map's)")
    ap.add_argument("--stride", type=int, default=6)
    ap.add_argument("--ref-stride", type=int, default=2)
    ap.add_argument("--resolution", type=float, default=0.02)
    ap.add_argument("--block", type=float, default=0.2)
    ap.add_argument("--gap", type=float, default=0.02)
    ap.add_argument("--untrained", action="store_true", help="also the default hyperparameters")
    args = ap.parse_args(argv)
    t_all = time.perf_counter()
    results: dict = {
        "config": vars(args),
        "machine": describe(),
        "threads": torch.get_num_threads(),
    }
    for spec in args.sets:
        ids = [int(i) for i in spec.split(",")]
        frames = tm.load_3dmatch(args.data, ids, stride=args.stride)
        ref = np.concatenate(
            [f.points for f in tm.load_3dmatch(args.data, ids, stride=args.ref_stride)]
        )
        row: dict = {
            "frames": ids,
            "gp_hits": [len(f.points) for f in frames],
            "ref_points": len(ref),
        }
        runs = {"tsdf": tsdf_run(args.data, ids, args), "gp_trained": gp_run(frames, args, True)}
        if args.untrained:
            runs["gp_default"] = gp_run(frames, args, False)
        for name, run in runs.items():
            run["scores"] = scores(run.pop("mesh").vertices, ref)
            row[name] = run
            s = run["scores"]
            print(
                f"frames {spec} {name:11s} vertices {s['vertices']:7d}  accuracy median "
                f"{s['accuracy_median_mm']:.1f} mm (90%: {s['accuracy_p90_mm']:.1f})  "
                f"completeness {s['completeness_median_mm']:.1f} mm "
                f"(90%: {s['completeness_p90_mm']:.1f})  F@2cm {s['f_2cm']:.3f}  "
                f"{np.mean(run['seconds_per_frame']):.2f} s/frame",
                flush=True,
            )
            if "hyperparameters" in run:
                print(
                    "    hyperparameters",
                    {k: float(f"{v:.4g}") for k, v in run["hyperparameters"].items()},
                )
        results[spec] = row
    results["seconds"] = time.perf_counter() - t_all
    with open(args.out, "w", encoding="utf-8") as fh:
        json.dump(results, fh, indent=1, default=float)
    print(f"wrote {args.out} ({results['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
