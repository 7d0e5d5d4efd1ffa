"""Drive headless Chromium through the DevTools protocol, to check and photograph pages.

No dependency beyond the browser: Chromium's ``--remote-debugging-pipe`` speaks the
protocol as NUL-separated JSON messages on file descriptors 3 (commands in) and 4
(replies and events out). :class:`Browser` opens a page, collects its console
messages and uncaught exceptions, evaluates script in it and takes screenshots;
:func:`capture` does the usual sequence for a viewer page.

The browser is found by :func:`find_chromium`: ``$GPMAP3D_CHROMIUM``, else
``chromium``, ``chromium-browser``, ``google-chrome`` on the ``PATH`` (Debian:
``apt-get install chromium``). It renders WebGL in software (SwiftShader), so no GPU
or display is needed.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import select
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

from ..exceptions import GPMapError, MissingDependencyError

__all__ = ["CHROMIUM_FLAGS", "Browser", "BrowserError", "PageCapture", "capture", "find_chromium"]

#: Flags of the headless browser: software WebGL, no sandbox (containers), nothing
#: fetched from the network, a throw-away profile (``--user-data-dir`` is added).
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--use-gl=angle",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-gpu-sandbox",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-extensions",
    "--no-first-run",
    "--no-default-browser-check",
    "--hide-scrollbars",
    "--mute-audio",
)

_CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


class BrowserError(GPMapError, RuntimeError):
    """The browser failed, timed out or answered a command with an error."""


class PageCapture(NamedTuple):
    """What :func:`capture` saw.

    Attributes
    ----------
    screenshots : list of bytes
        PNG images: the page as loaded, then one after each slider position.
    errors : list of str
        Console errors and uncaught exceptions, in order.
    messages : list of str
        Every console and log message, ``"level: text"``.
    drawn : list of dict
        ``gpmapViewer.drawn()`` with each screenshot: faces and cells drawn, totals.
    thresholds : list of float or None
        The variance threshold (m²) of each screenshot; None for no threshold.
    """

    screenshots: list
    errors: list
    messages: list
    drawn: list
    thresholds: list


def find_chromium(executable: str | os.PathLike | None = None) -> str | None:
    """The Chromium executable: ``executable`` if given (None if it is not one), else
    ``$GPMAP3D_CHROMIUM``, else the first of chromium, chromium-browser, google-chrome
    on the ``PATH``; None if there is none."""
    if executable is not None:
        return shutil.which(str(executable))
    for name in (os.environ.get("GPMAP3D_CHROMIUM"), *_CANDIDATES):
        if name and (found := shutil.which(name)):
            return found
    return None


def _describe(obj: dict) -> str:
    """A console argument (a CDP RemoteObject) as text."""
    if "value" in obj:
        return str(obj["value"])
    return str(obj.get("description") or obj.get("unserializableValue") or obj.get("type"))


class Browser:
    """A headless Chromium with one page, driven over ``--remote-debugging-pipe``.

    Parameters
    ----------
    executable : path, optional
        The browser (default :func:`find_chromium`).
    width, height : int
        Viewport, CSS pixels (device scale 1).
    timeout : float
        Seconds to wait for any one reply or page event.

    Raises
    ------
    MissingDependencyError
        No Chromium found.
    """

    def __init__(self, executable=None, *, width: int = 1280, height: int = 800, timeout=60.0):
        exe = find_chromium(executable)
        if exe is None:
            raise MissingDependencyError(
                "no Chromium found: install it (Debian: apt-get install chromium) or set "
                "GPMAP3D_CHROMIUM to its path"
            )
        self.timeout = float(timeout)
        self.errors: list[str] = []
        self.messages: list[str] = []
        self._id = 0
        self._buffer = b""
        self._events: list[dict] = []
        self._profile = tempfile.TemporaryDirectory(prefix="gpmap3d-chromium-")
        self._log = open(Path(self._profile.name) / "chromium.log", "wb")
        to_child, self._send_fd = os.pipe()
        self._recv_fd, from_child = os.pipe()

        def wire():  # in the child: the protocol's descriptors 3 and 4
            a = fcntl.fcntl(to_child, fcntl.F_DUPFD, 10)
            b = fcntl.fcntl(from_child, fcntl.F_DUPFD, 10)
            os.dup2(a, 3)
            os.dup2(b, 4)

        args = [
            exe,
            *CHROMIUM_FLAGS,
            f"--user-data-dir={self._profile.name}",
            f"--window-size={int(width)},{int(height)}",
            "--remote-debugging-pipe",
            "about:blank",
        ]
        self._proc = subprocess.Popen(
            args,
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=self._log,
            preexec_fn=wire,
            close_fds=False,
        )
        os.close(to_child)
        os.close(from_child)
        try:
            target = self._call("Target.createTarget", url="about:blank")["targetId"]
            self._session = self._call("Target.attachToTarget", targetId=target, flatten=True)[
                "sessionId"
            ]
            for domain in ("Page", "Runtime", "Log"):
                self.call(f"{domain}.enable")
            self.call(
                "Emulation.setDeviceMetricsOverride",
                width=int(width),
                height=int(height),
                deviceScaleFactor=1,
                mobile=False,
            )
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ protocol
    def _read_message(self, deadline: float) -> dict:
        while b"\0" not in self._buffer:
            left = deadline - time.monotonic()
            if left <= 0:
                raise BrowserError(f"Chromium did not answer within {self.timeout:g} s")
            ready, _, _ = select.select([self._recv_fd], [], [], left)
            if ready:
                chunk = os.read(self._recv_fd, 1 << 20)
                if not chunk:
                    raise BrowserError(f"Chromium exited (log: {self.log_tail()})")
                self._buffer += chunk
        message, self._buffer = self._buffer.split(b"\0", 1)
        return json.loads(message)

    def _record(self, event: dict) -> None:
        """Keep the console output and exceptions of the page's events."""
        method, p = event.get("method"), event.get("params", {})
        if method == "Runtime.consoleAPICalled":
            text = " ".join(_describe(a) for a in p.get("args", []))
            self.messages.append(f"{p.get('type')}: {text}")
            if p.get("type") in ("error", "assert"):
                self.errors.append(f"console.{p['type']}: {text}")
        elif method == "Runtime.exceptionThrown":
            d = p.get("exceptionDetails", {})
            text = (d.get("exception") or {}).get("description") or d.get("text", "")
            self.messages.append(f"exception: {text}")
            self.errors.append(f"uncaught exception: {text}")
        elif method == "Log.entryAdded":
            e = p.get("entry", {})
            self.messages.append(f"{e.get('level')}: {e.get('text')} ({e.get('url', '')})")
            if e.get("level") == "error":
                self.errors.append(f"log error: {e.get('text')} ({e.get('url', '')})")
        self._events.append(event)

    def _call(self, method: str, session: str | None = None, **params) -> dict:
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params}
        if session:
            msg["sessionId"] = session
        os.write(self._send_fd, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + self.timeout
        while True:
            reply = self._read_message(deadline)
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise BrowserError(f"{method}: {reply['error'].get('message')}")
                return reply.get("result", {})
            if "method" in reply:
                self._record(reply)

    def call(self, method: str, **params) -> dict:
        """Send one DevTools command to the page; return its result."""
        return self._call(method, self._session, **params)

    def wait_event(self, method: str) -> dict:
        """Wait for (and consume) the next event ``method`` of the page."""
        deadline = time.monotonic() + self.timeout
        while True:
            for i, e in enumerate(self._events):
                if e.get("method") == method:
                    return self._events.pop(i)
            self._record(self._read_message(deadline))

    # ------------------------------------------------------------------ page
    def open(self, url: str) -> None:
        """Navigate to ``url`` and wait for its load event."""
        self._events.clear()
        reply = self.call("Page.navigate", url=url)
        if reply.get("errorText"):
            raise BrowserError(f"cannot open {url}: {reply['errorText']}")
        self.wait_event("Page.loadEventFired")

    def evaluate(self, expression: str, *, await_promise: bool = False):
        """The value of a script expression in the page (a promise awaited if asked)."""
        r = self.call(
            "Runtime.evaluate",
            expression=expression,
            returnByValue=True,
            awaitPromise=await_promise,
        )
        if "exceptionDetails" in r:
            d = r["exceptionDetails"]
            raise BrowserError(
                f"{expression!r} raised {(d.get('exception') or {}).get('description', d)}"
            )
        result = r.get("result", {})
        if "unserializableValue" in result:  # Infinity, NaN, -0
            return float(result["unserializableValue"])
        return result.get("value")

    def wait_for(self, expression: str) -> None:
        """Poll until ``expression`` is true in the page (or an error is logged)."""
        deadline = time.monotonic() + self.timeout
        while not self.evaluate(f"Boolean({expression})"):
            if self.errors:
                raise BrowserError(f"page error while waiting for {expression}: {self.errors}")
            if time.monotonic() > deadline:
                raise BrowserError(f"{expression} not true after {self.timeout:g} s")
            time.sleep(0.05)

    def screenshot(self) -> bytes:
        """The viewport as a PNG image."""
        import base64

        return base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])

    def log_tail(self, n: int = 2000) -> str:
        """The end of the browser's own log (stderr)."""
        with contextlib.suppress(OSError):
            self._log.flush()
            return (
                (Path(self._profile.name) / "chromium.log")
                .read_bytes()[-n:]
                .decode(errors="replace")
            )
        return ""

    def close(self) -> None:
        """Close the browser and remove its profile."""
        if self._proc.poll() is None:
            with contextlib.suppress(Exception):
                self._call("Browser.close")
            try:
                self._proc.wait(10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(10)
        for fd in (self._send_fd, self._recv_fd):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._send_fd = self._recv_fd = -1
        self._log.close()
        self._profile.cleanup()

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def capture(
    page: str | os.PathLike,
    *,
    sliders=(),
    width: int = 1280,
    height: int = 800,
    executable=None,
    timeout: float = 60.0,
) -> PageCapture:
    """Open a viewer page from disk and photograph it, then at each slider position.

    Parameters
    ----------
    page : path-like
        The HTML file (opened as ``file://``).
    sliders : sequence of int
        Positions (0-1000) of the variance slider to set in turn, as a user would (an
        ``input`` event), each followed by a screenshot.
    width, height : int
        Viewport, pixels.
    executable : path, optional
        The browser (default :func:`find_chromium`).
    timeout : float
        Seconds for the page to load and draw, and for each step.

    Returns
    -------
    PageCapture
    """
    url = Path(page).resolve().as_uri()
    shots, drawn, thresholds = [], [], []
    with Browser(executable, width=width, height=height, timeout=timeout) as b:
        b.open(url)
        b.wait_for("window.gpmapViewer && window.gpmapViewer.ready")

        def shoot():
            b.evaluate("window.gpmapViewer.frame()", await_promise=True)
            shots.append(b.screenshot())
            drawn.append(b.evaluate("window.gpmapViewer.drawn()"))
            t = b.evaluate("window.gpmapViewer.threshold()")
            thresholds.append(None if t == float("inf") else t)

        shoot()
        for s in sliders:
            b.evaluate(
                "(() => { const s = document.getElementById('threshold');"
                f" s.value = {int(s)}; s.dispatchEvent(new Event('input')); }})()"
            )
            shoot()
        return PageCapture(shots, list(b.errors), list(b.messages), drawn, thresholds)
