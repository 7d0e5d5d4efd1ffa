"""Closed-loop next-best-view (issue 15): view_gain vs random vs farthest-first.

Usage::

    .venv/bin/python benchmarks/bench_nbv.py --data ../shared/data --out docs/nbv

For each object (the bunny, on which the gain's variant and constants were chosen, and
the held-out duck), 40 candidate depth cameras on a sphere look at it; the loop starts
from one view (a different one per seed) and adds ``--views`` - 1 views by each
strategy (:mod:`gpmap3d.experiments.nbv`). After each view: completeness (fraction of
ground-truth surface samples within one cell of the map's mesh), accuracy and mean
variance over the object's band cells. Writes ``nbv.json``, ``nbv.md`` and one PNG per
object and metric into ``--out``. Depth images are cached in ``--cache``.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from gpmap3d._machine import describe
from gpmap3d.datasets.stanford import load_bunny_mesh
from gpmap3d.experiments import nbv as X
from gpmap3d.experiments.report import Report, fmt
from gpmap3d.io.mesh import read_mesh
from gpmap3d.viz import plot_curves

LEVELS = (0.8, 0.9, 0.95)
LABELS = {"gain": "view_gain (greedy)", "random": "random", "farthest": "farthest-first"}


def objects(data: Path) -> dict:
    V, F = load_bunny_mesh(data / "stanford_bunny", "bun_zipper_res3.ply")
    return {
        "bunny (tuning)": (V, F),
        "duck (held out)": read_mesh(data / "bullet3_objects" / "duck.obj"),
    }


def views_of(name, V, F, cfg, cache: Path):
    path = cache / f"nbv_{name.split()[0]}_{cfg.n_candidates}_{cfg.pixels}.npz"
    if path.is_file():
        z = np.load(path)
        return z["poses"], z["depths"]
    poses, depths = X.candidate_views(V, F, cfg)
    cache.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, poses=poses, depths=depths)
    return poses, depths


def _finite(x):
    """``x`` with every non-finite float replaced by None (JSON has no inf)."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--out", default="docs/nbv")
    ap.add_argument("--cache", default="/tmp/gpmap3d_nbv_cache")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--views", type=int, default=8)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = X.LoopConfig(n_views=args.views)
    results = {"config": dataclasses.asdict(cfg), "objects": {}}
    for name, (V0, F0) in objects(Path(args.data)).items():
        V, F = X.normalise_mesh(V0, F0, cfg.size)
        poses, depths = views_of(name, V, F, cfg, Path(args.cache))
        firsts = np.random.default_rng(12345).choice(len(poses), args.seeds, replace=False)
        runs = {s: [] for s in X.STRATEGIES}
        for seed, first in enumerate(firsts):
            for s in X.STRATEGIES:
                r = X.run_loop(V, F, poses, depths, s, int(first), cfg, seed=seed)
                runs[s].append(r)
                print(f"{name} seed {seed} {s}: " + " ".join(f"{c:.2f}" for c in r["completeness"]))
        summary = {}
        for s, rs in runs.items():
            comp = np.mean([r["completeness"] for r in rs], axis=0)
            summary[s] = {
                "completeness": comp.tolist(),
                "accuracy": np.mean([r["accuracy"] for r in rs], axis=0).tolist(),
                "mean_variance": np.mean([r["mean_variance"] for r in rs], axis=0).tolist(),
                "views_to": {
                    str(lv): [X.views_to_reach(r["completeness"], lv) for r in rs] for lv in LEVELS
                },
                "views_to_mean_curve": {str(lv): X.views_to_reach(comp, lv) for lv in LEVELS},
                "gain_seconds": float(np.mean([np.mean(r["gain_seconds"]) for r in rs])),
            }
        results["objects"][name] = {"firsts": firsts.tolist(), "runs": runs, "summary": summary}
        stem = name.split()[0]
        x = np.arange(1, args.views + 1)
        for key, ylabel in (
            ("completeness", "completeness (truth within 1 cell of the mesh)"),
            ("accuracy", "accuracy: mean mesh-to-truth distance (m)"),
            ("mean_variance", "mean variance over band cells (m²)"),
        ):
            curves = [(LABELS[s], x, np.asarray(summary[s][key])) for s in X.STRATEGIES]
            plot_curves(
                curves,
                out / f"{stem}_{key}.png",
                xlabel="views taken",
                ylabel=ylabel,
                title=f"{name}: mean of {args.seeds} seeds",
            )
    results["machine"] = describe()
    results["seconds"] = time.perf_counter() - t0
    rep = Report("Closed-loop next-best-view").machine(results["machine"], results["seconds"])
    rep.paragraph(
        f"{cfg.n_candidates} candidate cameras ({cfg.pixels}×{cfg.pixels} px, "
        f"{cfg.fov_deg:g}° field of view) on a sphere of radius {cfg.distance} m around the "
        f"object (longest side {cfg.size} m); GPMap(resolution={cfg.resolution}, "
        f"block_size={cfg.block_size}), other settings the defaults; view_gain with its "
        f"defaults and stride {cfg.stride}. Mean of {args.seeds} seeds (first view and "
        "random order). 'views to X%': views after which the mean completeness curve "
        "first reaches X% (per-seed values in brackets; – never within the budget)."
    )
    for name, res in results["objects"].items():
        rows = []
        for s in X.STRATEGIES:
            sm = res["summary"][s]
            c = sm["completeness"]
            row = [LABELS[s], fmt(c[2]), fmt(c[4]), fmt(c[-1])]
            for lv in LEVELS:
                per = ", ".join(str(v) if v else "–" for v in sm["views_to"][str(lv)])
                mean_curve = sm["views_to_mean_curve"][str(lv)]
                row.append(f"{mean_curve or '–'} ({per})")
            row.append(fmt(sm["mean_variance"][-1], ".2e"))
            rows.append(row)
        head = ["strategy", "compl. @3", "compl. @5", f"compl. @{args.views}"]
        head += [f"views to {int(lv * 100)}%" for lv in LEVELS] + ["mean var @end (m²)"]
        rep.paragraph(f"**{name}**")
        rep.table(head, rows)
    rep.write(out, _finite(results), results_name="nbv.json", report_name="nbv.md")
    print((out / "nbv.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
