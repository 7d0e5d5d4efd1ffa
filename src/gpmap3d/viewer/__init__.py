"""A web viewer of maps and implicit surfaces: one self-contained, offline HTML file.

:func:`write_html` (also ``GPMap.to_html`` and ``GPIS.to_html``, from
:class:`ViewerMixin`) writes the page; ``gpmap3d view MAP.gpmap`` writes or serves it;
:mod:`gpmap3d.viewer.browser` drives headless Chromium to check and photograph it
(``python -m gpmap3d.viewer.screenshot MAP_OR_HTML out.png``).
"""

from .decimate import Decimation, decimate_mesh, subsample
from .mixin import ViewerMixin
from .page import DEFAULT_MAX_POINTS, DEFAULT_MAX_TRIANGLES, read_page_data, write_html
from .scene import ViewerScene, scene_of

__all__ = [
    "DEFAULT_MAX_POINTS",
    "DEFAULT_MAX_TRIANGLES",
    "Decimation",
    "ViewerMixin",
    "ViewerScene",
    "decimate_mesh",
    "read_page_data",
    "scene_of",
    "subsample",
    "write_html",
]
