"""Photograph a viewer page in headless Chromium: the README picture and the test artefacts.

Usage::

    python -m gpmap3d.viewer.screenshot MAP_OR_HTML OUT.png [--size 1280x800] [--slider N]

``MAP_OR_HTML`` is a ``.gpmap`` file (its page is written to a temporary folder first)
or a viewer page. The browser tests call :func:`screenshot` too, so the picture in
the README comes from the path the tests check.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

from .._validation import check_output_file
from ..exceptions import FileFormatError, GPMapError, InputError
from ..io._atomic import atomic_write
from .browser import PageCapture, capture

__all__ = ["main", "screenshot"]


def screenshot(
    source,
    out,
    *,
    width: int = 1280,
    height: int = 800,
    slider: int | None = None,
    executable=None,
) -> PageCapture:
    """Open ``source`` in headless Chromium and write a PNG of it to ``out``.

    Parameters
    ----------
    source : path-like or GPMap or GPIS
        A viewer page (``.html``), a map file (``.gpmap``), or a map / fitted GPIS
        (its page is written to a temporary folder).
    out : path-like
        The PNG, written atomically.
    width, height : int
        Viewport, pixels.
    slider : int, optional
        Set the variance slider to this position (0-1000) first, as a user would.
    executable : path, optional
        The browser (default :func:`~gpmap3d.viewer.browser.find_chromium`).

    Returns
    -------
    PageCapture
        Everything seen: the screenshots (the last is the one written), console errors.

    Raises
    ------
    InputError
        ``out`` cannot be written, ``source`` is not a page or map.
    BrowserError
        The page logged an error or did not draw.
    """
    check_output_file(out)
    with tempfile.TemporaryDirectory(prefix="gpmap3d-view-") as tmp:
        page = _page_of(source, Path(tmp))
        cap = capture(
            page,
            sliders=() if slider is None else (slider,),
            width=width,
            height=height,
            executable=executable,
        )
    if cap.errors:
        from .browser import BrowserError

        raise BrowserError(f"the page logged errors: {cap.errors}")
    with atomic_write(out) as tmp_png:
        tmp_png.write_bytes(cap.screenshots[-1])
    return cap


def _page_of(source, folder: Path) -> Path:
    """The viewer page of ``source``: itself, or written into ``folder``."""
    from .page import write_html

    if isinstance(source, str | Path):
        path = Path(source)
        if not path.is_file():
            raise FileFormatError(f"{path}: no such file")
        if path.suffix.lower() in (".html", ".htm"):
            return path
        if path.suffix.lower() != ".gpmap":
            raise InputError(f"{path}: expected a viewer page (.html) or a map (.gpmap)")
        from ..gpmap import GPMap

        source = GPMap.load(path)
    return write_html(source, folder / "view.html")


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from None
    if not (16 <= w <= 8192 and 16 <= h <= 8192):
        raise argparse.ArgumentTypeError(f"size out of range: {text}")
    return w, h


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m gpmap3d.viewer.screenshot``; returns the exit status."""
    p = argparse.ArgumentParser(prog="python -m gpmap3d.viewer.screenshot", description=__doc__)
    p.add_argument("source", help="a .gpmap map or a viewer .html page")
    p.add_argument("out", help="the PNG to write")
    p.add_argument("--size", type=_size, default=(1280, 800), help="WxH (default 1280x800)")
    p.add_argument("--slider", type=int, help="variance slider position 0-1000")
    args = p.parse_args(argv)
    try:
        screenshot(
            args.source, args.out, width=args.size[0], height=args.size[1], slider=args.slider
        )
    except GPMapError as exc:
        print(f"gpmap3d.viewer.screenshot: error: {exc}", file=sys.stderr)  # noqa: T201
        return 2
    print(f"wrote {args.out}")  # noqa: T201
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
