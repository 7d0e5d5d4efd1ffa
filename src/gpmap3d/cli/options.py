"""Parser pieces shared by the commands: argument types, option groups, library defaults.

Defaults are read from the library (constructor signatures, configuration dataclasses)
with :func:`defaults`, never repeated here as literals.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from .._validation import check_device, check_output_dir, check_output_file
from ..blocks import CHUNKINGS
from ..engine import FUSIONS
from ..exceptions import FileFormatError, InputError
from ..gpis.objects import load_object
from ..gpmap import GPMap
from ..kernels import HYPERPARAMETER_NAMES, Hyperparameters, make_kernel
from ..sensors.bags import open_bag
from ..sensors.folders import LAYOUTS, open_depth_folder

__all__ = [
    "EPILOG",
    "MAPPING_FILES",
    "OneLineParser",
    "bag_options",
    "bandwidth",
    "cap",
    "check_inputs",
    "check_map_options",
    "check_object_options",
    "check_out",
    "defaults",
    "depth_options",
    "device",
    "fraction",
    "kernel_spec",
    "map_options",
    "map_params",
    "natural",
    "non_negative",
    "object_options",
    "positive",
    "positive_int",
    "read_object",
]

#: The files :func:`gpmap3d.outputs.run_mapping` writes into ``--out`` (``map``, ``demo``).
MAPPING_FILES = (
    "mesh.ply",
    "occupancy.npz",
    "map.gpmap",
    "occupied.png",
    "mesh.png",
    "summary.json",
)


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line, ``PROG: error: MESSAGE`` (exit 2),
    like the library errors :func:`gpmap3d.cli.main` prints; ``--help`` shows the usage."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _number(convert: Callable[[str], Any], ok: Callable[[Any], bool], need: str):
    def parse(text: str):
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {need}, got {text!r}") from None
        if not ok(value):
            raise argparse.ArgumentTypeError(f"must be {need}, got {text}")
        return value

    parse.__name__ = need  # argparse names the type in some messages
    return parse


def _finite(v: float) -> bool:
    return v == v and abs(v) != float("inf")


#: Argument types: ``positive`` (a finite number > 0), ``non_negative`` (≥ 0),
#: ``fraction`` (in (0, 1]), ``positive_int`` (≥ 1), ``natural`` (an integer ≥ 0).
positive = _number(float, lambda v: _finite(v) and v > 0, "a positive number")
non_negative = _number(float, lambda v: _finite(v) and v >= 0, "a non-negative number")
fraction = _number(float, lambda v: 0 < v <= 1, "a number in (0, 1]")
positive_int = _number(int, lambda v: v >= 1, "an integer of at least 1")
natural = _number(int, lambda v: v >= 0, "a non-negative integer")


def device(text: str) -> str:
    """A torch device gpmap3d runs on (:func:`gpmap3d._validation.check_device`)."""
    try:
        check_device(text)
    except InputError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def kernel_spec(text: str) -> str:
    """A kernel spec string (:func:`gpmap3d.kernels.make_kernel`)."""
    try:
        make_kernel(text)
    except InputError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def check_out(out: str, files: Iterable[str] = (), option: str = "--out") -> Path:
    """Check the output directory ``out`` before any work: a directory or creatable
    (:func:`~gpmap3d._validation.check_output_dir`), and each of ``files`` already in it
    replaceable (:func:`~gpmap3d._validation.check_output_file`).

    Raises
    ------
    InputError
    """
    path = check_output_dir(out, option)
    if path.is_dir():
        for name in files:
            if (path / name).exists() or (path / name).is_symlink():
                check_output_file(path / name, option)
    return path


def check_inputs(*paths: str | None, option: str = "input", directory: bool = False) -> None:
    """Check that each given input file (or ``directory``) exists, before any work.

    Raises
    ------
    FileFormatError
        Naming the option and the path.
    """
    for p in paths:
        if p is None:
            continue
        ok = Path(p).is_dir() if directory else Path(p).is_file()
        if not ok:
            what = "directory" if directory else "file"
            if Path(p).exists():
                raise FileFormatError(f"{option} {p}: not a {what}")
            raise FileFormatError(f"{option} {p}: no such {what}")


EPILOG = """examples:
  gpmap3d demo --out demo_out
  gpmap3d map scan0.ply scan1.ply --origin 0 0 1.3 --out my_map
  gpmap3d map --sequence scans.yaml --resolution 0.05 --block-size 0.5 --fit --out my_map
  gpmap3d map --depth ../shared/data/3dmatch_seq01 --stride 8 --resolution 0.02 \\
      --block-size 0.2 --gap 0.02 --out room_map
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

    opt("resolution", "cell edge, metres", type=positive)
    opt("block_size", "block edge, metres, a multiple of the resolution", type=positive)
    opt("kernel", "kernel spec", type=kernel_spec)
    # The hyperparameters default to the library's scale-aware values for the grid
    # (Hyperparameters.for_grid): passing the paper's bunny values would fix them at 2 mm.
    for name, text in (
        ("sigma_f", "signal std"),
        ("ell_m", "Matérn length-scale, m"),
        ("ell_s", "sparse-kernel support, m"),
        ("noise_std", "noise std, m"),
    ):
        g.add_argument(
            "--" + name.replace("_", "-"),
            default=overrides.get(name),
            type=positive,
            help=text + " (default: scaled to the grid, Hyperparameters.for_grid)",
        )
    opt("gap", "hit-to-empty-point distance, m; None: half a cell", type=positive)
    opt("max_points_per_gp", "largest local GP, or 'none'", type=cap)
    opt("update", "BCM update", choices=("cell", "block"))
    opt("fusion", "fusion of the chunks' predictions", choices=FUSIONS)
    opt("chunking", "split of large extended blocks", choices=CHUNKINGS)
    opt("seed", "random seed", type=natural)
    opt("device", "torch device: cpu or cuda[:N]", type=device)
    g.add_argument(
        "--dtype",
        choices=("float64", "float32"),
        default=d["dtype"],
        help="precision (default: float32 for cell updates, float64 for block updates)",
    )
    g.add_argument(
        "--no-ray-evidence",
        dest="ray_evidence",
        action="store_false",
        help="occupancy from the field alone (the paper's PLSC), without the rays' "
        "free-space counts",
    )
    g.add_argument(
        "--fit", action="store_true", help="train the hyperparameters on the scans first"
    )
    o = p.add_argument_group("output")
    o.add_argument("--out", required=True, help="output directory (created)")
    o.add_argument("--no-progress", action="store_true", help="no progress bar")
    o.add_argument("--no-pictures", action="store_true", help="skip the PNG pictures")


