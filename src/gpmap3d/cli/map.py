"""``gpmap3d map``: map scan files or a sequence file (:func:`gpmap3d.outputs.run_mapping`)."""

from __future__ import annotations

import argparse

from ..exceptions import InputError
from ..io import read_sequence
from ..io.sequence import load_scan
from ..outputs import run_mapping
from ..sensors.bags import open_bag
from ..sensors.folders import open_depth_folder
from .options import (
    EPILOG,
    MAPPING_FILES,
    bag_options,
    check_inputs,
    check_map_options,
    check_out,
    depth_options,
    map_options,
    map_params,
)
from .progress import Status


def add_parser(sub) -> None:
    p = sub.add_parser(
        "map",
        help="map scan files",
        description="Build a map from scan files (PLY/PCD/XYZ/NPY), a sequence file, a "
        "folder of depth images or a ROS bag.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("files", nargs="*", help="scan files, mapped in the order given")
    p.add_argument("--sequence", help="JSON/YAML sequence file listing scans and origins")
    p.add_argument(
        "--resume",
        metavar="MAP",
        help="continue a saved map (.gpmap) with these scans; its parameters are kept and "
        "the map options below are ignored",
    )
    p.add_argument(
        "--origin",
        type=float,
        nargs=3,
        metavar=("X", "Y", "Z"),
        help="sensor origin of every scan file (else taken from the files)",
    )
    depth_options(p)
    bag_options(p)
    map_options(p)
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the local GPs on a Dask cluster, e.g. tcp://HOST:8786",
    )


def run(args: argparse.Namespace) -> int:
    if bool(args.files) + bool(args.sequence) + bool(args.depth) + bool(args.bag) != 1:
        raise InputError(
            "give scan files or --sequence FILE or --depth DIR or --bag FILE (one of them)"
        )
    if args.bag and not args.cloud_topic:
        raise InputError("--bag needs --cloud-topic T (a sensor_msgs/PointCloud2 topic)")
    check_out(args.out, MAPPING_FILES)
    check_inputs(*args.files, option="scan")
    check_inputs(args.sequence, option="--sequence")
    check_inputs(args.depth, option="--depth", directory=True)
    check_inputs(args.intrinsics, option="--intrinsics")
    check_inputs(args.resume, option="--resume")
    if args.resume is None:  # a resumed map keeps its own parameters
        check_map_options(args)
    if args.bag:  # poses read first, clouds one at a time as they are mapped
        scans = open_bag(
            args.bag,
            args.cloud_topic,
            pose_topic=args.pose_topic,
            frame=args.frame,
            max_range=args.max_range,
            tolerance=args.pose_tolerance,
        )
    elif args.depth:  # frames are read one at a time, as they are mapped
        scans = open_depth_folder(
            args.depth,
            args.layout,
            intrinsics=args.intrinsics,
            stride=args.stride,
            max_range=args.max_range,
        )
    elif args.sequence:
        scans = read_sequence(args.sequence)
    else:
        scans = [load_scan(f, args.origin) for f in args.files]
    with Status("mapping", enabled=not args.no_progress) as status:
        summary = run_mapping(
            scans,
            args.out,
            params=map_params(args),
            resume=args.resume,
            executor=args.scheduler,
            fit=args.fit,
            config={
                **vars(args),
                "inputs": args.files or [args.sequence or args.depth or args.bag],
            },
            pictures=not args.no_pictures,
            log=status.note,
            progress=status,
        )
    print_summary(summary, args.out)
    return 0


def print_summary(summary: dict, out: str) -> None:
    """The lines printed after a mapping run (``map`` and ``demo``)."""
    print(
        f"{summary['scans']} scans, {summary['blocks']} blocks, {summary['cells']} cells, "
        f"{summary['occupied_cells']} occupied"
    )
    print(
        "seconds per scan: "
        + " ".join(f"{t:.2f}" for t in summary["seconds_per_scan"])
        + f"  (total {summary['total_seconds']:.2f} s)"
    )
    print(f"mesh: {summary['mesh_vertices']} vertices, {summary['mesh_faces']} faces")
    print(f"wrote {', '.join(summary['files'])} to {out}")
