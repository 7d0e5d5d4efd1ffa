"""The viewer page: one self-contained HTML file (:func:`write_html`).

The page inlines three.js r147 (``build/three.min.js`` and the non-module
``examples/js/controls/OrbitControls.js``, MIT licence, vendored in ``vendor/`` with
its ``LICENSE``), the viewer's script and style (``assets/``) and the data, so it
opens offline from disk. The data is one JSON object in
``<script id="gpmap-data" type="application/json">``; its ``arrays`` are little-endian
typed arrays in base64 (``{"dtype", "shape", "b64"}``; :func:`read_page_data` decodes
them):

- ``vertices`` (V, 3) float32 and ``cells`` (C, 3) float32, ``origins`` (S, 3) float32:
  metres, relative to ``offset`` (3 floats, metres; float32 keeps sub-millimetre
  precision near the scene, not at kilometres from the world origin);
- ``faces`` (F, 3) uint32, sorted by the largest variance of their corners;
- ``vertex_variance`` (V,) and ``cell_variance`` (C,) float32, m², the cells sorted
  increasing.

Sorting makes a variance threshold a prefix of the faces and of the cells, so the
page's slider only sets draw ranges.
"""

from __future__ import annotations

import base64
import html
import json
import re
from importlib import resources
from pathlib import Path

import numpy as np

from .._validation import check_int, check_output_file
from .._version import __version__
from ..exceptions import InputError
from ..io._atomic import atomic_write
from .scene import ViewerScene, scene_of

__all__ = [
    "BACKGROUND",
    "DEFAULT_MAX_POINTS",
    "DEFAULT_MAX_TRIANGLES",
    "read_page_data",
    "render_page",
    "write_html",
]

#: Default budgets: triangles of the mesh and points (cells) drawn.
DEFAULT_MAX_TRIANGLES = 2_000_000
DEFAULT_MAX_POINTS = 1_000_000

#: Canvas background (the browser tests look for pixels of another colour).
BACKGROUND = "#20232a"

_DATA = re.compile(r'<script id="gpmap-data" type="application/json">(.*?)</script>', re.S)


def _asset(*parts: str) -> str:
    return resources.files(__package__).joinpath(*parts).read_text(encoding="utf-8")


def _array(a: np.ndarray, dtype: str) -> dict:
    a = np.ascontiguousarray(a, dtype=np.dtype(dtype).newbyteorder("<"))
    return {"dtype": dtype, "shape": list(a.shape), "b64": base64.b64encode(a).decode("ascii")}


def _colormap() -> np.ndarray:
    """Viridis as (256, 3) uint8."""
    from matplotlib import colormaps

    return np.round(255 * colormaps["viridis"](np.linspace(0, 1, 256))[:, :3]).astype(np.uint8)


def _page_data(scene: ViewerScene, title: str) -> dict:
    mesh = scene.mesh
    pts = [np.asarray(a, np.float64).reshape(-1, 3) for a in (mesh.vertices, scene.cells)]
    allp = np.concatenate([*pts, scene.origins])
    offset = 0.5 * (allp.min(0) + allp.max(0)) if len(allp) else np.zeros(3)
    vvar = np.asarray(mesh.vertex_variance, np.float32)
    faces = np.asarray(mesh.faces, np.int64).reshape(-1, 3)
    order = np.argsort(vvar[faces].max(axis=1), kind="stable") if len(faces) else []
    cvar = np.asarray(scene.cell_variance, np.float32)
    corder = np.argsort(cvar, kind="stable")
    variances = np.concatenate([vvar, cvar]).astype(np.float64)
    positive = variances[variances > 0]
    vrange = [float(positive.min()), float(positive.max())] if len(positive) else [0.0, 0.0]
    # The colour bar spans the 1st to 99th percentile of σ at the mesh's vertices (the
    # cells' where there is no mesh); cells above it take its top colour.
    sigma = np.sqrt(np.clip(vvar if len(vvar) else cvar, 0, None)).astype(np.float64)
    srange = [float(np.percentile(sigma, q)) for q in (1, 99)] if len(sigma) else [0.0, 0.0]
    return {
        "format": "gpmap3d-viewer/1",
        "title": title,
        "kind": scene.kind,
        "unit": "m",
        "offset": [float(x) for x in offset],
        "background": BACKGROUND,
        "cell_size": float(scene.cell_size),
        "variance_range": vrange,
        "sigma_range": srange,
        "parameters": {
            k: v if isinstance(v, int | float) else str(v) for k, v in scene.parameters.items()
        },
        "notes": list(scene.notes),
        "cells_label": scene.cells_label,
        "colormap": _array(_colormap(), "uint8"),
        "arrays": {
            "vertices": _array(pts[0] - offset, "float32"),
            "faces": _array(faces[order], "uint32"),
            "vertex_variance": _array(vvar, "float32"),
            "cells": _array((pts[1] - offset)[corder], "float32"),
            "cell_variance": _array(cvar[corder], "float32"),
            "origins": _array(scene.origins - offset, "float32"),
        },
    }


