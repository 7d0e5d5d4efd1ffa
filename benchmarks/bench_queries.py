"""Field queries and ray casts on the bunny map (issue 14 items 3 and 4): speed and accuracy.

Usage::

    .venv/bin/python benchmarks/bench_queries.py --data ../shared/data/stanford_bunny \\
        --out /tmp/bench_queries.json [--map bunny.gpmap] [--repeats 3]

The map is the library's default ``GPMap()`` (2 mm cells, 2 cm blocks, the paper's
hyperparameters) over the four paper scans at 10% (seed 0), or ``--map`` (a saved one,
to skip the build). The rays are those of eight virtual pinhole cameras (160×120 pixels,
50° field of view) on a ring 0.35 m from the bunny's centre, alternately above and below
it, looking at it: 153,600 rays, about half of which hit the bunny. Timed, best of
``--repeats`` (wall clock, one process):

- ``m.cast_ray(origins, directions)`` with the defaults (the snapshot of the map built
  inside each call), with ``gpmap3d.config.settings.threads`` = 1 and 2;
- the snapshot alone (:class:`gpmap3d.raycast.RayCaster`), and its ``cast`` reused;
- ``m.field(xyz)`` (tricubic, the default) and trilinear, at 100,000 points within 2 mm
  of the hits.

Accuracy: the distance from each hit to the GP map's own mesh (``m.mesh()``: both are
the zero level set, the mesh's linear along cube edges, the cast's trilinear) and to the
zippered ground-truth mesh (``bun_zipper.ply``), through :mod:`gpmap3d.evaluation`
(libigl). The target of issue 14 is ≥ 100,000 rays/s on 2 cores. Timings are shared with
whatever else runs on the machine: the 1-minute load average is recorded before and after,
and each timing also gives the process's CPU seconds (all its threads), whose rate is what
the work costs on a core of its own.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from gpmap3d import GPMap, config
from gpmap3d._machine import describe
from gpmap3d.datasets.stanford import load_bunny, load_bunny_mesh
from gpmap3d.datasets.synthetic import demo_origins
from gpmap3d.queries import Queries
from gpmap3d.raycast import RayCaster

MapClass = GPMap if hasattr(GPMap, "cast_ray") else type("QMap", (GPMap, Queries), {})


def camera_rays(centre, n_cameras=8, radius=0.35, shape=(120, 160), fov_deg=50.0):
    """Origins (R, 3) and unit directions (R, 3) of pinhole cameras looking at ``centre``."""
    origins, dirs = [], []
    f = 0.5 * shape[1] / np.tan(np.radians(fov_deg) / 2)
    v, u = np.mgrid[0 : shape[0], 0 : shape[1]]
    cam = np.stack([(u - shape[1] / 2) / f, (v - shape[0] / 2) / f, np.ones(u.shape)], -1)
    cam = cam.reshape(-1, 3)
    for eye in centre + demo_origins(n_cameras, radius=radius):
        z = (centre - eye) / np.linalg.norm(centre - eye)
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        R = np.column_stack([x, np.cross(z, x), z])
        d = cam @ R.T
        dirs.append(d / np.linalg.norm(d, axis=1, keepdims=True))
        origins.append(np.broadcast_to(eye, d.shape))
    return np.concatenate(origins), np.concatenate(dirs)


def best(fn, repeats: int) -> tuple[float, float, object]:
    """Best wall-clock seconds of ``repeats`` calls, the process CPU seconds of that
    call (all threads; on a loaded machine the CPU time is what the work itself costs),
    and the last result."""
    out, times = None, []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        times.append((time.perf_counter() - t0, time.process_time() - c0))
    wall, cpu = min(times)
    return wall, cpu, out


def rate(n: int, wall: float, cpu: float, unit: str) -> dict:
    return {
        "seconds": wall,
        "cpu_seconds": cpu,
        f"{unit}_per_second": n / wall,
        f"{unit}_per_cpu_second": n / cpu,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default="../shared/data/stanford_bunny")
    ap.add_argument("--map", help="a saved bunny map (.gpmap) instead of building one")
    ap.add_argument("--out", required=True)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    record: dict = {"machine": describe(), "loadavg_before": os.getloadavg()[0]}
    if args.map:
        m = MapClass.load(args.map)
    else:
        t0 = time.perf_counter()
        m = MapClass()
        for s in load_bunny(args.data, frac=0.1, seed=0):
            m.update(s.points, s.origins)
        record["build_seconds"] = time.perf_counter() - t0
    record["map"] = {"blocks": m.n_blocks, "resolution": m.resolution}
    cells = m.cells()
    keep = cells.var <= m.surface_variance()
    centre = 0.5 * (cells.xyz[keep].min(0) + cells.xyz[keep].max(0))
    o, d = camera_rays(centre)
    n = len(o)
    record["rays"] = n

    saved = config.settings.threads
    try:
        for threads in (1, 2):
            config.settings.threads = threads
            wall, cpu, hits = best(lambda: m.cast_ray(o, d), args.repeats)
            record[f"cast_ray_threads{threads}"] = rate(n, wall, cpu, "rays")
            caster = RayCaster(m)
            wall, cpu, _ = best(lambda c=caster: c.cast(o, d), args.repeats)
            record[f"caster_cast_threads{threads}"] = rate(n, wall, cpu, "rays")
    finally:
        config.settings.threads = saved
    record["caster_build_seconds"] = best(lambda: RayCaster(m), args.repeats)[0]
    record["hit_fraction"] = float(hits.hit.mean())

    # Accuracy of the hits.
    from gpmap3d import evaluation as ev

    p = hits.point[hits.hit]
    sub = p[np.random.default_rng(0).choice(len(p), min(20000, len(p)), replace=False)]
    mesh = m.mesh()
    to_mesh = ev.point_mesh_distance(sub, mesh.vertices, mesh.faces)
    gt_vertices, gt_faces = load_bunny_mesh(args.data)[:2]
    to_gt = ev.point_mesh_distance(sub, gt_vertices, gt_faces)
    mm = lambda x: [round(1e3 * float(v), 4) for v in np.percentile(x, [50, 90, 99])]  # noqa: E731
    record["hit_to_gp_mesh_mm_p50_p90_p99"] = mm(to_mesh)
    record["hit_to_ground_truth_mm_p50_p90_p99"] = mm(to_gt)

    # Field queries near the surface.
    rng = np.random.default_rng(1)
    xyz = p[rng.choice(len(p), 100_000)] + rng.uniform(-0.002, 0.002, (100_000, 3))
    for interpolation in ("cubic", "linear"):
        wall, cpu, _ = best(lambda i=interpolation: m.field(xyz, interpolation=i), args.repeats)
        record[f"field_{interpolation}"] = rate(len(xyz), wall, cpu, "points")
    record["loadavg_after"] = os.getloadavg()[0]
    with open(args.out, "w", encoding="utf-8") as fh:
        json.dump(record, fh, indent=2)
    json.dump(record, sys.stdout, indent=2)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
