"""The ``gpmap3d`` command.

Examples
--------
::

    gpmap3d demo --out demo_out
    gpmap3d map scan0.ply scan1.ply --origin 0 0 1.3 --out my_map
    gpmap3d map --sequence scans.yaml --resolution 0.05 --block-size 0.5 --fit --out my_map
    gpmap3d bunny --data ../shared/data/stanford_bunny --out bunny_out
    gpmap3d config
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence

from ._version import __version__

__all__ = ["main"]

EPILOG = """examples:
  gpmap3d demo --out demo_out
  gpmap3d map scan0.ply scan1.ply --origin 0 0 1.3 --out my_map
  gpmap3d map --sequence scans.yaml --resolution 0.05 --block-size 0.5 --fit --out my_map
  gpmap3d bunny --data ../shared/data/stanford_bunny --out bunny_out
  gpmap3d reconstruct duck.obj --model sgpr --kernel matern52 --inducing 300 --out duck_out
  gpmap3d study duck.obj --out duck_study
  gpmap3d cluster a.obj b.obj c.obj --clusters 3 --labels labels.csv --out clusters
"""


def _bandwidth(value: str):
    if value == "median":
        return value
    try:
        return float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or 'median', got {value!r}") from None


def _cap(value: str):
    if value.lower() == "none":
        return None
    try:
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer or 'none', got {value!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError("must be at least 1")
    return n


def _map_options(
    p: argparse.ArgumentParser, *, resolution: float, block_size: float, cap: int | None = 100
) -> None:
    g = p.add_argument_group("map parameters")
    g.add_argument(
        "--resolution",
        type=float,
        default=resolution,
        help="cell edge, metres (default %(default)s)",
    )
    g.add_argument(
        "--block-size",
        type=float,
        default=block_size,
        help="block edge, metres, a multiple of the resolution (default %(default)s)",
    )
    g.add_argument("--kernel", default="matern32*sparse", help="kernel spec (default %(default)s)")
    g.add_argument("--sigma-f", type=float, default=0.1078, help="signal std (default %(default)s)")
    g.add_argument(
        "--ell-m", type=float, default=0.05894, help="Matérn length-scale, m (default %(default)s)"
    )
    g.add_argument(
        "--ell-s",
        type=float,
        default=0.06704,
        help="sparse-kernel support, m (default %(default)s)",
    )
    g.add_argument(
        "--noise-std", type=float, default=2.616e-4, help="noise std, m (default %(default)s)"
    )
    g.add_argument(
        "--gap",
        type=float,
        default=0.001,
        help="hit-to-empty-point distance, m (default %(default)s)",
    )
    g.add_argument(
        "--max-points-per-gp",
        type=_cap,
        default=cap,
        help="largest local GP, or 'none' (default %(default)s)",
    )
    g.add_argument(
        "--update",
        choices=("cell", "block"),
        default="cell",
        help="BCM update (default %(default)s)",
    )
    g.add_argument("--seed", type=int, default=0, help="random seed (default %(default)s)")
    g.add_argument("--device", default="cpu", help="torch device (default %(default)s)")
    g.add_argument("--dtype", choices=("float64", "float32"), default="float64")
    g.add_argument(
        "--fit", action="store_true", help="train the hyperparameters on the scans first"
    )
    o = p.add_argument_group("output")
    o.add_argument("--out", required=True, help="output directory (created)")
    o.add_argument("--no-progress", action="store_true", help="no progress bar")
    o.add_argument("--no-pictures", action="store_true", help="skip the PNG pictures")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gpmap3d",
        description="Gaussian-process 3-D maps from range scans: occupancy, mesh and variance.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"gpmap3d {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser(
        "demo",
        help="map the built-in synthetic scene",
        description="Scan a built-in scene of analytic shapes by ray casting, map it "
        "scan by scan and write the mesh, occupancy grid, pictures and a summary.",
    )
    demo.add_argument("--scans", type=int, default=6, help="number of scans (default %(default)s)")
    demo.add_argument(
        "--rays", type=int, default=80, help="rays per axis per scan (default %(default)s)"
    )
    demo.add_argument(
        "--noise", type=float, default=2e-4, help="range noise std, m (default %(default)s)"
    )
    # The demo maps whole extended blocks: on this scene random 100-point chunks fused by
    # the BCM leave ghost surfaces in free space at the same cost (see README).
    _map_options(demo, resolution=0.002, block_size=0.02, cap=None)
    mp = sub.add_parser(
        "map",
        help="map scan files",
        description="Build a map from scan files (PLY/PCD/XYZ/NPY) or a sequence file.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    mp.add_argument("files", nargs="*", help="scan files, mapped in the order given")
    mp.add_argument("--sequence", help="JSON/YAML sequence file listing scans and origins")
    mp.add_argument(
        "--resume",
        metavar="MAP",
        help="continue a saved map (.gpmap) with these scans; its parameters are kept and "
        "the map options below are ignored",
    )
    mp.add_argument(
        "--origin",
        type=float,
        nargs=3,
        metavar=("X", "Y", "Z"),
        help="sensor origin of every scan file (else taken from the files)",
    )
    _map_options(mp, resolution=0.002, block_size=0.02)
    mp.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the local GPs on a Dask cluster, e.g. tcp://HOST:8786",
    )
    la = sub.add_parser(
        "la3dm",
        help="the la3dm 10 m world: GP map vs OctoMap on held-out rays, local vs Dask",
        description="Map 8 of the 12 la3dm scans with a GP map (trained hyperparameters) "
        "and OctoMap at 0.1 m, score both on the rays of the held-out scans 1, 4, 7, 10, "
        "and time the GP map on a local 2-worker Dask cluster; write results.json, "
        "report.md and figures.",
    )
    la.add_argument("--data", required=True, help="the la3dm folder")
    la.add_argument("--out", required=True, help="output directory (created)")
    la.add_argument(
        "--world", choices=("sim_structured", "sim_unstructured"), default="sim_structured"
    )
    la.add_argument("--workers", type=int, default=2, help="Dask workers (default %(default)s)")
    la.add_argument("--no-pictures", action="store_true")
    bn = sub.add_parser(
        "bunny",
        help="reproduce Kim & Kim (2014) Sec. 7 on the Stanford Bunny against OctoMap",
        description="Map the real Stanford Bunny scans with GP maps (cell and block updates) "
        "and OctoMap in the same run; score them against the zippered mesh after every scan; "
        "write results.json, report.md and figures.",
    )
    bn.add_argument("--data", required=True, help="the stanford_bunny folder")
    bn.add_argument("--out", required=True, help="output directory (created)")
    bn.add_argument(
        "--frac", type=float, default=0.1, help="subsample per scan (default %(default)s)"
    )
    bn.add_argument("--seed", type=int, default=0)
    bn.add_argument(
        "--scans", nargs="+", default=None, help="scan names (default: the paper's four)"
    )
    bn.add_argument("--max-points-per-gp", type=_cap, default=100)
    bn.add_argument(
        "--paper-hyperparameters",
        action="store_true",
        help="use the paper's hyperparameters instead of training",
    )
    bn.add_argument("--no-block", action="store_true", help="skip the (slow) block-update map")
    bn.add_argument(
        "--no-whole-blocks", action="store_true", help="skip the cell-update map without chunking"
    )
    bn.add_argument("--no-pictures", action="store_true")
    bn.add_argument("--no-progress", action="store_true")
    rc = sub.add_parser(
        "reconstruct",
        help="reconstruct one object with a GP implicit surface (exact GP or SGPR)",
        description="Fit a GPIS to an object (a point cloud, or points sampled from a mesh) "
        "and write its mesh (PLY with a variance property), a PNG, the grid (NPZ) and a summary.",
    )
    _object_options(rc)
    rc.add_argument("--model", choices=("sgpr", "exact"), default="sgpr")
    rc.add_argument("--kernel", choices=("matern52", "se", "thinplate"), default="matern52")
    rc.add_argument(
        "--inducing", type=int, default=300, help="inducing variables (default %(default)s)"
    )
    rc.add_argument("--inducing-init", choices=("kmeans", "fps"), default="kmeans")
    rc.add_argument("--optimize-inducing", action="store_true", help="optimise the inducing inputs")
    rc.add_argument("--topology", default="auto", help="topology points (default %(default)s)")
    rc.add_argument(
        "--resolution",
        type=float,
        default=None,
        help="grid cell in the object's units (default: 1/64 of its longest side)",
    )
    rc.add_argument(
        "--noise",
        type=float,
        default=0.0,
        help="add Gaussian noise, %% of the bounding-box diagonal (default 0)",
    )
    st = sub.add_parser(
        "study",
        help="the thesis's comparisons on one object (kernels, sparse/full, inducing, noise, gaps)",
        description="Kernels (SE / Matérn 5/2 / thin-plate), sparse vs full GP, the number of "
        "inducing variables, robustness to noise and to a removed side, on one object with a "
        "reference mesh; writes study.md, study.json and plots.",
    )
    _object_options(st)
    st.add_argument("--inducing", type=int, nargs="+", default=[25, 50, 100, 200, 400, 800])
    st.add_argument(
        "--noise",
        type=float,
        nargs="+",
        default=[0.0, 0.5, 1.0, 2.0],
        help="noise levels, %% of the diagonal",
    )
    cl = sub.add_parser(
        "cluster",
        help="cluster objects by shape (GPIS meshes, curvature features, spectral clustering)",
        description="Reconstruct each object with GPIS (or read the files as meshes with "
        "--meshes), compute principal-curvature features, MMD distances and spectral "
        "clusters; write clusters.json, report.md and pictures.",
    )
    cl.add_argument("files", nargs="*", help="object files (meshes or point clouds)")
    cl.add_argument("--out", required=True)
    cl.add_argument(
        "--clusters", type=int, default=None, help="number of clusters (default: eigengap)"
    )
    cl.add_argument("--labels", help="CSV of 'file,label' rows, for scores")
    cl.add_argument("--meshes", action="store_true", help="use the files as meshes (no GPIS)")
    cl.add_argument(
        "--benchmark",
        type=int,
        default=None,
        metavar="N",
        help="instead of files: N generated boxes, cylinders and ellipsoids each",
    )
    cl.add_argument(
        "--noise",
        type=float,
        default=0.5,
        help="benchmark: noise, %% of each object's diagonal (default %(default)s)",
    )
    cl.add_argument(
        "--points", type=int, default=1500, help="points per object (default %(default)s)"
    )
    cl.add_argument(
        "--bandwidth",
        type=_bandwidth,
        default="median",
        help="feature kernel bandwidth, or 'median' (default; 1 is the thesis's exp(-G))",
    )
    cl.add_argument("--seed", type=int, default=0)
    cl.add_argument("--no-pictures", action="store_true")
    cl.add_argument("--no-progress", action="store_true")
    ex = sub.add_parser(
        "export",
        help="export a saved map (map.gpmap) to OctoMap, a mesh or a cell cloud",
        description="Read a map written by `gpmap3d map`/`demo` (OUT/map.gpmap) or "
        "GPMap.save and export it.",
    )
    ex.add_argument("map", help="a .gpmap file")
    ex.add_argument("--octomap", help="OctoMap file: .ot (probabilities) or .bt (binary)")
    ex.add_argument("--mesh", help="mesh file: .ply (with variance) or .obj (colour only)")
    ex.add_argument("--cells", help="occupied cells as a point cloud: .ply or .pcd")
    ex.add_argument(
        "--all-cells",
        action="store_true",
        help="--cells writes every known cell, not only occupied",
    )
    sub.add_parser("config", help="print the default map parameters and numerical settings as JSON")
    return parser


def _object_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "object", help="mesh (OBJ/OFF/STL/PLY with faces) or point cloud (PLY/PCD/XYZ/NPY)"
    )
    p.add_argument("--out", required=True, help="output directory (created)")
    p.add_argument(
        "--points", type=int, default=2000, help="points sampled from a mesh (default %(default)s)"
    )
    p.add_argument("--reference", help="ground-truth mesh (default: the input, if it is a mesh)")
    p.add_argument(
        "--normals",
        action="store_true",
        help="use the mesh's normals (default: estimate them from the points)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-pictures", action="store_true")
    p.add_argument("--no-progress", action="store_true")


def _build_map(args):
    from .gpmap import GPMap

    return GPMap(
        resolution=args.resolution,
        block_size=args.block_size,
        kernel=args.kernel,
        hyperparameters=dict(
            sigma_f=args.sigma_f, ell_m=args.ell_m, ell_s=args.ell_s, noise_std=args.noise_std
        ),
        gap=args.gap,
        max_points_per_gp=args.max_points_per_gp,
        update=args.update,
        seed=args.seed,
        device=args.device,
        dtype=args.dtype,
        executor=getattr(args, "scheduler", None),
    )


def _run(args, scans, extra_config: dict) -> dict:
    from tqdm import tqdm

    from .outputs import write_map_outputs

    if getattr(args, "resume", None):
        from .gpmap import GPMap

        m = GPMap.load(args.resume, device=args.device, executor=args.scheduler)
        print(f"resuming {args.resume}: {m.n_updates} scans, {m.n_blocks} blocks")
    else:
        m = _build_map(args)
    config = {k: v for k, v in vars(args).items() if k not in ("func",)}
    config.update(extra_config)
    if args.fit:
        t0 = time.perf_counter()
        fit = m.fit_hyperparameters(scans).hyperparameter_fit_
        print(
            f"trained hyperparameters in {time.perf_counter() - t0:.1f} s: "
            + ", ".join(f"{k}={v:.4g}" for k, v in fit.hyperparameters.items())
        )
    stats = []
    bar = tqdm(scans, desc="mapping", unit="scan", disable=args.no_progress)
    for points, origin in bar:
        s = m.update(points, origin).last_update_
        stats.append(s)
        bar.set_postfix(blocks=m.n_blocks, last=f"{s.seconds:.2f}s")
    bar.close()
    summary = write_map_outputs(m, args.out, stats, config=config, pictures=not args.no_pictures)
    print(
        f"{summary['scans']} scans, {summary['blocks']} blocks, {summary['cells']} cells, "
        f"{summary['occupied_cells']} occupied"
    )
    print(
        "seconds per scan: "
        + " ".join(f"{t:.2f}" for t in summary["seconds_per_scan"])
        + f"  (total {summary['total_seconds']:.2f} s)"
    )
    print(f"mesh: {summary['mesh_vertices']} vertices, {summary['mesh_faces']} faces")
    print(f"wrote {', '.join(summary['files'])} to {args.out}")
    return summary


def _demo(args) -> int:
    import numpy as np

    from .datasets import synthetic
    from .io import write_json
    from .io.points import read_points

    scene = synthetic.demo_scene()
    scans = synthetic.demo_scans(
        scene,
        n_scans=args.scans,
        n_rays=(args.rays, args.rays),
        noise_std=args.noise,
        seed=args.seed,
    )
    summary = _run(args, scans, {"scene": "built-in demo scene (sphere, box, cylinder)"})
    # The scene is analytic, so the mesh can be checked against the true surface.
    verts = (
        read_points(f"{args.out}/mesh.ply").points if summary["mesh_vertices"] else np.zeros((0, 3))
    )
    err = np.abs(scene.signed_distance(verts)) if len(verts) else np.zeros(1)
    summary["mesh_error_m"] = {
        "median": float(np.median(err)),
        "p95": float(np.percentile(err, 95)),
        "max": float(err.max()),
    }
    write_json(f"{args.out}/summary.json", summary)
    print(
        "mesh distance to the true surface: median {:.2f} mm, 95% {:.2f} mm, max {:.2f} mm".format(
            *(1e3 * summary["mesh_error_m"][k] for k in ("median", "p95", "max"))
        )
    )
    return 0


def _map(args) -> int:
    from .exceptions import InputError
    from .io import read_sequence
    from .io.sequence import load_scan

    if bool(args.files) == bool(args.sequence):
        raise InputError("give scan files or --sequence FILE (one of the two)")
    if args.sequence:
        scans = read_sequence(args.sequence)
    else:
        scans = [load_scan(f, args.origin) for f in args.files]
    _run(args, scans, {"inputs": args.files or [args.sequence]})
    return 0


def _la3dm(args) -> int:
    from .experiments.la3dm import LA3DMConfig, run_la3dm

    t0 = time.perf_counter()
    r = run_la3dm(
        LA3DMConfig(
            data=args.data,
            out=args.out,
            world=args.world,
            dask_workers=args.workers,
            pictures=not args.no_pictures,
        ),
        progress=lambda msg: print(f"[{time.perf_counter() - t0:6.1f} s] {msg}", flush=True),
    )
    for k, sc in r["scores"].items():
        print(f"{k:20s} AUC {sc['auc']:.3f} F1 {sc['f1']:.3f} Brier {sc['brier']:.3f}")
    t = r["totals"]
    print(
        f"time, 8 scans: OctoMap {t['octomap_seconds']:.2f} s, GP {t['gp_seconds']:.2f} s; "
        f"wrote results.json and report.md to {args.out}"
    )
    return 0


def _bunny(args) -> int:
    from tqdm import tqdm

    from .experiments import BunnyConfig, run_bunny

    cfg = BunnyConfig(
        data=args.data,
        out=args.out,
        frac=args.frac,
        seed=args.seed,
        max_points_per_gp=args.max_points_per_gp,
        train=not args.paper_hyperparameters,
        block_update=not args.no_block,
        whole_blocks=not args.no_whole_blocks,
        pictures=not args.no_pictures,
    )
    if args.scans:
        cfg.scans = tuple(args.scans)
    bar = tqdm(desc="bunny", bar_format="{desc}: {elapsed} {postfix}", disable=args.no_progress)
    t0 = time.perf_counter()

    def progress(msg: str) -> None:
        bar.set_postfix_str(msg)
        if args.no_progress:
            print(f"[{time.perf_counter() - t0:6.1f} s] {msg}", flush=True)

    r = run_bunny(cfg, progress)
    bar.close()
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


def _load_object(args):
    from .gpis.objects import load_object

    return load_object(args.object, n_points=args.points, seed=args.seed, reference=args.reference)


def _reconstruct(args) -> int:
    from .experiments.gpis_study import write_reconstruction
    from .gpis import GPIS
    from .gpis.objects import add_noise

    obj = _load_object(args)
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
    g.fit(obj.points, normals=obj.normals if args.normals else None)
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


def _study(args) -> int:
    from tqdm import tqdm

    from .exceptions import InputError
    from .experiments.gpis_study import StudyConfig, run_study

    obj = _load_object(args)
    if obj.reference is None:
        raise InputError("a study needs a reference mesh: give a mesh file or --reference MESH")
    cfg = StudyConfig(
        inducing=tuple(args.inducing),
        noise_pct=tuple(args.noise),
        use_normals=args.normals,
        seed=args.seed,
        pictures=not args.no_pictures,
    )
    bar = tqdm(
        desc=f"study {obj.name}", bar_format="{desc}: {elapsed} {postfix}", disable=args.no_progress
    )
    t0 = time.perf_counter()

    def progress(msg: str) -> None:
        bar.set_postfix_str(msg)
        if args.no_progress:
            print(f"[{time.perf_counter() - t0:6.1f} s] {msg}", flush=True)

    r = run_study(obj, args.out, cfg, progress=progress)
    bar.close()
    for k in r["kernels"]:
        print(
            f"  {k['kernel']:9s} Chamfer-L1 {k['chamfer_pct']:.2f}% of diagonal, "
            f"{k['seconds']:.1f} s"
        )
    inc = r["incomplete"]
    print(f"  removed side: variance {inc['variance_ratio']:.1f}x higher than on the observed side")
    print(f"study took {r['seconds']:.0f} s; wrote study.md, study.json and figures to {args.out}")
    return 0


def _cluster(args) -> int:
    from pathlib import Path

    from tqdm import tqdm

    from .exceptions import InputError
    from .experiments.clustering import (
        ClusterConfig,
        cluster_meshes,
        labels_for,
        object_mesh,
        read_labels,
    )

    cfg = ClusterConfig(
        n_clusters=args.clusters,
        bandwidth=args.bandwidth,
        n_points=args.points,
        seed=args.seed,
        pictures=not args.no_pictures,
    )
    if bool(args.files) == (args.benchmark is not None):
        raise InputError("give object files or --benchmark N (one of the two)")
    bar = tqdm(desc="cluster", bar_format="{desc}: {elapsed} {postfix}", disable=args.no_progress)
    t0 = time.perf_counter()

    def progress(msg: str) -> None:
        bar.set_postfix_str(msg)
        if args.no_progress:
            print(f"[{time.perf_counter() - t0:6.1f} s] {msg}", flush=True)

    if args.benchmark is not None:
        import numpy as np

        from .datasets.shapes import benchmark_objects
        from .gpis import GPIS
        from .gpis.objects import add_noise

        names, labels, meshes = [], [], []
        for name, cls, mesh in benchmark_objects(args.benchmark, seed=args.seed):
            progress(f"GPIS of {name}")
            import trimesh

            pts, _ = trimesh.sample.sample_surface(mesh, args.points, seed=args.seed)
            pts = add_noise(pts, args.noise / 100 * float(np.linalg.norm(mesh.extents)), args.seed)
            v, f, _ = GPIS(num_inducing=cfg.num_inducing, seed=args.seed).fit(pts).mesh()
            names.append(name)
            labels.append(cls)
            meshes.append((v, f))
    else:
        names = [Path(f).name for f in args.files]
        labels = labels_for(args.files, read_labels(args.labels)) if args.labels else None
        meshes = []
        for f in args.files:
            progress(f"{'reading' if args.meshes else 'GPIS of'} {Path(f).name}")
            meshes.append(object_mesh(f, as_mesh=args.meshes, cfg=cfg))
    r = cluster_meshes(names, meshes, args.out, cfg, labels=labels, progress=progress)
    bar.close()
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


def _config(args) -> int:
    import dataclasses

    from .config import settings
    from .gpmap import GPMap

    m = GPMap()
    print(
        json.dumps(
            {
                "map": {
                    "resolution": m.resolution,
                    "block_size": m.block_size,
                    "kernel": m.kernel.spec,
                    "hyperparameters": m.hyperparameters,
                    "gap": m.gap,
                    "max_points_per_gp": m.max_points_per_gp,
                    "update": m.update_mode,
                    "seed": m.seed,
                    "occupancy_alpha": m.occupancy_alpha,
                    "occupancy_beta": m.occupancy_beta,
                },
                "settings": dataclasses.asdict(settings),
            },
            indent=2,
        )
    )
    return 0


def _export(args) -> int:
    from .exceptions import InputError
    from .gpmap import GPMap

    if not (args.octomap or args.mesh or args.cells):
        raise InputError("nothing to export: give --octomap, --mesh and/or --cells")
    m = GPMap.load(args.map)
    if args.octomap:
        print(f"wrote {m.export_octomap(args.octomap)}")
    if args.mesh:
        print(f"wrote {m.export_mesh(args.mesh)}")
    if args.cells:
        print(f"wrote {m.export_cells(args.cells, occupied_only=not args.all_cells)}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status (2 for bad input)."""
    args = _parser().parse_args(argv)
    from .exceptions import GPMapError

    try:
        commands = {
            "demo": _demo,
            "map": _map,
            "bunny": _bunny,
            "la3dm": _la3dm,
            "reconstruct": _reconstruct,
            "study": _study,
            "cluster": _cluster,
            "export": _export,
            "config": _config,
        }
        return commands[args.command](args)
    except GPMapError as exc:
        print(f"gpmap3d: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