def render_page(scene: ViewerScene, title: str) -> str:
    """The HTML text of the viewer page of ``scene``."""
    data = json.dumps(_page_data(scene, title), ensure_ascii=False, separators=(",", ":"))
    # Inside <script>, "</script" would end the element and "<!--" change how it is
    # parsed: no "<" at all (JSON's "\u003c" is the same string).
    data = data.replace("<", "\\u003c")
    licence = _asset("vendor", "LICENSE").replace("--", "- -")
    parts = {
        "VERSION": html.escape(__version__),
        "TITLE": html.escape(title),
        "STYLE": _asset("assets", "viewer.css"),
        "DATA": data,
        "THREE": _asset("vendor", "three.min.js"),
        "ORBIT": _asset("vendor", "OrbitControls.js"),
        "APP": _asset("assets", "viewer.js"),
    }
    page = re.sub(r"@([A-Z]+)@", lambda m: parts[m[1]], _asset("assets", "template.html"))
    return page.replace("<head>", f"<head>\n<!-- three.js r147:\n{licence}-->", 1)


def write_html(
    obj,
    path,
    *,
    max_triangles: int = DEFAULT_MAX_TRIANGLES,
    max_points: int = DEFAULT_MAX_POINTS,
    title: str | None = None,
) -> Path:
    """Write a self-contained, offline HTML viewer of a map or an implicit surface.

    The page shows the mesh coloured by the standard deviation at its vertices (with a
    colour bar, mm), the occupied cells as points, the scan origins, a slider on the
    variance (m²) that hides what is above it, a legend and the parameters, with orbit
    controls. It needs no network: three.js is inlined.

    Parameters
    ----------
    obj : GPMap or GPIS
        A map holding data (:class:`~gpmap3d.GPMap`) or a fitted
        :class:`~gpmap3d.gpis.GPIS` (its cells are those of :meth:`GPIS.grid` inside).
    path : path-like
        The ``.html`` file, written atomically.
    max_triangles : int
        Triangle budget: a larger mesh is decimated by vertex clustering
        (:func:`~gpmap3d.viewer.decimate.decimate_mesh`), and the page says so.
    max_points : int
        Point budget: of more occupied cells, a seeded random subset is drawn (noted).
    title : str, optional
        Page title; default "gpmap3d: NAME" with the file's stem.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    InputError
        ``obj`` is neither a map nor a GPIS, a budget is not a positive integer, or
        ``path`` cannot be written (checked before any work).
    NotFittedError
        An empty map or an unfitted GPIS.

    Examples
    --------
    >>> from gpmap3d import GPMap
    >>> from gpmap3d.datasets import synthetic
    >>> scene = synthetic.demo_scene()
    >>> m = GPMap(resolution=0.01, block_size=0.05)
    >>> for points, origin in synthetic.demo_scans(scene, n_scans=2, n_rays=(20, 20)):
    ...     m = m.update(points, origin)
    >>> import tempfile, pathlib
    >>> out = write_html(m, pathlib.Path(tempfile.mkdtemp()) / "map.html")
    >>> out.read_text(encoding="utf-8").startswith("<!DOCTYPE html>")
    True
    """
    max_triangles = check_int(max_triangles, "max_triangles")
    max_points = check_int(max_points, "max_points", minimum=0)
    path = Path(path)
    check_output_file(path)
    if title is not None and not isinstance(title, str):
        raise InputError(f"`title` must be a string, got {title!r}")
    scene = scene_of(obj, max_triangles=max_triangles, max_points=max_points)
    text = render_page(scene, f"gpmap3d: {path.stem}" if title is None else title)
    with atomic_write(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return path


def read_page_data(page: str | Path) -> tuple[dict, dict[str, np.ndarray]]:
    """The data embedded in a viewer page: its JSON object and its decoded arrays.

    Parameters
    ----------
    page : str or Path
        The HTML text, or the path of the file.

    Returns
    -------
    meta : dict
        The JSON object (``arrays`` left encoded).
    arrays : dict of ndarray
        ``vertices``, ``faces``, ``vertex_variance``, ``cells``, ``cell_variance``,
        ``origins``, in the dtypes and shapes of the page (positions relative to
        ``meta["offset"]``).
    """
    text = Path(page).read_text(encoding="utf-8") if isinstance(page, Path) else page
    found = _DATA.search(text)
    if found is None:
        raise InputError("not a gpmap3d viewer page: no gpmap-data element")
    meta = json.loads(found[1])
    arrays = {}
    for name, a in meta["arrays"].items():
        raw = base64.b64decode(a["b64"])
        dtype = np.dtype(a["dtype"]).newbyteorder("<")
        arrays[name] = np.frombuffer(raw, dtype).reshape(a["shape"])
    return meta, arrays
