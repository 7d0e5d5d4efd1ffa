"""Atomic file writes: a temporary file in the target's directory, renamed when complete.

The temporary file is named ``.NAME.gpmap3d-PID-XXXXXXXX.SUFFIX`` beside the target
``NAME``. A process killed while writing leaves one behind; the next write of the same
target removes those of processes that no longer run (on this machine).
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import tempfile
from collections.abc import Iterator
from pathlib import Path

from .._validation import check_output_file

__all__ = ["atomic_write", "temporary_pattern"]


def temporary_pattern(name: str) -> re.Pattern:
    """The names of :func:`atomic_write`'s temporary files for a target called ``name``;
    group 1 is the writer's process id."""
    return re.compile(rf"\.{re.escape(name)}\.gpmap3d-(\d+)-[a-z0-9_]+.*")


def _running(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # EPERM: it runs, as another user
        return True
    return True


def _remove_stale(parent: Path, name: str) -> None:
    """Remove the temporaries left for ``name`` by writers that no longer run."""
    pattern = temporary_pattern(name)
    with contextlib.suppress(OSError), os.scandir(parent) as entries:
        for e in entries:
            match = pattern.fullmatch(e.name)
            if match and e.is_file(follow_symlinks=False) and not _running(int(match[1])):
                with contextlib.suppress(OSError):
                    os.unlink(e.path)


def _fsync_directory(parent: Path) -> None:
    """Make a rename in ``parent`` durable (a no-op where directories cannot be opened)."""
    try:
        fd = os.open(parent, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:  # Windows, or a directory without read permission
        return
    try:
        os.fsync(fd)
    except OSError as exc:  # some file systems do not sync directories
        if exc.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF):
            raise
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, *, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path to write; on success it replaces ``path`` atomically.

    If the body raises, the temporary file is removed and ``path`` is untouched. On
    success the file and its directory are synced to disk, so the new content survives
    a power cut once the block exits. A symbolic link is written through: its target
    gets the new content and the link stays.

    Parameters
    ----------
    path : path-like
        The final file.
    suffix : str, optional
        Suffix of the temporary file (some writers choose the format by suffix);
        default the suffix of ``path``.

    Raises
    ------
    InputError
        Before anything is written: the directory does not exist or is not writable;
        ``path`` (or a link's target) is a directory, a device node, a FIFO, a socket
        or a read-only file (see :func:`gpmap3d._validation.check_output_file`).
    """
    path = Path(path)
    target = check_output_file(path)
    parent = target.parent if str(target.parent) else Path(".")
    _remove_stale(parent, target.name)
    fd, tmp = tempfile.mkstemp(
        prefix=f".{target.name}.gpmap3d-{os.getpid()}-",
        suffix=suffix if suffix is not None else target.suffix,
        dir=parent,
    )
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        with open(tmp_path, "rb+") as fh:
            os.fsync(fh.fileno())
        # mkstemp makes the file private (0600); give it the mode a plain open() would.
        if target.exists():
            mode = target.stat().st_mode & 0o777
        else:
            umask = os.umask(0)
            os.umask(umask)
            mode = 0o666 & ~umask
        os.chmod(tmp_path, mode)
        os.replace(tmp_path, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise
    _fsync_directory(parent)