def depth_options(p: argparse.ArgumentParser) -> None:
    """``--depth DIR`` and its options (:func:`gpmap3d.sensors.open_depth_folder`)."""
    d = defaults(open_depth_folder)
    g = p.add_argument_group("depth images")
    g.add_argument(
        "--depth",
        metavar="DIR",
        help="map the depth frames of a folder (3DMatch / 7-Scenes or TUM RGB-D layout)",
    )
    g.add_argument("--layout", choices=LAYOUTS, help="folder layout (default: detected)")
    g.add_argument(
        "--intrinsics",
        metavar="FILE",
        help="camera intrinsics: 3DMatch camera-intrinsics.txt, or TUM JSON/YAML with "
        "fx, fy, cx, cy (default: the folder's)",
    )
    g.add_argument(
        "--stride",
        type=positive_int,
        default=d["stride"],
        help="use every N-th pixel row and column (default %(default)s)",
    )
    g.add_argument(
        "--max-range",
        type=positive,
        default=d["max_range"],
        help="drop returns farther than this from the camera or LiDAR, metres (default: keep all)",
    )


def bag_options(p: argparse.ArgumentParser) -> None:
    """``--bag FILE`` and its options (:func:`gpmap3d.sensors.bags.open_bag`)."""
    d = defaults(open_bag)
    g = p.add_argument_group("ROS bags (the 'ros' extra)")
    g.add_argument(
        "--bag",
        metavar="FILE",
        help="map the PointCloud2 messages of a ROS 1 .bag or ROS 2 .db3 / .mcap bag",
    )
    g.add_argument("--cloud-topic", metavar="T", help="the sensor_msgs/PointCloud2 topic")
    g.add_argument(
        "--pose-topic",
        metavar="P",
        help="PoseStamped / PoseWithCovarianceStamped / Odometry topic: the sensor's pose "
        "in the world (nearest in time)",
    )
    g.add_argument(
        "--frame",
        metavar="F",
        help="world frame of /tf and /tf_static, e.g. map or odom (transforms chained from "
        "the cloud's frame, interpolated in time)",
    )
    g.add_argument(
        "--pose-tolerance",
        type=non_negative,
        default=d["tolerance"],
        help="largest time between a cloud and its pose, seconds (default %(default)s)",
    )


def map_params(args: argparse.Namespace) -> dict[str, Any]:
    """:class:`~gpmap3d.GPMap` constructor arguments from the options of :func:`map_options`."""
    return {
        "resolution": args.resolution,
        "block_size": args.block_size,
        "kernel": args.kernel,
        "hyperparameters": {
            k: getattr(args, k) for k in HYPERPARAMETER_NAMES if getattr(args, k) is not None
        },
        "gap": args.gap,
        "max_points_per_gp": args.max_points_per_gp,
        "update": args.update,
        "fusion": args.fusion,
        "chunking": args.chunking,
        "ray_evidence": args.ray_evidence,
        "seed": args.seed,
        "device": args.device,
        "dtype": args.dtype,
    }


def check_map_options(args: argparse.Namespace) -> GPMap:
    """Build (and drop) an empty map from the options, so that combinations the types
    cannot check (block size a multiple of the resolution, kernel support) fail before
    any work."""
    return GPMap(**map_params(args))


def object_options(p: argparse.ArgumentParser) -> None:
    """The input object and output options of ``reconstruct`` and ``study``."""
    d = defaults(load_object)
    p.add_argument(
        "object", help="mesh (OBJ/OFF/STL/PLY with faces) or point cloud (PLY/PCD/XYZ/NPY)"
    )
    p.add_argument("--out", required=True, help="output directory (created)")
    p.add_argument(
        "--points",
        type=positive_int,
        default=d["n_points"],
        help="points sampled from a mesh (default %(default)s)",
    )
    p.add_argument("--reference", help="ground-truth mesh (default: the input, if it is a mesh)")
    p.add_argument(
        "--normals",
        action="store_true",
        help="use the mesh's normals (default: estimate them from the points)",
    )
    p.add_argument("--seed", type=natural, default=d["seed"])
    p.add_argument("--no-pictures", action="store_true")
    p.add_argument("--no-progress", action="store_true")


def check_object_options(args: argparse.Namespace) -> None:
    """Check the paths of :func:`object_options` before any work."""
    check_out(args.out)
    check_inputs(args.object, option="object")
    check_inputs(args.reference, option="--reference")


def read_object(args: argparse.Namespace):
    """The :class:`~gpmap3d.gpis.objects.ObjectData` named by :func:`object_options`."""
    return load_object(args.object, n_points=args.points, seed=args.seed, reference=args.reference)
