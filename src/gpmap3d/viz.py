"""Pictures (PNG, matplotlib Agg): point sets and meshes, coloured by a value such as variance.

``plot_panels`` draws several 3-D panels side by side, each a stack of layers (points
coloured by a value with a shared scale, or in one colour); ``plot_cells`` and
``plot_mesh`` are the common cases. ``up`` selects the world axis drawn vertically
(the bunny's is y).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence

import numpy as np

from .io._atomic import atomic_write
from .types import Mesh

__all__ = ["Layer", "plot_cells", "plot_curves", "plot_mesh", "plot_panels"]

_VIEWS = ((25.0, -60.0), (25.0, 120.0), (-30.0, 30.0))


@dataclasses.dataclass
class Layer:
    """Points to draw: coloured by ``values`` (with the figure's colour map) or in ``colour``."""

    xyz: np.ndarray
    values: np.ndarray | None = None
    colour: str = "0.6"
    size: float = 1.5
    alpha: float = 1.0


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _display(xyz: np.ndarray, up: str) -> tuple[np.ndarray, tuple[str, str, str]]:
    """Permute coordinates so that world axis ``up`` is drawn vertically."""
    if up == "z":
        return xyz, ("x", "y", "z")
    if up == "y":  # right-handed: (x, y, z) -> (z, x, y)
        return xyz[..., [2, 0, 1]], ("z", "x", "y")
    raise ValueError(f"`up` must be 'y' or 'z', got {up!r}")


def _axes(ax, lo, hi, names, units: str = "m") -> None:
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(np.maximum(hi - lo, 1e-9))
    for setter, n in zip((ax.set_xlabel, ax.set_ylabel, ax.set_zlabel), names, strict=True):
        setter(f"{n} ({units})" if units else n, fontsize=8)
    ax.tick_params(labelsize=6)


def _save(fig, plt, path) -> None:
    with atomic_write(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", bbox_inches="tight")
    plt.close(fig)


def _colour_range(values: list[np.ndarray], vmin, vmax) -> tuple[float, float]:
    allv = (
        np.concatenate([v for v in values if len(v)])
        if any(len(v) for v in values)
        else np.zeros(1)
    )
    lo = float(np.min(allv)) if vmin is None else vmin
    hi = float(np.percentile(allv, 99)) if vmax is None else vmax
    return lo, max(hi, lo + 1e-30)


def plot_panels(
    panels: Sequence[tuple],
    path: str | os.PathLike,
    *,
    up: str = "z",
    view: tuple[float, float] = (25.0, -60.0),
    label: str = "",
    cmap: str = "jet",
    vmin: float | None = None,
    vmax: float | None = None,
    suptitle: str = "",
    max_points: int = 60_000,
    seed: int = 0,
) -> None:
    """Draw panels of point layers side by side with one colour scale, into a PNG.

    Parameters
    ----------
    panels : sequence of (title, layers) or (title, layers, (elev, azim))
        A panel's own view overrides ``view``.
    up : {"z", "y"}
        World axis drawn vertically.
    view : (elev, azim)
        Camera angles, degrees.
    label : str
        Colour-bar label (shown when some layer has values).
    vmin, vmax : float, optional
        Colour range (default: minimum and 99th percentile of all values).
    """
    plt = _pyplot()
    rng = np.random.default_rng(seed)
    coloured = [ly.values for p in panels for ly in p[1] if ly.values is not None]
    lo_c, hi_c = _colour_range(coloured, vmin, vmax) if coloured else (0.0, 1.0)
    every = [_display(ly.xyz, up)[0] for p in panels for ly in p[1] if len(ly.xyz)]
    pts = np.concatenate(every) if every else np.zeros((1, 3))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    names = _display(np.zeros((1, 3)), up)[1]
    fig = plt.figure(figsize=(4.2 * len(panels) + 0.8, 4.4), dpi=110)
    sc = None
    for i, panel in enumerate(panels):
        title, layers = panel[0], panel[1]
        elev, azim = panel[2] if len(panel) > 2 else view
        ax = fig.add_subplot(1, len(panels), i + 1, projection="3d")
        for ly in layers:
            xyz, vals = ly.xyz, ly.values
            if len(xyz) > max_points:
                sel = rng.choice(len(xyz), max_points, replace=False)
                xyz, vals = xyz[sel], (None if vals is None else vals[sel])
            d = _display(xyz, up)[0]
            colour = (
                {"c": ly.colour}
                if vals is None
                else {"c": vals, "cmap": cmap, "vmin": lo_c, "vmax": hi_c}
            )
            artist = ax.scatter(
                d[:, 0], d[:, 1], d[:, 2], s=ly.size, alpha=ly.alpha, linewidths=0, **colour
            )
            if vals is not None:
                sc = artist
        _axes(ax, lo, hi, names)
        ax.view_init(elev=elev, azim=azim)
        ax.set_title(title, fontsize=9)
    if sc is not None:
        fig.colorbar(sc, ax=fig.axes, shrink=0.6, label=label)
    if suptitle:
        fig.suptitle(suptitle)
    _save(fig, plt, path)


def plot_cells(
    xyz: np.ndarray,
    values: np.ndarray,
    path: str | os.PathLike,
    *,
    title: str = "",
    label: str = "variance (m²)",
    views=_VIEWS,
    up: str = "z",
    size: float = 1.5,
    max_points: int = 80_000,
) -> None:
    """Cells (N, 3) coloured by ``values`` (N,), seen from several viewpoints, into a PNG."""
    layer = [Layer(np.asarray(xyz), values=np.asarray(values), size=size)]
    plot_panels(
        [("", layer, v) for v in views],
        path,
        up=up,
        label=label,
        suptitle=title,
        max_points=max_points,
    )


def plot_mesh(
    mesh: Mesh,
    path: str | os.PathLike,
    *,
    title: str = "",
    views=_VIEWS,
    up: str = "z",
    units: str = "m",
    max_faces: int = 120_000,
    seed: int = 0,
) -> None:
    """A mesh with faces coloured by the mean variance of their vertices, into a PNG.

    ``units`` labels the axes ("" for unit-less objects).
    """
    import matplotlib.colors as mcolors
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    plt = _pyplot()
    v, f, var = mesh
    if len(f) > max_faces:
        f = f[np.random.default_rng(seed).choice(len(f), max_faces, replace=False)]
    d, names = _display(np.asarray(v), up)
    face_var = var[f].mean(axis=1) if len(f) else np.zeros(0)
    lo_c, hi_c = _colour_range([face_var], None, None)
    norm = mcolors.Normalize(vmin=lo_c, vmax=hi_c)
    cmap = plt.get_cmap("jet")
    fig = plt.figure(figsize=(5.2 * len(views), 5.0), dpi=110)
    for i, (elev, azim) in enumerate(views):
        ax = fig.add_subplot(1, len(views), i + 1, projection="3d")
        if len(f):
            tri = d[f]
            # Lambert shading from the camera, so that the shape reads, times the colour.
            n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
            e, a = np.radians(elev), np.radians(azim)
            light = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
            shade = 0.35 + 0.65 * np.abs(n @ light)
            colours = cmap(norm(face_var))
            colours[:, :3] *= shade[:, None]
            ax.add_collection3d(Poly3DCollection(tri, facecolors=colours, linewidths=0))
            _axes(ax, d.min(axis=0), d.max(axis=0), names, units)
        ax.view_init(elev=elev, azim=azim)
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(
        sm,
        ax=fig.axes,
        shrink=0.6,
        label=f"vertex variance ({units}²)" if units else "vertex variance",
    )
    fig.suptitle(title)
    _save(fig, plt, path)


def plot_curves(
    curves: Sequence[tuple[str, np.ndarray, np.ndarray]],
    path: str | os.PathLike,
    *,
    xlabel: str,
    ylabel: str,
    title: str = "",
    diagonal: bool = False,
) -> None:
    """Line plot of ``(label, x, y)`` curves into a PNG (e.g. ROC curves)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.0, 4.6), dpi=110)
    for label, x, y in curves:
        ax.plot(x, y, label=label, lw=1.6)
    if diagonal:
        ax.plot([0, 1], [0, 1], color="0.7", lw=0.8, ls="--")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    _save(fig, plt, path)
