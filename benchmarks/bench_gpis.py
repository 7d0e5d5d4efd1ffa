"""GPIS benchmarks (issue 4): the noisy unit sphere, and ``gpmap3d study`` on the duck.

Usage::

    .venv/bin/python benchmarks/bench_gpis.py --data ../shared/data --out gpis_out

1. A unit sphere sampled with 2,000 points plus Gaussian noise (σ = 1% of the radius),
   Matérn 5/2 SGPR with 300 inducing points: Chamfer-L1 against the exact sphere, and
   the fitted noise level in input units (``hyperparameters_``) against the true 0.01.
2. ``run_study`` (the code behind ``gpmap3d study``) on ``bullet3_objects/duck.obj``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

from gpmap3d import evaluation as ev
from gpmap3d._machine import describe
from gpmap3d.experiments.gpis_study import StudyConfig, run_study
from gpmap3d.gpis import GPIS
from gpmap3d.gpis.objects import load_object


def sphere(seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(2000, 3))
    pts = d / np.linalg.norm(d, axis=1, keepdims=True) + 0.01 * rng.normal(size=(2000, 3))
    t0 = time.perf_counter()
    g = GPIS(kernel="matern52", model="sgpr", num_inducing=300, seed=seed).fit(pts)
    mesh = g.mesh()
    seconds = time.perf_counter() - t0
    ref = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    s = ev.surface_scores(mesh.vertices, mesh.faces, ref.vertices, ref.faces, n_samples=50_000)
    return {
        "chamfer_l1": s.chamfer_l1,
        "accuracy": s.accuracy,
        "completeness": s.completeness,
        "seconds": seconds,
        "noise_std_fitted": g.hyperparameters_["noise_std"]["points"],  # input units
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sph = sphere()
    print(
        f"sphere: Chamfer-L1 {sph['chamfer_l1']:.4f} (radius 1), fitted noise "
        f"{sph['noise_std_fitted']:.4f} (true 0.01), {sph['seconds']:.1f} s"
    )
    obj = load_object(Path(args.data) / "bullet3_objects" / "duck.obj", n_points=2000, seed=0)
    t0 = time.perf_counter()
    r = run_study(
        obj,
        out / "duck",
        StudyConfig(),
        progress=lambda m: print(f"[{time.perf_counter() - t0:6.1f} s] {m}", flush=True),
    )
    (out / "sphere.json").write_text(json.dumps({"machine": describe(), **sph}, indent=2))
    print(f"duck study: {r['seconds']:.0f} s; see {out / 'duck' / 'study.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
