"""``gpmap3d merge``: fuse saved maps of the same grid into one (``GPMap.merge``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from .._validation import check_output_file
from ..exceptions import FileFormatError
from ..gpmap import GPMap


def add_parser(sub) -> None:
    p = sub.add_parser(
        "merge",
        help="fuse maps of the same grid, kernel and hyperparameters (e.g. several sessions)",
        description="Read two or more .gpmap files of the same grid, kernel and "
        "hyperparameters, fuse them in information form (the map of all their scans) "
        "and write the result.",
    )
    p.add_argument("maps", nargs="+", help="two or more .gpmap files")
    p.add_argument("--out", required=True, help="the merged map, a .gpmap file")


def run(args: argparse.Namespace) -> int:
    if len(args.maps) < 2:
        raise FileFormatError("merge needs at least two maps")
    for path in args.maps:
        if not Path(path).is_file():
            raise FileFormatError(f"{path}: no such map file")
    check_output_file(args.out, "--out")
    merged = GPMap.load(args.maps[0])
    for path in args.maps[1:]:
        merged.merge(GPMap.load(path))
    print(f"wrote {merged.save(args.out)} ({merged.n_blocks} blocks, {merged.n_updates} scans)")
    return 0
