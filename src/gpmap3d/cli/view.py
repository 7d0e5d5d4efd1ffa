"""``gpmap3d view``: a saved map as one offline HTML viewer page (:mod:`gpmap3d.viewer`);
``--serve`` also serves it on localhost and opens a browser."""

from __future__ import annotations

import argparse
import webbrowser
from pathlib import Path

from .._validation import check_output_file
from ..exceptions import FileFormatError
from ..gpmap import GPMap
from ..viewer import DEFAULT_MAX_POINTS, DEFAULT_MAX_TRIANGLES, write_html
from ..viewer.serve import PageServer
from .options import natural, positive_int

EXAMPLES = """examples:
  gpmap3d view demo_out/map.gpmap                  # writes demo_out/map.html
  gpmap3d view map.gpmap --out /tmp/map.html --max-triangles 500000
  gpmap3d view map.gpmap --serve --port 8000       # http://127.0.0.1:8000/map.html
  gpmap3d view demo_out/map.html --serve --no-browser   # serve an existing page
"""


def add_parser(sub) -> None:
    p = sub.add_parser(
        "view",
        help="write a map's offline HTML viewer (mesh, cells, variance); --serve to open it",
        description="Write one self-contained HTML file (three.js inlined, no network) "
        "showing a saved map: the mesh coloured by variance, the occupied cells with a "
        "variance slider, the scan origins and the map's parameters.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("map", help="a .gpmap file (or a viewer .html page, to serve it)")
    p.add_argument("--out", help="the page, .html (default: the map's name with .html)")
    p.add_argument(
        "--max-triangles",
        type=positive_int,
        default=DEFAULT_MAX_TRIANGLES,
        help="mesh budget; a larger mesh is decimated (default %(default)s)",
    )
    p.add_argument(
        "--max-points",
        type=natural,
        default=DEFAULT_MAX_POINTS,
        help="cells drawn at most; a random subset beyond (default %(default)s)",
    )
    p.add_argument("--title", help="page title (default: gpmap3d: NAME)")
    p.add_argument("--serve", action="store_true", help="serve the page on localhost")
    p.add_argument("--port", type=natural, default=0, help="port of --serve (default: a free one)")
    p.add_argument("--no-browser", action="store_true", help="with --serve, do not open a browser")


def _page(args: argparse.Namespace) -> Path:
    """The page to show: written from the map, or the given page itself."""
    src = Path(args.map)
    if not src.is_file():
        raise FileFormatError(f"{args.map}: no such map file")
    if src.suffix.lower() in (".html", ".htm"):
        return src
    out = Path(args.out) if args.out else src.with_suffix(".html")
    check_output_file(out, "--out")
    m = GPMap.load(src)
    page = write_html(
        m, out, max_triangles=args.max_triangles, max_points=args.max_points, title=args.title
    )
    print(f"wrote {page}")
    return page


def run(args: argparse.Namespace) -> int:
    page = _page(args)
    if not args.serve:
        return 0
    server = PageServer(page, port=args.port)
    print(f"serving {page} at {server.url} (Ctrl-C to stop)", flush=True)
    if not args.no_browser:
        webbrowser.open(server.url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        print("stopped")
    finally:
        server.shutdown()
    return 0
