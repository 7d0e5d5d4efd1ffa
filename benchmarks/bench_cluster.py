"""Clustering benchmarks (issue 5): the generated shapes, and the shared object meshes.

Usage::

    .venv/bin/python benchmarks/bench_cluster.py --data ../shared/data --out cluster_out

Runs ``gpmap3d cluster`` three times: on 4 boxes, 4 cylinders and 4 ellipsoids
(seeded proportions, 1,500 noisy points each, GPIS reconstructions), and on the six
shared meshes with the labels animal / cup / lamp, through GPIS and as raw meshes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gpmap3d.cli import main as cli

OBJECTS = {
    "bullet3_objects/duck.obj": "animal",
    "bullet3_objects/teddy.obj": "animal",
    "bullet3_objects/mug.obj": "cup",
    "bullet3_objects/textured-0008192.obj": "cup",
    "modelnet40_samples/cup_0080.off": "cup",
    "modelnet40_samples/lamp_0001.off": "lamp",
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rc = cli(
        [
            "cluster",
            "--benchmark",
            "4",
            "--clusters",
            "3",
            "--out",
            str(out / "generated"),
            "--no-progress",
        ]
    )
    labels = out / "labels.csv"
    labels.write_text("file,label\n" + "".join(f"{Path(k).name},{v}\n" for k, v in OBJECTS.items()))
    files = [str(Path(args.data) / k) for k in OBJECTS]
    rc |= cli(
        [
            "cluster",
            *files,
            "--clusters",
            "3",
            "--labels",
            str(labels),
            "--out",
            str(out / "objects_gpis"),
            "--no-progress",
        ]
    )
    rc |= cli(
        [
            "cluster",
            *files,
            "--meshes",
            "--clusters",
            "3",
            "--labels",
            str(labels),
            "--out",
            str(out / "objects_meshes"),
            "--no-progress",
        ]
    )
    return rc


if __name__ == "__main__":
    sys.exit(main())
