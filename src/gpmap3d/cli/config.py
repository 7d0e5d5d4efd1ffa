"""``gpmap3d config``: the default map parameters and numerical settings, as JSON."""

from __future__ import annotations

import argparse
import dataclasses
import json

from ..config import settings
from ..gpmap import GPMap
from ..io.mapfile import map_params


def add_parser(sub) -> None:
    sub.add_parser("config", help="print the default map parameters and numerical settings as JSON")


def run(args: argparse.Namespace) -> int:
    # The same parameters a map file stores, so the two never disagree.
    defaults = map_params(GPMap())
    print(json.dumps({"map": defaults, "settings": dataclasses.asdict(settings)}, indent=2))
    return 0
