"""GPIS against Poisson on real scanned objects (issue 16, items 1-3).

Usage::

    .venv/bin/python benchmarks/bench_gpis_real.py --data ../shared/data --out gpis_real_out
    .venv/bin/python benchmarks/bench_gpis_real.py --objects box__butter --no-progress

Every object: 3,000 area-weighted samples of the real scanned mesh (seeded), plus 1 mm
isotropic Gaussian noise. GPIS with the **library defaults** (``GPIS().fit(points).mesh()``:
points only, normals estimated); Open3D's Poisson (``baselines.poisson_mesh``, depth 8,
its normals oriented by the true face normals, its best case) on the same points.
Accuracy (GPIS / Poisson vertices → true mesh) and completeness (true mesh → them), mean
and median, as % of the true mesh's bounding-box diagonal (``evaluation.surface_scores``),
and seconds (GPIS: wall and CPU seconds of fit plus mesh, the median of ``--repeats``
runs, default 3; CPU time is what a shared machine does not inflate; the 1-minute load
average before and after each object is in ``results.json``). Objects marked ``tune``
were used while choosing the defaults; the others (``held-out``) were not looked at
until the end.

``--views`` adds the partial-view study: a single depth view (64×64 rays) of each object,
GPIS of the seen points with the camera's position (``viewpoints=eye``) and without, the
mean posterior standard deviation at true-surface samples on the seen and the unseen
side, and the mean accuracy of the mesh's vertices near the view's points.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

from gpmap3d import evaluation as ev
from gpmap3d._machine import describe
from gpmap3d.gpis import GPIS
from gpmap3d.gpis.views import depth_view

#: Objects looked at while choosing the defaults; every other object is held out.
TUNE = (
    "box__butter",
    "box__milk",
    "can__alphabet_soup",
    "bottle__ketchup",
    "open__red_bowl",
    "open__glazed_rim_porcelain_ramekin",
)


def objects(data: Path, names: list[str] | None) -> list[tuple[str, Path]]:
    found = sorted((data / "scanned_objects").glob("*.ply"))
    found += [data / "bullet3_objects" / f"{n}.obj" for n in ("duck", "teddy", "mug")]
    out = [(p.stem, p) for p in found if p.is_file()]
    return [o for o in out if names is None or o[0] in names]


def load(path: Path, n: int, noise: float, seed: int):
    mesh = trimesh.load(path, force="mesh", process=True)
    pts, face = trimesh.sample.sample_surface(mesh, n, seed=seed)
    normals = np.asarray(mesh.face_normals[face])
    pts = np.asarray(pts) + noise * np.random.default_rng(seed + 1).normal(size=pts.shape)
    return mesh, pts, normals


def scores(V, F, mesh) -> dict:
    diag = float(np.linalg.norm(mesh.extents))
    s = ev.surface_scores(V, F, mesh.vertices, mesh.faces, n_samples=50_000)
    pct = 100.0 / diag
    return {
        "accuracy_pct": s.accuracy * pct,
        "accuracy_median_pct": s.accuracy_median * pct,
        "completeness_pct": s.completeness * pct,
        "completeness_median_pct": s.completeness_median * pct,
    }


def loadavg() -> float:
    """The 1-minute load average (NaN where /proc/loadavg is absent)."""
    try:
        return float(Path("/proc/loadavg").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return float("nan")


def run_object(name: str, path: Path, args) -> dict:
    mesh, pts, normals = load(path, args.points, args.noise, args.seed)
    walls, cpus, loads = [], [], [loadavg()]
    for _ in range(args.repeats):  # the same seeded fit each time: only the clock differs
        t0, c0 = time.perf_counter(), time.process_time()
        g = GPIS(seed=args.seed).fit(pts)
        m = g.mesh()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    loads.append(loadavg())
    row = {"object": name, "split": "tune" if name in TUNE else "held-out"}
    row["gpis"] = {
        **scores(m.vertices, m.faces, mesh),
        "seconds": float(np.median(walls)),
        "cpu_seconds": float(np.median(cpus)),
        "seconds_runs": walls,
        "cpu_seconds_runs": cpus,
        "loadavg_before_after": loads,
    }
    row["gpis"]["vertex_std_median_mm"] = float(np.sqrt(np.median(m.vertex_variance)) * 1e3)
    try:
        from gpmap3d.baselines.poisson import poisson_mesh

        pm, ps = poisson_mesh(pts, pts + normals, n_threads=1)
        row["poisson"] = {**scores(pm.vertices, pm.faces, mesh), "seconds": ps}
    except ImportError:  # pragma: no cover - Open3D is the optional 'bench' extra
        row["poisson"] = None
    return row


def run_view(name: str, path: Path, args) -> dict:
    """One depth view from +x (elevated 0.5 rad): posterior std on the seen / unseen side,
    with the camera's position given to GPIS (``viewpoints=eye``, as a robot knows it)
    and without (the bare cloud, ``bare_`` keys)."""
    mesh = trimesh.load(path, force="mesh", process=True)
    c = mesh.bounds.mean(axis=0)
    r = float(np.linalg.norm(mesh.extents))
    eye = c + 1.5 * r * np.array([np.cos(0.5), 0.0, np.sin(0.5)])
    pts = depth_view(mesh.vertices, mesh.faces, eye, c, pixels=64, noise=args.noise, seed=0)
    ref = ev.sample_surface(mesh.vertices, mesh.faces, 4000, seed=1)
    d_seen = ev.point_mesh_distance(ref, *_cloud_tris(pts))
    seen = d_seen < 0.02 * r
    out = {"object": name, "view_points": len(pts)}
    for prefix, vp in (("", eye), ("bare_", None)):
        g = GPIS(seed=args.seed).fit(pts, viewpoints=vp)
        std = np.sqrt(g.predict(ref).var)
        out[prefix + "std_seen_mm"] = float(std[seen].mean() * 1e3)
        out[prefix + "std_unseen_mm"] = float(std[~seen].mean() * 1e3)
        out[prefix + "ratio"] = float(std[~seen].mean() / std[seen].mean())
        m = g.mesh(variance_threshold=None)
        near = ev.point_mesh_distance(m.vertices, *_cloud_tris(pts)) < 0.02 * r
        err = ev.point_mesh_distance(m.vertices[near], mesh.vertices, mesh.faces)
        out[prefix + "seen_accuracy_pct"] = float(100 * err.mean() / r) if near.any() else None
    return out


def _cloud_tris(pts: np.ndarray):
    """Degenerate triangles at the points: distances to a point set via the mesh code."""
    idx = np.arange(len(pts))
    return pts, np.stack([idx, idx, idx], axis=1)


def cell(d: dict, k: str) -> str:
    """``mean / median`` of score ``k`` from a row's dict, 3 decimals."""
    nan = float("nan")
    return f"{d.get(k + '_pct', nan):.3f} / {d.get(k + '_median_pct', nan):.3f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--out", default=None, help="folder for results.json (optional)")
    ap.add_argument("--objects", default=None, help="comma-separated object names")
    ap.add_argument("--points", type=int, default=3000)
    ap.add_argument("--noise", type=float, default=1e-3, help="metres (default 1 mm)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3, help="timed GPIS runs (median)")
    ap.add_argument("--views", action="store_true", help="also run the partial-view study")
    ap.add_argument(
        "--load",
        choices=("none", "torch"),
        default="none",
        help="run next to a competing multithreaded process (bench_load.py's torch loop)",
    )
    ap.add_argument("--no-progress", action="store_true", help="print the table only")
    args = ap.parse_args(argv)
    names = args.objects.split(",") if args.objects else None
    say = (lambda m: None) if args.no_progress else (lambda m: print(m, file=sys.stderr))
    rows, views, lines = [], [], []
    with contextlib.ExitStack() as stack:
        if args.load != "none":
            from bench_load import competitor

            info = stack.enter_context(competitor(args.load, args.data, alone=5.0))
        status = _table(args, names, say, rows, views, lines)
        if args.load != "none":
            slowdown = info["rate_alone"] / max(info["rate"](), 1e-12)
            print(f"competitor ({args.load}) slowed {slowdown:.2f}x by GPIS", flush=True)
    return status


def _table(args, names, say, rows, views, lines) -> int:
    """Run the objects (and views) and write the table; see :func:`main`."""

    def emit(text: str) -> None:
        print(text, flush=True)
        lines.append(text)

    emit(
        "| object | split | GPIS acc mean / median (%) | GPIS comp mean / median (%) | GPIS s "
        "| GPIS CPU s | Poisson acc mean / median (%) | Poisson comp mean / median (%) "
        "| Poisson s |"
    )
    emit("|---|---|---|---|---|---|---|---|---|")
    for name, path in objects(Path(args.data), names):
        say(f"{name} ...")
        r = run_object(name, path, args)
        rows.append(r)
        g, p = r["gpis"], r["poisson"] or {}

        emit(
            f"| {name} | {r['split']} | {cell(g, 'accuracy')} | {cell(g, 'completeness')} | "
            f"{g['seconds']:.1f} | {g['cpu_seconds']:.1f} | {cell(p, 'accuracy')} | "
            f"{cell(p, 'completeness')} | "
            f"{p.get('seconds', float('nan')):.1f} |"
        )
        if args.views:
            say(f"{name}: one depth view ...")
            views.append(run_view(name, path, args))
    if views:
        emit(
            "\n| object | view points | mean std seen / unseen (mm) | ratio | seen accuracy "
            "(% diag.) | bare cloud: std seen / unseen | ratio | seen accuracy |"
        )
        emit("|---|---|---|---|---|---|---|---|")
        for v in views:
            emit(
                f"| {v['object']} | {v['view_points']} | {v['std_seen_mm']:.2f} / "
                f"{v['std_unseen_mm']:.2f} | {v['ratio']:.1f} | {v['seen_accuracy_pct']:.3f} | "
                f"{v['bare_std_seen_mm']:.2f} / {v['bare_std_unseen_mm']:.2f} | "
                f"{v['bare_ratio']:.1f} | {v['bare_seen_accuracy_pct']:.3f} |"
            )
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "results.json").write_text(
            json.dumps({"machine": describe(), "objects": rows, "views": views}, indent=2)
        )
        (out / "table.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
