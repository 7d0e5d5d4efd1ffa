"""The ``gpmap3d`` command: one module per sub-command, each building its parser and
calling the library.

Examples
--------
::

    gpmap3d demo --out demo_out
    gpmap3d map scan0.ply scan1.ply --origin 0 0 1.3 --out my_map
    gpmap3d map --sequence scans.yaml --resolution 0.05 --block-size 0.5 --fit --out my_map
    gpmap3d bunny --data ../shared/data/stanford_bunny --out bunny_out
    gpmap3d config
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from .._version import __version__
from ..exceptions import GPMapError
from . import bunny, cluster, config, demo, export, la3dm, merge, nbv, reconstruct, study, view
from . import map as map_
from .options import EPILOG, OneLineParser

__all__ = ["main", "parser"]

#: Sub-commands in the order of ``gpmap3d --help``; each module has ``add_parser(sub)``
#: and ``run(args) -> int``.
COMMANDS = {
    "demo": demo,
    "map": map_,
    "la3dm": la3dm,
    "bunny": bunny,
    "reconstruct": reconstruct,
    "study": study,
    "cluster": cluster,
    "export": export,
    "view": view,
    "merge": merge,
    "nbv": nbv,
    "config": config,
}


def parser() -> argparse.ArgumentParser:
    """The argument parser of ``gpmap3d`` with all its sub-commands."""
    p = OneLineParser(
        prog="gpmap3d",
        description="Gaussian-process 3-D maps from range scans: occupancy, mesh and variance.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"gpmap3d {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    for command in COMMANDS.values():
        command.add_parser(sub)
    return p


def _error(text: str) -> None:
    """One line on stderr: ``gpmap3d: error: TEXT`` (newlines in TEXT become spaces)."""
    print("gpmap3d: error: " + " ".join(str(text).split()), file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status.

    Every command checks its options and paths before any work. A user error (bad
    options, unreadable input, an output path that cannot be written) prints one line,
    ``gpmap3d: error: ...``, and gives 2 (argparse's own errors exit 2 the same way);
    a system error while working (a full disk) prints one line and gives 1; an
    interrupt gives 130.
    """
    args = parser().parse_args(argv)
    try:
        return COMMANDS[args.command].run(args)
    except GPMapError as exc:
        _error(exc)
        return 2
    except OSError as exc:
        _error(f"{exc.strerror or exc}" + (f": {exc.filename}" if exc.filename else ""))
        return 1
    except KeyboardInterrupt:
        _error("interrupted")
        return 130
