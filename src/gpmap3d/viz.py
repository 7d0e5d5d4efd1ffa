"""Pictures: occupied cells and meshes coloured by variance (PNG, matplotlib Agg)."""

from __future__ import annotations

import os

import numpy as np

from .io._atomic import atomic_write
from .surface import Mesh

__all__ = ["plot_cells", "plot_mesh"]

_VIEWS = ((25.0, -60.0), (25.0, 120.0), (-30.0, 30.0))


def _figure(n_views: int):
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(5.2 * n_views, 5.0), dpi=110)
    return plt, fig


def _equal_axes(ax, xyz: np.ndarray) -> None:
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(np.maximum(hi - lo, 1e-9))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")


def _save(fig, plt, path) -> None:
    with atomic_write(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", bbox_inches="tight")
    plt.close(fig)


def plot_cells(
    xyz: np.ndarray,
    values: np.ndarray,
    path: str | os.PathLike,
    *,
    title: str = "",
    label: str = "variance (m²)",
    max_points: int = 80_000,
    size: float = 1.5,
    views=_VIEWS,
    seed: int = 0,
) -> None:
    """Scatter cells (N, 3) coloured by ``values`` (N,) from several viewpoints into a PNG."""
    plt, fig = _figure(len(views))
    if len(xyz) > max_points:
        sel = np.random.default_rng(seed).choice(len(xyz), max_points, replace=False)
        xyz, values = xyz[sel], values[sel]
    sc = None
    for i, (elev, azim) in enumerate(views):
        ax = fig.add_subplot(1, len(views), i + 1, projection="3d")
        if len(xyz):
            sc = ax.scatter(
                xyz[:, 0],
                xyz[:, 1],
                xyz[:, 2],
                c=values,
                s=size,
                cmap="jet",
                vmin=float(np.min(values)),
                vmax=float(np.percentile(values, 99)),
                linewidths=0,
            )
            _equal_axes(ax, xyz)
        ax.view_init(elev=elev, azim=azim)
    if sc is not None:
        fig.colorbar(sc, ax=fig.axes, shrink=0.6, label=label)
    fig.suptitle(title)
    _save(fig, plt, path)


def plot_mesh(
    mesh: Mesh,
    path: str | os.PathLike,
    *,
    title: str = "",
    views=_VIEWS,
    max_faces: int = 120_000,
    seed: int = 0,
) -> None:
    """Render a mesh with faces coloured by the mean variance of their vertices into a PNG."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    plt, fig = _figure(len(views))
    v, f, var = mesh
    if len(f) > max_faces:
        f = f[np.random.default_rng(seed).choice(len(f), max_faces, replace=False)]
    face_var = var[f].mean(axis=1) if len(f) else np.zeros(0)
    vmax = float(np.percentile(face_var, 99)) if len(f) else 1.0
    import matplotlib.colors as mcolors

    norm = mcolors.Normalize(vmin=float(face_var.min()) if len(f) else 0.0, vmax=vmax)
    cmap = plt.get_cmap("jet")
    for i, (elev, azim) in enumerate(views):
        ax = fig.add_subplot(1, len(views), i + 1, projection="3d")
        if len(f):
            tri = v[f]
            # Simple Lambert shading so the shape reads, times the variance colour.
            n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
            e, a = np.radians(elev), np.radians(azim)
            light = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
            shade = 0.35 + 0.65 * np.abs(n @ light)
            colours = cmap(norm(face_var))
            colours[:, :3] *= shade[:, None]
            ax.add_collection3d(Poly3DCollection(tri, facecolors=colours, linewidths=0))
            _equal_axes(ax, v)
        ax.view_init(elev=elev, azim=azim)
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=fig.axes, shrink=0.6, label="vertex variance (m²)")
    fig.suptitle(title)
    _save(fig, plt, path)
