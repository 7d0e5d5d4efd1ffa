"""Depth frames in, meshes out: gpmap3d's depth path vs Open3D's TSDF on the same frames
(issue 14 item 7).

Usage::

    .venv/bin/python benchmarks/bench_depth_peer.py --data ../shared/data/3dmatch_seq01 \\
        --out depth_peer_out [--stride 6] [--resolution 0.02]

Both peers see the same real 3DMatch depth frames, in order, as a robot would feed them:

- gpmap3d as a new user would run it: ``open_depth_folder`` (the folder's intrinsics
  and poses), ``GPMap(resolution, block_size=10·resolution, gap=resolution)`` with the
  library's defaults, ``fit_hyperparameters`` on the frames (default training), then
  ``integrate_depth`` per frame at a pixel stride of ``--stride`` and ``mesh()`` at the
  default variance threshold;
- Open3D's TSDF voxel-block grid (:class:`gpmap3d.baselines.TSDFBaseline`) at the same
  voxel on every pixel.

Reported: wall time per frame (the GP's ``integrate_depth``, training apart; Open3D's
integration), mesh-to-mesh distances (area-uniform samples of each mesh to the nearest
sample of the other: median and 90th percentile, both ways), each mesh's distance to the
depth points (every ``--ref-stride``-th pixel of every frame), and a picture of both
meshes (``depth_peer.png``, the GP's coloured by its standard deviation). The machine is
shared, so times are indicative.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

from bench_3dmatch import tsdf_run  # the same TSDF peer run (benchmarks/ is on sys.path)
from gpmap3d import GPMap
from gpmap3d._machine import describe
from gpmap3d.datasets import threedmatch as tm
from gpmap3d.sensors import open_depth_folder


def surface_samples(vertices: np.ndarray, faces: np.ndarray, n: int, seed: int = 0):
    """``n`` area-uniform points on a mesh, (n, 3) metres (none for an empty mesh)."""
    if len(faces) == 0:
        return np.zeros((0, 3))
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    points, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(points)


def distances_mm(a: np.ndarray, b: np.ndarray) -> dict:
    """Median and 90th percentile of the distance from each point of ``a`` to ``b``, mm."""
    if len(a) == 0 or len(b) == 0:
        return {"median_mm": float("inf"), "p90_mm": float("inf")}
    d, _ = cKDTree(b).query(a, workers=-1)
    return {"median_mm": 1e3 * float(np.median(d)), "p90_mm": 1e3 * float(np.quantile(d, 0.9))}


def gp_run(args, ids: list[int]) -> dict:
    frames = open_depth_folder(args.data, stride=args.stride)
    index = {i: k for k, i in enumerate(tm.frame_ids(args.data))}
    chosen = [frames.frames[index[i]] for i in ids]
    r = args.resolution
    m = GPMap(resolution=r, block_size=10 * r, gap=r)
    t0 = time.perf_counter()
    m.fit_hyperparameters([frames[index[i]] for i in ids])
    train = time.perf_counter() - t0
    seconds = []
    for f in chosen:
        raw = tm.read_depth_png(f.depth_path, depth_scale=1.0)
        t0 = time.perf_counter()
        m.integrate_depth(raw, f.K, f.T_wc, depth_scale=f.depth_scale, stride=args.stride)
        seconds.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    mesh = m.mesh()
    return {
        "mesh": mesh,
        "seconds_per_frame": seconds,
        "train_seconds": train,
        "mesh_seconds": time.perf_counter() - t0,
        "hyperparameters": m.hyperparameters,
        "dtype": str(m.dtype).removeprefix("torch."),
    }


def picture(gp_mesh, tsdf_mesh, path: Path) -> None:
    """Both meshes side by side, from the same viewpoint (the GP's by its std, mm)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    fig = plt.figure(figsize=(12, 5.5), dpi=110)
    both = np.vstack([gp_mesh.vertices, tsdf_mesh.vertices])
    lo, hi = np.quantile(both, 0.01, axis=0), np.quantile(both, 0.99, axis=0)
    std = 1e3 * np.sqrt(np.maximum(gp_mesh.vertex_variance, 0.0))
    vmax = float(np.quantile(std, 0.98)) if len(std) else 1.0
    cmap = plt.get_cmap("viridis")
    for k, (name, mesh) in enumerate((("gpmap3d", gp_mesh), ("Open3D TSDF", tsdf_mesh))):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
        if len(f) > 150_000:
            f = f[np.random.default_rng(0).choice(len(f), 150_000, replace=False)]
        tri = v[f]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
        light = np.array([0.3, -0.5, -0.8]) / np.linalg.norm([0.3, -0.5, -0.8])
        shade = 0.3 + 0.7 * np.abs(n @ light)
        if k == 0:
            colours = cmap(np.clip(std[f].mean(axis=1) / vmax, 0, 1))
        else:
            colours = np.tile([0.75, 0.75, 0.75, 1.0], (len(f), 1))
        colours[:, :3] *= shade[:, None]
        ax.add_collection3d(Poly3DCollection(tri, facecolors=colours, linewidths=0))
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_zlim(lo[2], hi[2])
        ax.set_box_aspect(hi - lo)
        ax.view_init(elev=-60, azim=-90)  # camera frames: y down, z forward
        ax.set_title(f"{name}: {len(mesh.faces):,} faces")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
    sm = plt.cm.ScalarMappable(norm=plt.Normalize(0, vmax), cmap=cmap)
    fig.colorbar(sm, ax=fig.axes[0], shrink=0.6, label="GP vertex std (mm)")
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/3dmatch_seq01")
    ap.add_argument("--out", default="depth_peer_out")
    ap.add_argument("--frames", default="all", help="comma-separated frame ids, or 'all'")
    ap.add_argument("--stride", type=int, default=6)
    ap.add_argument("--ref-stride", type=int, default=2)
    ap.add_argument("--resolution", type=float, default=0.02)
    ap.add_argument("--samples", type=int, default=200_000)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ids = (
        tm.frame_ids(args.data)
        if args.frames == "all"
        else [int(i) for i in args.frames.split(",")]
    )
    gp, tsdf = gp_run(args, ids), tsdf_run(args.data, ids, args)
    ref = np.concatenate(
        [f.points for f in tm.load_3dmatch(args.data, ids, stride=args.ref_stride)]
    )
    s_gp = surface_samples(gp["mesh"].vertices, gp["mesh"].faces, args.samples)
    s_ts = surface_samples(tsdf["mesh"].vertices, tsdf["mesh"].faces, args.samples)
    result = {
        "config": vars(args),
        "frames": ids,
        "machine": describe(),
        "threads": torch.get_num_threads(),
        "gp_to_tsdf": distances_mm(s_gp, s_ts),
        "tsdf_to_gp": distances_mm(s_ts, s_gp),
    }
    picture(gp["mesh"], tsdf["mesh"], out / "depth_peer.png")
    for name, run, samples in (("gpmap3d", gp, s_gp), ("tsdf", tsdf, s_ts)):
        mesh = run.pop("mesh")
        result[name] = {
            **run,
            "median_seconds_per_frame": float(np.median(run["seconds_per_frame"])),
            "faces": len(mesh.faces),
            "to_depth_points": distances_mm(samples, ref),
            "depth_points_to_mesh": distances_mm(ref[:: max(1, len(ref) // args.samples)], samples),
        }
    result["ratio_time_per_frame"] = (
        result["gpmap3d"]["median_seconds_per_frame"] / result["tsdf"]["median_seconds_per_frame"]
    )
    (out / "depth_peer.json").write_text(json.dumps(result, indent=2, default=float))
    print(json.dumps({k: v for k, v in result.items() if k != "machine"}, indent=2, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
