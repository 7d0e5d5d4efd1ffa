"""Parser pieces shared by the commands: argument types, option groups, library defaults.

Defaults are read from the library (constructor signatures, configuration dataclasses)
with :func:`defaults`, never repeated here as literals.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
from typing import Any

from ..gpis.objects import load_object
from ..gpmap import GPMap
from ..kernels import HYPERPARAMETER_NAMES, Hyperparameters

__all__ = [
    "EPILOG",
    "bandwidth",
    "cap",
    "defaults",
    "map_options",
    "map_params",
    "object_options",
    "read_object",
]

EPILOG = """examples:
  gpmap3d demo --out demo_out
  gpmap3d map scan0.ply scan1.ply --origin 0 0 1.3 --out my_map
  gpmap3d map --sequence scans.yaml --resolution 0.05 --block-size 0.5 --fit --out my_map
  gpmap3d bunny --data ../shared/data/stanford_bunny --out bunny_out
  gpmap3d reconstruct duck.obj --model sgpr --kernel matern52 --inducing 300 --out duck_out
  gpmap3d study duck.obj --out duck_study
  gpmap3d cluster a.obj b.obj c.obj --clusters 3 --labels labels.csv --out clusters
"""


def defaults(obj) -> dict[str, Any]:
    """``{name: default}`` of a dataclass's fields or of a callable's keyword parameters."""
    if dataclasses.is_dataclass(obj):
        return {
            f.name: f.default
            for f in dataclasses.fields(obj)
            if f.default is not dataclasses.MISSING
        }
    return {
        k: p.default
        for k, p in inspect.signature(obj).parameters.items()
        if p.default is not inspect.Parameter.empty
    }


def bandwidth(value: str) -> float | str:
    """A number or ``median``."""
    if value == "median":
        return value
    try:
        return float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or 'median', got {value!r}") from None


def cap(value: str) -> int | None:
    """A positive integer or ``none``."""
    if value.lower() == "none":
        return None
    try:
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer or 'none', got {value!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError("must be at least 1")
    return n


def map_options(p: argparse.ArgumentParser, **overrides: Any) -> None:
    """The map parameters (defaults: :class:`~gpmap3d.GPMap`'s, or ``overrides``) and output."""
    d = {**defaults(GPMap), **defaults(Hyperparameters), **overrides}
    g = p.add_argument_group("map parameters")

    def opt(name: str, text: str, **kw) -> None:
        flag = "--" + name.replace("_", "-")
        g.add_argument(flag, default=d[name], help=text + " (default %(default)s)", **kw)

    opt("resolution", "cell edge, metres", type=float)
    opt("block_size", "block edge, metres, a multiple of the resolution", type=float)
    opt("kernel", "kernel spec")
    opt("sigma_f", "signal std", type=float)
    opt("ell_m", "Matérn length-scale, m", type=float)
    opt("ell_s", "sparse-kernel support, m", type=float)
    opt("noise_std", "noise std, m", type=float)
    opt("gap", "hit-to-empty-point distance, m", type=float)
    opt("max_points_per_gp", "largest local GP, or 'none'", type=cap)
    opt("update", "BCM update", choices=("cell", "block"))
    opt("seed", "random seed", type=int)
    opt("device", "torch device")
    g.add_argument("--dtype", choices=("float64", "float32"), default=d["dtype"])
    g.add_argument(
        "--fit", action="store_true", help="train the hyperparameters on the scans first"
    )
    o = p.add_argument_group("output")
    o.add_argument("--out", required=True, help="output directory (created)")
    o.add_argument("--no-progress", action="store_true", help="no progress bar")
    o.add_argument("--no-pictures", action="store_true", help="skip the PNG pictures")


def map_params(args: argparse.Namespace) -> dict[str, Any]:
    """:class:`~gpmap3d.GPMap` constructor arguments from the options of :func:`map_options`."""
    return {
        "resolution": args.resolution,
        "block_size": args.block_size,
        "kernel": args.kernel,
        "hyperparameters": {k: getattr(args, k) for k in HYPERPARAMETER_NAMES},
        "gap": args.gap,
        "max_points_per_gp": args.max_points_per_gp,
        "update": args.update,
        "seed": args.seed,
        "device": args.device,
        "dtype": args.dtype,
    }


def object_options(p: argparse.ArgumentParser) -> None:
    """The input object and output options of ``reconstruct`` and ``study``."""
    d = defaults(load_object)
    p.add_argument(
        "object", help="mesh (OBJ/OFF/STL/PLY with faces) or point cloud (PLY/PCD/XYZ/NPY)"
    )
    p.add_argument("--out", required=True, help="output directory (created)")
    p.add_argument(
        "--points",
        type=int,
        default=d["n_points"],
        help="points sampled from a mesh (default %(default)s)",
    )
    p.add_argument("--reference", help="ground-truth mesh (default: the input, if it is a mesh)")
    p.add_argument(
        "--normals",
        action="store_true",
        help="use the mesh's normals (default: estimate them from the points)",
    )
    p.add_argument("--seed", type=int, default=d["seed"])
    p.add_argument("--no-pictures", action="store_true")
    p.add_argument("--no-progress", action="store_true")


def read_object(args: argparse.Namespace):
    """The :class:`~gpmap3d.gpis.objects.ObjectData` named by :func:`object_options`."""
    return load_object(args.object, n_points=args.points, seed=args.seed, reference=args.reference)
