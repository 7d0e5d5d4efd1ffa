"""The ``to_html`` method of :class:`~gpmap3d.GPMap` and :class:`~gpmap3d.gpis.GPIS`."""

from __future__ import annotations

from pathlib import Path

__all__ = ["ViewerMixin"]


class ViewerMixin:
    """Mixin giving a map or an implicit surface its web viewer (:func:`write_html`)."""

    def to_html(self, path, **options) -> Path:
        """Write a self-contained offline HTML viewer of this map or surface to ``path``.

        The mesh coloured by variance, the occupied cells with a variance slider, the
        scan origins and the parameters (:func:`gpmap3d.viewer.write_html`; ``options``:
        ``max_triangles``, ``max_points``, ``title``). Returns the path.
        """
        from .page import write_html

        return write_html(self, path, **options)
