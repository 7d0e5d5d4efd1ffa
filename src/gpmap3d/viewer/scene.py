"""What the viewer shows of a map or an implicit surface: :class:`ViewerScene`.

:func:`scene_of` reads a :class:`~gpmap3d.GPMap` or a fitted
:class:`~gpmap3d.gpis.GPIS` through their public methods only (by duck typing: this
package is imported by both classes, so it imports neither), and fits the mesh and the
cells into the viewer's budgets (:mod:`gpmap3d.viewer.decimate`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..exceptions import InputError, NotFittedError
from ..types import Mesh
from .decimate import decimate_mesh, subsample

__all__ = ["GPIS_CELL_FACTOR", "ViewerScene", "scene_of"]

#: The cells drawn of a GPIS: its grid at this many times :meth:`GPIS.default_resolution`.
GPIS_CELL_FACTOR = 2.0


@dataclasses.dataclass
class ViewerScene:
    """Everything one viewer page draws, in world coordinates (metres).

    Attributes
    ----------
    kind : str
        "GPMap" or "GPIS".
    mesh : Mesh
        The surface, within the triangle budget; ``vertex_variance`` in m².
    cells : (C, 3) float64 ndarray
        Centres of the occupied cells drawn, metres (within the point budget).
    cell_variance : (C,) float64 ndarray
        Their variance, m².
    cell_size : float
        Edge of a cell, metres (the size of a drawn point).
    origins : (S, 3) float64 ndarray
        Scan origins / camera centres, metres (none for a GPIS).
    parameters : dict
        Name -> value shown in the parameter panel.
    notes : list of str
        Lines shown under the title (decimation, what the cells are).
    cells_label : str
        What a drawn point is, for the legend.
    """

    kind: str
    mesh: Mesh
    cells: np.ndarray
    cell_variance: np.ndarray
    cell_size: float
    origins: np.ndarray
    parameters: dict
    notes: list
    cells_label: str


def _is_gpmap(obj) -> bool:
    return all(hasattr(obj, a) for a in ("known_cells", "block_keys", "mesh", "resolution"))


def _is_gpis(obj) -> bool:
    return all(hasattr(obj, a) for a in ("grid", "mesh", "fit", "default_resolution"))


def _fit_budgets(mesh: Mesh, xyz, var, max_triangles: int, max_points: int):
    """The mesh and cells within the budgets, and the notes that say what was cut."""
    dec = decimate_mesh(mesh, max_triangles)
    keep = subsample(len(xyz), max_points)
    notes = []
    if dec.decimated:
        how = f"vertex clustering in {dec.cell:.3g} m cells" if dec.cell else "least variance"
        notes.append(
            f"Mesh decimated to {len(dec.mesh.faces):,} of {dec.n_faces_in:,} triangles "
            f"(budget {max_triangles:,}; {how})."
        )
    if len(keep) < len(xyz):
        notes.append(
            f"Showing a random {len(keep):,} of {len(xyz):,} occupied cells "
            f"(budget {max_points:,} points)."
        )
    return dec.mesh, xyz[keep], var[keep], notes


def _gpmap_scene(m, max_triangles: int, max_points: int) -> ViewerScene:
    if not m.n_blocks:
        raise NotFittedError("the map holds no data yet: call update() before viewing it")
    mesh = m.mesh()
    cells, p = m.known_cells()
    occupied = p > 0.5
    mesh, xyz, var, notes = _fit_budgets(
        mesh, cells.xyz[occupied], cells.var[occupied], max_triangles, max_points
    )
    origins = np.asarray(getattr(m, "scan_origins", np.zeros((0, 3))), np.float64).reshape(-1, 3)
    hp = m.hyperparameters
    params = {
        "resolution (cell edge)": f"{m.resolution:g} m",
        "block size": f"{m.block_size:g} m",
        "kernel": m.kernel.spec,
        **{k: f"{v:.4g} m" for k, v in hp.items()},
        "update / fusion": f"{m.update_mode} / {m.fusion}",
        "dtype": str(m.dtype).replace("torch.", ""),
        "scans": m.n_updates,
        "blocks": m.n_blocks,
        "cells": m.n_cells,
        "occupied known cells": int(occupied.sum()),
        "mesh variance threshold": f"{m.surface_variance():.3g} m²",
        "unknown above": f"{m.unknown_variance():.3g} m²",
        "PLSC α, β": f"{m.occupancy_alpha:.4g} 1/m, {m.occupancy_beta:.4g}",
    }
    label = "occupied cells (p > 0.5, variance below the unknown threshold)"
    return ViewerScene("GPMap", mesh, xyz, var, m.resolution, origins, params, notes, label)


def _gpis_scene(g, max_triangles: int, max_points: int) -> ViewerScene:
    if not hasattr(g, "normalisation_"):
        raise NotFittedError("this GPIS is not fitted yet: call fit() before viewing it")
    mesh = g.mesh()
    # Cells: the posterior grid at twice the mesh's default cell (an eighth of the cells:
    # the inside of an object is seen through the mesh anyway).
    grid = g.grid(GPIS_CELL_FACTOR * g.default_resolution())
    inside = grid.occupancy > 0.5
    mesh, xyz, var, notes = _fit_budgets(
        mesh, grid.xyz[inside], grid.var[inside], max_triangles, max_points
    )
    hp = g.hyperparameters_
    noise = ", ".join(f"{k}: {v:.3g}" for k, v in hp.get("noise_std", {}).items())
    params = {
        "model": g.model,
        "kernel": str(g.kernel_) if hasattr(g, "kernel_") else str(g.kernel),
        "inducing inputs": "—" if g.inducing_points_ is None else len(g.inducing_points_),
        "object points": g.n_points_,
        "training inputs": g.n_train_,
        "topology": ", ".join(g.topology_modes_),
        **{k: f"{v:.4g}" for k, v in hp.items() if isinstance(v, int | float)},
        "noise std": noise,
        "grid cell": f"{grid.resolution:.3g}",
        "fit time": f"{g.fit_seconds_:.2f} s",
    }
    notes = [*notes, "Lengths in the input's units (m for a metric cloud)."]
    label = "inside cells (p(inside) > 0.5) of the posterior grid"
    return ViewerScene(
        "GPIS", mesh, xyz, var, grid.resolution, np.zeros((0, 3)), params, notes, label
    )


def scene_of(obj, *, max_triangles: int, max_points: int) -> ViewerScene:
    """The :class:`ViewerScene` of a map or a fitted implicit surface.

    Parameters
    ----------
    obj : GPMap or GPIS
        A map holding data, or a fitted GPIS.
    max_triangles, max_points : int
        Budgets of the mesh (triangles) and of the drawn cells (points).

    Raises
    ------
    InputError
        ``obj`` is neither.
    NotFittedError
        An empty map or an unfitted GPIS.
    """
    if _is_gpmap(obj):
        return _gpmap_scene(obj, max_triangles, max_points)
    if _is_gpis(obj):
        return _gpis_scene(obj, max_triangles, max_points)
    raise InputError(f"the viewer shows a GPMap or a fitted GPIS, got {type(obj).__name__}")
