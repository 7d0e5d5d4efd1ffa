"""``gpmap3d config``: the default map parameters and numerical settings, as JSON."""

from __future__ import annotations

import argparse
import dataclasses
import json

from ..config import settings
from ..gpmap import GPMap


def add_parser(sub) -> None:
    sub.add_parser("config", help="print the default map parameters and numerical settings as JSON")


def run(args: argparse.Namespace) -> int:
    m = GPMap()
    defaults = {
        "resolution": m.resolution,
        "block_size": m.block_size,
        "kernel": m.kernel.spec,
        "hyperparameters": m.hyperparameters,
        "gap": m.gap,
        "max_points_per_gp": m.max_points_per_gp,
        "update": m.update_mode,
        "seed": m.seed,
        "occupancy_alpha": m.occupancy_alpha,
        "occupancy_beta": m.occupancy_beta,
    }
    print(json.dumps({"map": defaults, "settings": dataclasses.asdict(settings)}, indent=2))
    return 0
