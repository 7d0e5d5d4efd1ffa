"""The one progress helper of the commands: a tqdm status line, or timestamped lines."""

from __future__ import annotations

import time

from tqdm import tqdm

__all__ = ["Status"]


class Status:
    """Show a library's progress messages.

    Enabled, a one-line tqdm bar (on stderr) shows the elapsed time and the latest
    message; disabled (``--no-progress``), each message is printed on stdout as
    ``[  12.3 s] message``. Use as a context manager, or call :meth:`close`.

    Parameters
    ----------
    desc : str
        Name shown before the bar.
    enabled : bool
        Show the bar (else print timestamped lines).

    Examples
    --------
    >>> with Status("demo", enabled=False) as status:  # doctest: +ELLIPSIS
    ...     status("scan 1/6")
    [...s] scan 1/6
    """

    def __init__(self, desc: str, *, enabled: bool = True) -> None:
        self._t0 = time.perf_counter()
        self._bar = tqdm(desc=desc, bar_format="{desc}: {elapsed} {postfix}") if enabled else None

    def __call__(self, msg: str) -> None:
        """A passing message: the bar's status, or a timestamped line."""
        if self._bar is not None:
            self._bar.set_postfix_str(msg)
        else:
            print(f"[{time.perf_counter() - self._t0:6.1f} s] {msg}", flush=True)

    def note(self, msg: str) -> None:
        """A message to keep: printed on stdout as it is, above the bar."""
        if self._bar is not None:
            self._bar.write(msg)
        else:
            print(msg, flush=True)

    def close(self) -> None:
        """Remove the bar (idempotent)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> Status:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
