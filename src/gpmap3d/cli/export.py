"""``gpmap3d export``: a saved map to OctoMap, a mesh or a cell cloud (``GPMap.export_*``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from .._validation import check_output_file
from ..exceptions import FileFormatError, InputError
from ..gpmap import GPMap

#: The suffixes each output option takes.
SUFFIXES = {"octomap": (".ot", ".bt"), "mesh": (".ply", ".obj"), "cells": (".ply", ".pcd")}


def add_parser(sub) -> None:
    p = sub.add_parser(
        "export",
        help="export a saved map (map.gpmap) to OctoMap, a mesh or a cell cloud",
        description="Read a map written by `gpmap3d map`/`demo` (OUT/map.gpmap) or "
        "GPMap.save and export it.",
    )
    p.add_argument("map", help="a .gpmap file")
    p.add_argument("--octomap", help="OctoMap file: .ot (probabilities) or .bt (binary)")
    p.add_argument("--mesh", help="mesh file: .ply (with variance) or .obj (colour only)")
    p.add_argument("--cells", help="occupied cells as a point cloud: .ply or .pcd")
    p.add_argument(
        "--all-cells",
        action="store_true",
        help="--cells writes every known cell, not only occupied",
    )


def run(args: argparse.Namespace) -> int:
    if not (args.octomap or args.mesh or args.cells):
        raise InputError("nothing to export: give --octomap, --mesh and/or --cells")
    if not Path(args.map).is_file():
        raise FileFormatError(f"{args.map}: no such map file")
    for name, suffixes in SUFFIXES.items():
        path = getattr(args, name)
        if path is None:
            continue
        if not path.lower().endswith(suffixes):
            raise InputError(f"--{name} {path} must end in {' or '.join(suffixes)}")
        check_output_file(path, f"--{name}")
    m = GPMap.load(args.map)
    if args.octomap:
        print(f"wrote {m.export_octomap(args.octomap)}")
    if args.mesh:
        print(f"wrote {m.export_mesh(args.mesh)}")
    if args.cells:
        print(f"wrote {m.export_cells(args.cells, occupied_only=not args.all_cells)}")
    return 0
