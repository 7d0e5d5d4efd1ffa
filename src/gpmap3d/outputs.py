"""A mapping run (scans → map → files) and the files it writes: mesh, occupancy grid,
pictures, the map itself and a summary. Used by ``gpmap3d map`` and ``gpmap3d demo``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .gpmap import GPMap
from .io import write_json, write_mesh_ply, write_occupancy
from .types import Mesh, UpdateStats
from .viz import plot_cells, plot_mesh

__all__ = ["run_mapping", "write_map_outputs"]


def run_mapping(
    scans: Sequence[tuple[np.ndarray, np.ndarray]],
    out: str | os.PathLike,
    *,
    params: Mapping[str, Any] | None = None,
    resume: str | os.PathLike | None = None,
    executor=None,
    fit: bool = False,
    config: dict | None = None,
    pictures: bool = True,
    mesh_summary: Callable[[Mesh], dict] | None = None,
    log: Callable[[str], None] | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Map scans one by one and write the outputs (:func:`write_map_outputs`).

    Parameters
    ----------
    scans : sequence of ((N, 3) ndarray, (3,) ndarray)
        Hits and sensor origin of each scan, world frame, metres; mapped in this order.
    out : path
        Output directory (created).
    params : mapping, optional
        :class:`~gpmap3d.GPMap` constructor arguments (default: its defaults).
    resume : path, optional
        Continue this saved map (``.gpmap``) instead; its parameters are kept and only
        ``params["device"]`` is used.
    executor : dask Client or address, optional
        Run the local GPs on a Dask cluster.
    fit : bool
        Train the hyperparameters on ``scans`` first (:meth:`GPMap.fit_hyperparameters`).
    config : dict, optional
        Recorded as ``summary["config"]``.
    pictures : bool
        Also write the PNG pictures.
    mesh_summary : callable, optional
        ``mesh_summary(mesh)`` returns entries added to the summary (e.g. a mesh error).
    log : callable, optional
        Called with a message worth keeping: the resumed map, the trained hyperparameters.
    progress : callable, optional
        Called with a short status message after each scan.

    Returns
    -------
    dict
        The summary written to ``summary.json``.
    """
    say, note = progress or (lambda msg: None), log or (lambda msg: None)
    params = dict(params or {})
    if resume is not None:
        m = GPMap.load(resume, device=params.get("device", "cpu"), executor=executor)
        note(f"resuming {resume}: {m.n_updates} scans, {m.n_blocks} blocks")
    else:
        m = GPMap(**params, executor=executor)
    if fit:
        t0 = time.perf_counter()
        hp = m.fit_hyperparameters(scans).hyperparameter_fit_.hyperparameters
        note(
            f"trained hyperparameters in {time.perf_counter() - t0:.1f} s: "
            + ", ".join(f"{k}={v:.4g}" for k, v in hp.items())
        )
    stats = []
    for i, (points, origin) in enumerate(scans, 1):
        stats.append(m.update(points, origin).last_update_)
        say(f"scan {i}/{len(scans)}: {m.n_blocks} blocks, last {stats[-1].seconds:.2f} s")
    return write_map_outputs(
        m, out, stats, config=config, pictures=pictures, mesh_summary=mesh_summary
    )


def write_map_outputs(
    m: GPMap,
    out: str | os.PathLike,
    stats: list[UpdateStats],
    *,
    config: dict | None = None,
    pictures: bool = True,
    mesh_summary: Callable[[Mesh], dict] | None = None,
) -> dict:
    """Write ``mesh.ply``, ``occupancy.npz``, ``map.gpmap``, ``occupied.png``, ``mesh.png``
    and ``summary.json``.

    ``stats`` are the :class:`~gpmap3d.types.UpdateStats` of the run's updates; ``config``
    is recorded as ``summary["config"]``; ``mesh_summary(mesh)`` returns entries added to
    the summary after it. Returns the summary (cells, blocks, time per scan, mesh size,
    paths).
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
    if mesh_summary is not None:
        summary.update(mesh_summary(mesh))
    write_json(out / "summary.json", summary)
    return summary
