"""Estimated normals of partial views, with and without the cameras' positions (issue 16).

Usage::

    .venv/bin/python benchmarks/bench_normals_views.py [--seeds 8-15] [--out results.json]

Every scan of the realistic generated benchmark (``gpmap3d.datasets.shapes.benchmark_scans``,
4 boxes, cylinders and ellipsoids per seed, 800-3,000 points, 0.25-1% noise, all round or
one to three distant views) at each seed: the share of estimated normals
(``gpis.normals.estimate_normals``, on the cloud normalised as GPIS does) that face away
from the true face normal at the nearest of 100,000 surface samples, once from the bare
cloud (guessed viewpoints) and once with ``viewpoints=`` the camera of each point. The
table gives the mean and the largest share by the number of views (0: all round, no
cameras to give).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from gpmap3d.datasets.shapes import benchmark_objects, benchmark_scans
from gpmap3d.gpis.normals import estimate_normals
from gpmap3d.gpis.preprocess import Normalisation


def wrong_share(normals: np.ndarray, true: np.ndarray) -> float:
    """Fraction of ``normals`` (N, 3) facing away from ``true`` (N, 3)."""
    return float(np.mean(np.einsum("ij,ij->i", normals, true) < 0))


def seed_rows(seed: int) -> list[dict]:
    rows = []
    objs = benchmark_objects(4, seed)
    for (name, _, pts, cond, eyes), (_, _, mesh) in zip(
        benchmark_scans(4, seed), objs, strict=True
    ):
        dense, face = trimesh.sample.sample_surface(mesh, 100_000, seed=0)
        true = mesh.face_normals[face][cKDTree(dense).query(pts)[1]]
        norm = Normalisation.of(pts)
        u = norm.forward(pts)
        row = {"seed": seed, "object": name, "condition": cond.label, "views": cond.views}
        row["bare"] = wrong_share(estimate_normals(u), true)
        if eyes is not None:
            row["cameras"] = wrong_share(estimate_normals(u, viewpoints=norm.forward(eyes)), true)
        rows.append(row)
    return rows


def parse_seeds(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi) + 1)) if hi else [int(s) for s in text.split(",")]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="8-15", help="'a-b' or a comma-separated list")
    ap.add_argument("--out", default=None, help="results.json (optional)")
    args = ap.parse_args(argv)
    rows = [r for s in parse_seeds(args.seeds) for r in seed_rows(s)]
    by = defaultdict(list)
    for r in rows:
        by[r["views"]].append(r)
    print("| views | scans | bare cloud: mean / max % inwards | with cameras: mean / max % |")
    print("|---|---|---|---|")
    for v in sorted(by):
        bare = 100 * np.array([r["bare"] for r in by[v]])
        cam = 100 * np.array([r.get("cameras", np.nan) for r in by[v]])
        cams = "–" if v == 0 else f"{cam.mean():.2f} / {cam.max():.1f}"
        worst = f"{bare.mean():.2f} / {bare.max():.1f}"
        print(f"| {v or 'all round'} | {len(bare)} | {worst} | {cams} |")
    if args.out:
        with open(args.out, "w", encoding="utf-8") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
