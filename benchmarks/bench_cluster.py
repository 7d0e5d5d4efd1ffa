"""Clustering benchmarks (issues 5 and 16): feature drift, generated scans, real objects.

Usage::

    .venv/bin/python benchmarks/bench_cluster.py --data ../shared/data --out docs/clustering

Parts (``--parts``, comma-separated; default all):

- ``drift``: the 12 real scanned objects, each as it is, decimated to 2k faces,
  re-triangulated at 20k faces (both with Open3D, the ``bench`` extra) and with 0.5 mm
  Gaussian vertex noise; for each feature method and radius, the MMD between an object
  and its variant divided by the distance from the object to the nearest object of
  another class (< 1: the variant stays nearer its own object than any other class),
  and the ARI of the 12 objects in 4 clusters. Writes ``drift.md`` and ``drift.json``.
- ``generated``: ``gpmap3d cluster --benchmark 4 --seed S`` through GPIS (realistic
  scans) for seeds 0-31 (``--seeds``; see :data:`GENERATED_TUNE` for which were looked
  at; pictures for seeds 0-7 only), ``--benchmark 3`` at seed 0, and ``--meshes``
  (noisy meshes of random resolution).
- ``scanned``: the 12 real objects in 4 classes, as meshes and through GPIS (1,500
  samples, 0.5 mm noise); scores on all and on the held-out objects (not looked at while
  the method and radius were chosen), and the agreement of the two partitions.
- ``older``: the six older shared meshes (animal / cup / lamp), both ways.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

import numpy as np

from gpmap3d.cli import main as cli

OLDER = {
    "bullet3_objects/duck.obj": "animal",
    "bullet3_objects/teddy.obj": "animal",
    "bullet3_objects/mug.obj": "cup",
    "bullet3_objects/textured-0008192.obj": "cup",
    "modelnet40_samples/cup_0080.off": "cup",
    "modelnet40_samples/lamp_0001.off": "lamp",
}
#: Real objects looked at while choosing the feature method and radius (the drift table
#: was computed on all 12, but the choice was made on these); the others are held out.
TUNE = (
    "box__butter.ply",
    "box__milk.ply",
    "can__alphabet_soup.ply",
    "bottle__ketchup.ply",
    "open__red_bowl.ply",
    "open__plate.ply",
)
#: (feature method, relative radius, compressions) of the drift table; the first row
#: is the old default, (quadric, 0.1, 1.0) the new one.
DRIFT_METHODS = (
    ("vertex", 0.025, (None,)),
    ("quadric", 0.025, (None,)),
    ("quadric", 0.05, (None, 1.0)),
    ("quadric", 0.1, (None, 1.0)),
)


def scanned_labels(data: Path) -> dict[str, str]:
    with open(data / "scanned_objects" / "labels.csv", newline="") as fh:
        return {r["file"]: r["class"] for r in csv.DictReader(fh)}


def _o3d_mesh(v, f):
    import open3d as o3d

    return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f))


def variants(v: np.ndarray, f: np.ndarray, seed: int = 0) -> dict:
    """The mesh as it is, decimated to 2k faces, re-triangulated at 20k, and noisy."""
    import trimesh

    def decimate(v, f, n):
        m = _o3d_mesh(v, f).simplify_quadric_decimation(n)
        return np.asarray(m.vertices), np.asarray(m.triangles)

    fv, ff = v, f
    while len(ff) < 40000:
        fv, ff = trimesh.remesh.subdivide(fv, ff)
    noise = 0.0005 * np.random.default_rng(seed).normal(size=v.shape)  # metres
    return {
        "as is": (v, f),
        "2k faces": decimate(v, f, 2000),
        "20k faces": decimate(fv, ff, 20000),
        "0.5 mm noise": (v + noise, f),
    }


def drift(data: Path, out: Path, n_points: int = 1000) -> dict:
    from gpmap3d.io.mesh import read_mesh
    from gpmap3d.shape import cluster_scores, pairwise_distances, spectral_clustering
    from gpmap3d.shape.features import compress, curvature_features

    labels = scanned_labels(data)
    names = list(labels)
    cls = [labels[n] for n in names]
    meshes = {n: variants(*read_mesh(data / "scanned_objects" / n)[:2]) for n in names}
    kinds = list(meshes[names[0]])
    rows = []
    keys = [(n, k) for n in names for k in kinds]
    io = [keys.index((n, "as is")) for n in names]
    for method, rr, compressions in DRIFT_METHODS:
        t0 = time.perf_counter()
        raw = [
            curvature_features(*meshes[n][k], method=method, relative_radius=rr, n_points=n_points)
            for n, k in keys
        ]
        for c in compressions:
            D = pairwise_distances([compress(f, c) for f in raw], max_features=n_points)
            near = np.array(
                [
                    min(D[io[a], io[b]] for b in range(len(names)) if cls[b] != cls[a])
                    for a in range(len(names))
                ]
            )
            row = {"method": method, "relative_radius": rr, "compression": c}
            for k in kinds[1:]:
                r = np.array([D[io[a], keys.index((n, k))] for a, n in enumerate(names)]) / near
                row[k] = {"median": float(np.median(r)), "max": float(r.max())}
            sub = D[np.ix_(io, io)]
            row["ari_12"] = cluster_scores(cls, spectral_clustering(sub, 4).labels)["ari"]
            tune = [names.index(t) for t in TUNE]
            row["ari_tune"] = cluster_scores(
                [cls[i] for i in tune], spectral_clustering(sub[np.ix_(tune, tune)], 4).labels
            )["ari"]
            row["seconds"] = time.perf_counter() - t0
            rows.append(row)
            print(row, flush=True)
    (out / "drift.json").write_text(json.dumps(rows, indent=1))
    head = (
        "| features | radius (× diagonal) | kernel on | "
        + " | ".join(kinds[1:])
        + " | ARI, 6 tuning objects | ARI, 12 objects |"
    )
    lines = [head, "|" + "---|" * (5 + len(kinds) - 1)]
    for r in rows:
        cells = [f"{r[k]['median']:.3f} / {r[k]['max']:.3f}" for k in kinds[1:]]
        lines.append(
            f"| {r['method']} | {r['relative_radius']:g} | "
            + ("k" if r["compression"] is None else f"arcsinh(k / {r['compression']:g})")
            + " | "
            + " | ".join(cells)
            + f" | {r['ari_tune']:.2f} | {r['ari_12']:.2f} |"
        )
    (out / "drift.md").write_text(
        "# Feature drift on the 12 real scanned objects\n\n"
        "Each cell: median / max over the 12 objects of MMD(object, variant) divided by the "
        "MMD from the object to the nearest object of another class (< 1: the variant "
        "stays nearer its own object than any other class). "
        f"{n_points} feature points per mesh; command: "
        "`.venv/bin/python benchmarks/bench_cluster.py --parts drift`.\n\n"
        + "\n".join(lines)
        + "\n"
    )
    return {"rows": rows}


def _run(args: list[str]) -> dict:
    out = Path(args[args.index("--out") + 1])
    rc = cli([*args, "--no-progress"])
    if rc:
        raise SystemExit(rc)
    return json.loads((out / "clusters.json").read_text())


def _subset_scores(j: dict, keep) -> dict:
    from gpmap3d.shape import cluster_scores

    files = [f for f in j["files"] if f in keep]
    return cluster_scores([j["labels"][f] for f in files], [j["assignments"][f] for f in files])


#: Seeds of the realistic generated benchmark looked at while choosing: 0, 1 and 3 (the
#: radius rule and the seen-variance ratio, issue 16), 8-23 (feature variants on 8-19,
#: none kept; the local affinity scale adopted after seeing 8-23; the partial views'
#: cameras given to GPIS after seeing 8-23, whose failures and those of 24-31 were
#: single views; then ``NOISE_RADIUS`` 1.3 on 8-23 with the cameras and the six tuning
#: scans). The rest (2, 4-7
#: and 24-55) are held out; 32-47 were run once with the cameras before the noise
#: radius was chosen, 48-55 first with both.
GENERATED_TUNE = (0, 1, 3, *range(8, 24))
#: Seeds of the realistic runs by default.
GENERATED_SEEDS = tuple(range(56))
#: Seeds whose runs also draw their pictures (the others write numbers only).
PICTURED = range(8)


def generated(out: Path, seeds=GENERATED_SEEDS) -> dict:
    """The realistic benchmark (4 per class) at each seed, 3 per class at seed 0, and
    the noisy meshes; the mean ARI over all seeds and over the held-out ones."""
    res = {}
    runs = [
        (f"generated_seed{s}", ["--benchmark", "4", "--seed", str(s)] + (
            [] if s in PICTURED else ["--no-pictures"]))
        for s in seeds
    ]  # fmt: skip
    runs += [
        ("generated_3per_class", ["--benchmark", "3", "--seed", "0"]),
        ("generated_meshes", ["--benchmark", "4", "--meshes"]),
    ]
    for name, extra in runs:
        t0 = time.perf_counter()
        j = _run(["cluster", *extra, "--clusters", "3", "--out", str(out / name)])
        res[name] = {**j["scores"], "seconds": time.perf_counter() - t0}
        print(name, res[name], flush=True)
    held = [res[f"generated_seed{s}"]["ari"] for s in seeds if s not in GENERATED_TUNE]
    res["held_out_mean_ari"] = float(np.mean(held)) if held else None
    fresh = [res[f"generated_seed{s}"]["ari"] for s in seeds if s >= 48]
    res["fresh_mean_ari"] = float(np.mean(fresh)) if fresh else None  # after every choice
    res["mean_ari"] = float(np.mean([res[f"generated_seed{s}"]["ari"] for s in seeds]))
    return res


def scanned(data: Path, out: Path) -> dict:
    from gpmap3d.shape import cluster_scores

    labels = scanned_labels(data)
    lab = out / "labels_scanned.csv"
    lab.write_text("file,label\n" + "".join(f"{k},{v}\n" for k, v in labels.items()))
    files = [str(data / "scanned_objects" / k) for k in labels]
    common = ["--clusters", "4", "--labels", str(lab)]
    res, parts = {}, {}
    for name, extra in (
        ("scanned_meshes", ["--meshes"]),
        ("scanned_gpis", ["--points", "1500", "--sample-noise", "0.0005"]),
    ):
        t0 = time.perf_counter()
        j = _run(["cluster", *files, *common, *extra, "--out", str(out / name)])
        held = [f for f in labels if f not in TUNE]
        res[name] = {
            "all": j["scores"],
            "tune": _subset_scores(j, TUNE),
            "held_out": _subset_scores(j, held),
            "seconds": time.perf_counter() - t0,
        }
        parts[name] = [j["assignments"][f] for f in labels]
    res["mesh_vs_gpis_ari"] = cluster_scores(parts["scanned_meshes"], parts["scanned_gpis"])["ari"]
    return res


def older(data: Path, out: Path) -> dict:
    lab = out / "labels.csv"
    lab.write_text("file,label\n" + "".join(f"{Path(k).name},{v}\n" for k, v in OLDER.items()))
    files = [str(data / k) for k in OLDER]
    res = {}
    for name, extra in (("objects_meshes", ["--meshes"]), ("objects_gpis", [])):
        j = _run(["cluster", *files, "--clusters", "3", "--labels", str(lab), *extra,
                  "--out", str(out / name)])  # fmt: skip
        res[name] = j["scores"]
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--out", default="docs/clustering")
    ap.add_argument("--parts", default="drift,generated,scanned,older")
    ap.add_argument(
        "--seeds",
        default=",".join(str(s) for s in GENERATED_SEEDS),
        help="generated: seeds of the realistic runs",
    )
    args = ap.parse_args(argv)
    data, out = Path(args.data), Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {}
    for part in args.parts.split(","):
        t0 = time.perf_counter()
        if part == "drift":
            summary[part] = drift(data, out)
        elif part == "generated":
            summary[part] = generated(out, tuple(int(x) for x in args.seeds.split(",")))
        elif part == "scanned":
            summary[part] = scanned(data, out)
        elif part == "older":
            summary[part] = older(data, out)
        else:
            ap.error(f"unknown part {part!r}")
        print(f"{part}: {time.perf_counter() - t0:.0f} s", json.dumps(summary[part]), flush=True)
    (out / f"summary_{args.parts.replace(',', '_')}.json").write_text(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
