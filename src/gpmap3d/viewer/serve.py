"""Serve one viewer page on localhost (``gpmap3d view --serve``).

The page needs no server (it opens from disk); serving it helps where a browser
runs elsewhere than the files, e.g. through an SSH tunnel. Only that one file is
served, at ``/`` and ``/NAME``; anything else is a 404.
"""

from __future__ import annotations

import http.server
import threading
from pathlib import Path

from ..exceptions import InputError

__all__ = ["PageServer"]


class _Handler(http.server.BaseHTTPRequestHandler):
    page: Path  # set on the subclass made for each server

    def do_GET(self) -> None:
        path = self.path.split("?", 1)[0]
        if path not in ("/", "/" + self.page.name):
            self.send_error(404, "only the viewer page is served here")
            return
        body = self.page.read_bytes()
        self.send_response(200)
        self.send_header("Content-Type", "text/html; charset=utf-8")
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, format, *args) -> None:
        pass  # quiet: the command prints the address once


class PageServer:
    """An HTTP server of one file on ``host:port``.

    Parameters
    ----------
    page : path-like
        The HTML file (read at each request, so a rewritten page is served new).
    port : int
        TCP port; 0 (default) picks a free one.
    host : str
        Interface, default ``127.0.0.1`` (this machine only).

    Raises
    ------
    InputError
        The page does not exist, the port is out of range or already in use.
    """

    def __init__(self, page, *, port: int = 0, host: str = "127.0.0.1") -> None:
        page = Path(page).resolve()
        if not page.is_file():
            raise InputError(f"{page}: no such page to serve")
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise InputError(f"`port` must be an integer in [0, 65535], got {port!r}")
        handler = type("PageHandler", (_Handler,), {"page": page})
        try:
            self._server = http.server.ThreadingHTTPServer((host, port), handler)
        except OSError as exc:
            raise InputError(f"cannot serve on {host}:{port}: {exc.strerror or exc}") from None
        self.page = page
        self.host = host
        self.port = self._server.server_address[1]
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        """The page's address, ``http://HOST:PORT/NAME``."""
        return f"http://{self.host}:{self.port}/{self.page.name}"

    def serve_forever(self) -> None:
        """Serve until :meth:`shutdown` (from another thread) or an interrupt."""
        self._server.serve_forever(poll_interval=0.1)

    def start(self) -> PageServer:
        """Serve from a background thread; returns ``self``."""
        self._thread = threading.Thread(target=self.serve_forever, daemon=True)
        self._thread.start()
        return self

    def shutdown(self) -> None:
        """Stop serving and release the port."""
        if self._thread is not None:
            self._server.shutdown()
            self._thread.join()
            self._thread = None
        self._server.server_close()

    def __enter__(self) -> PageServer:
        return self

    def __exit__(self, *exc) -> None:
        self.shutdown()
