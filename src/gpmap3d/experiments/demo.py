"""``gpmap3d demo``: map the built-in analytic scene and score the mesh against it.

The scene (:func:`gpmap3d.datasets.synthetic.demo_scene`: a sphere, a box and a
cylinder) is scanned by ray casting from around it, mapped scan by scan with
:func:`gpmap3d.outputs.run_mapping`, and, since its signed distance is known exactly,
the mesh is scored against the true surface.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from ..datasets import synthetic
from ..outputs import run_mapping
from ..types import Mesh

__all__ = ["SCENE_DESCRIPTION", "mesh_error", "run_demo"]


SCENE_DESCRIPTION = "built-in demo scene (sphere, box, cylinder)"


def mesh_error(scene: synthetic.Scene, mesh: Mesh) -> dict[str, float]:
    """Distance of the mesh vertices to the scene's true surface, metres.

    Parameters
    ----------
    scene : Scene
        Analytic scene; ``|scene.signed_distance|`` is the exact distance to its surface
        outside the shapes and where they do not overlap.
    mesh : Mesh
        Vertices (V, 3), metres.

    Returns
    -------
    dict
        ``median``, ``p95`` and ``max`` of the vertex distances (all 0 for an empty mesh).
    """
    v = np.asarray(mesh.vertices, dtype=np.float64)
    err = np.abs(scene.signed_distance(v)) if len(v) else np.zeros(1)
    return {
        "median": float(np.median(err)),
        "p95": float(np.percentile(err, 95)),
        "max": float(err.max()),
    }


def run_demo(
    out: str | os.PathLike,
    *,
    n_scans: int = 6,
    n_rays: int = 80,
    noise_std: float = 2e-4,
    seed: int = 0,
    params: Mapping[str, Any] | None = None,
    fit: bool = False,
    pictures: bool = True,
    config: dict | None = None,
    log: Callable[[str], None] | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Scan the demo scene, map it and write the outputs of :func:`~gpmap3d.outputs.run_mapping`.

    Parameters
    ----------
    out : path
        Output directory (created).
    n_scans : int
        Scans, from a ring around the scene, alternately above and below it.
    n_rays : int
        Rays per axis of each scan (``n_rays²`` rays).
    noise_std : float
        Gaussian range noise, metres.
    seed : int
        Seeds the scan noise, and the map's chunking unless ``params`` sets ``seed``.
    params : mapping, optional
        :class:`~gpmap3d.GPMap` constructor arguments; the defaults are the map's.
    fit : bool
        Train the hyperparameters on the scans first.
    pictures : bool
        Also write the PNG pictures.
    config : dict, optional
        Recorded as ``summary["config"]`` (default: these arguments), with the scene.
    log, progress : callable, optional
        As in :func:`~gpmap3d.outputs.run_mapping`.

    Returns
    -------
    dict
        The summary of :func:`~gpmap3d.outputs.write_map_outputs` plus ``mesh_error_m``
        (:func:`mesh_error`), as written to ``summary.json``.
    """
    params = {"seed": seed, **(params or {})}
    if config is None:
        config = {"n_scans": n_scans, "n_rays": n_rays, "noise_std": noise_std, **params}
        config["fit"] = fit
    scene = synthetic.demo_scene()
    scans = synthetic.demo_scans(
        scene, n_scans=n_scans, n_rays=(n_rays, n_rays), noise_std=noise_std, seed=seed
    )
    return run_mapping(
        scans,
        out,
        params=params,
        fit=fit,
        config={**config, "scene": SCENE_DESCRIPTION},
        pictures=pictures,
        mesh_summary=lambda mesh: {"mesh_error_m": mesh_error(scene, mesh)},
        log=log,
        progress=progress,
    )
