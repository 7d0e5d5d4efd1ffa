"""The files a mapping run writes: mesh, occupancy grid, pictures and a summary."""

from __future__ import annotations

import os
from pathlib import Path

from .gpmap import GPMap
from .io import write_json, write_mesh_ply, write_occupancy
from .types import UpdateStats
from .viz import plot_cells, plot_mesh

__all__ = ["write_map_outputs"]


def write_map_outputs(
    m: GPMap,
    out: str | os.PathLike,
    stats: list[UpdateStats],
    *,
    config: dict | None = None,
    pictures: bool = True,
) -> dict:
    """Write ``mesh.ply``, ``occupancy.npz``, ``map.gpmap``, ``occupied.png``, ``mesh.png``
    and ``summary.json``.

    Returns the summary (cells, blocks, time per scan, mesh size, paths).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    mesh = m.mesh()
    write_mesh_ply(out / "mesh.ply", mesh)
    cells = m.cells()
    p = m.occupancy(cells.xyz)
    write_occupancy(
        out / "occupancy.npz",
        cells.xyz,
        cells.mean,
        cells.var,
        p,
        resolution=m.resolution,
        block_size=m.block_size,
    )
    occupied = (p > 0.5) & (cells.var <= m.surface_variance())
    m.save(out / "map.gpmap")  # resumable: `gpmap3d map --resume`, `gpmap3d export`
    files = ["mesh.ply", "occupancy.npz", "map.gpmap"]
    if pictures:
        plot_cells(
            cells.xyz[occupied],
            cells.var[occupied],
            out / "occupied.png",
            title=f"occupied cells (p > 0.5, variance ≤ {m.surface_variance():.2g} m²), "
            "coloured by variance",
        )
        if len(mesh.faces):
            plot_mesh(mesh, out / "mesh.png", title="GP mesh coloured by vertex variance")
            files.append("mesh.png")
        files.append("occupied.png")
    summary = {
        "scans": len(stats),
        "blocks": m.n_blocks,
        "cells": m.n_cells,
        "occupied_cells": int(occupied.sum()),
        "mesh_vertices": len(mesh.vertices),
        "mesh_faces": len(mesh.faces),
        "seconds_per_scan": [s.seconds for s in stats],
        "total_seconds": float(sum(s.seconds for s in stats)),
        "hyperparameters": m.hyperparameters,
        "updates": [s.as_dict() for s in stats],
        "files": [*files, "summary.json"],
    }
    if config is not None:
        summary["config"] = config
    write_json(out / "summary.json", summary)
    return summary
