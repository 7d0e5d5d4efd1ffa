"""Validation of user input, done before any heavy work.

Each check names the argument, what was expected and what was given, and, for
non-finite values, the first offending index.
"""

from __future__ import annotations

import math
import os
import stat
from numbers import Real
from pathlib import Path
from typing import Any

import numpy as np

from .exceptions import InputError

__all__ = [
    "MAX_COORDINATE",
    "MAX_RELATIVE",
    "as_origins",
    "as_points",
    "check_bounded",
    "check_choice",
    "check_device",
    "check_executor",
    "check_finite",
    "check_int",
    "check_output_dir",
    "check_output_file",
    "check_positive",
]

#: Largest coordinate (metres, any axis) of a sensor origin. Beyond it a position is a
#: mistake (1e12 m is seven times the Sun's distance); far beyond it (~1e154 m) squared
#: distances overflow and every ray direction becomes 0.
MAX_COORDINATE = 1e12
#: Largest query coordinate relative to a fitted object (GPIS: in object radii from its
#: centre). Beyond it, squared distances overflow in float32 (~1e19) and then float64.
MAX_RELATIVE = 1e15


def _as_real_array(value: Any, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value)
    except Exception as exc:  # ragged lists and the like
        raise InputError(f"`{name}` cannot be converted to an array: {exc}") from None
    if arr.dtype == object or arr.dtype.kind not in "iuf":
        raise InputError(f"`{name}` must hold real numbers (float or int), got dtype {arr.dtype}")
    return arr


def _check_finite(arr: np.ndarray, name: str) -> None:
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = np.argwhere(bad)[0]
        row = int(idx[0])
        kind = "NaN" if np.isnan(arr[tuple(idx)]) else "infinite"
        raise InputError(f"`{name}` has a {kind} value at row {row}: {arr[row].tolist()}")


def as_points(value: Any, name: str = "points", *, allow_empty: bool = False) -> np.ndarray:
    """Return ``value`` as a finite float64 array of shape (N, 3).

    Parameters
    ----------
    value : array_like, (N, 3)
        Coordinates in metres.
    name : str
        Argument name used in error messages.
    allow_empty : bool
        Accept N = 0.

    Returns
    -------
    (N, 3) float64 ndarray

    Raises
    ------
    InputError
        Wrong dtype, wrong shape, empty (unless allowed), NaN or infinite values.
    """
    arr = _as_real_array(value, name)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"`{name}` must have shape (N, 3), got shape {arr.shape}")
    if arr.shape[0] == 0 and not allow_empty:
        raise InputError(f"`{name}` is empty: a scan needs at least one hit point")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    _check_finite(arr, name)
    return arr


def as_origins(value: Any, n: int, name: str = "origin") -> np.ndarray:
    """Return sensor origins broadcast to shape (n, 3).

    Parameters
    ----------
    value : array_like, (3,) or (n, 3)
        One origin for the scan or one per point, in metres.
    n : int
        Number of points.

    Returns
    -------
    (n, 3) float64 ndarray
    """
    arr = _as_real_array(value, name)
    if arr.shape == (3,):
        arr = np.broadcast_to(arr.astype(np.float64), (n, 3))
    elif arr.shape != (n, 3):
        raise InputError(
            f"`{name}` must have shape (3,) or ({n}, 3) to match the points, got shape {arr.shape}"
        )
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    _check_finite(arr, name)
    return check_bounded(arr, name, MAX_COORDINATE, "m")


def check_bounded(arr: np.ndarray, name: str, limit: float, unit: str = "") -> np.ndarray:
    """Return ``arr (N, 3)`` after checking every coordinate lies within ``±limit``.

    Raises
    ------
    InputError
        Naming the first row outside, and the limit.
    """
    bad = np.abs(arr) > limit
    if bad.any():
        row = int(np.flatnonzero(bad.any(axis=1))[0])
        raise InputError(
            f"`{name}` row {row} {arr[row].tolist()} lies beyond ±{limit:g} {unit}".rstrip()
            + f" on an axis ({int(bad.any(axis=1).sum())} such rows)"
        )
    return arr


def check_finite(value: Any, name: str) -> float:
    """Return ``value`` as a float after checking it is a finite real number (any sign).

    A Python or NumPy real, or a 0-d array or tensor of one; strings, None and bools are
    refused (``float("0.1")`` would parse a string).
    """
    ok = not isinstance(value, bool | np.bool_) and (
        isinstance(value, Real | np.floating | np.integer)
        or (getattr(value, "ndim", None) == 0 and np.asarray(value).dtype.kind in "iuf")
    )
    if not ok:
        raise InputError(f"`{name}` must be a real number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"`{name}` must be a finite number, got {value!r}")
    return v


def check_positive(value: Any, name: str, *, allow_zero: bool = False) -> float:
    """Return ``value`` as a float after checking it is a finite positive real number."""
    if isinstance(value, bool) or not isinstance(value, Real | np.floating | np.integer):
        raise InputError(f"`{name}` must be a real number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        need = "non-negative" if allow_zero else "positive"
        raise InputError(f"`{name}` must be a finite {need} number, got {value!r}")
    return v


def check_fraction(value: Any, name: str) -> float:
    """Return ``value`` as a float after checking it is a real number in [0, 1)."""
    v = check_finite(value, name)
    if not 0.0 <= v < 1.0:
        raise InputError(f"`{name}` must lie in [0, 1), got {value!r}")
    return v


def check_int(value: Any, name: str, *, minimum: int = 1) -> int:
    """Return ``value`` as an int after checking it is an integer >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise InputError(f"`{name}` must be an integer, got {value!r}")
    if value < minimum:
        raise InputError(f"`{name}` must be at least {minimum}, got {value!r}")
    return int(value)


def check_choice(value: Any, name: str, choices: tuple[str, ...]) -> str:
    """Return ``value`` after checking it is one of ``choices``."""
    if value not in choices:
        raise InputError(f"`{name}` must be one of {list(choices)}, got {value!r}")
    return str(value)


def check_variance_threshold(value: Any, auto: float) -> float | None:
    """A mesh's ``variance_threshold``: "auto" gives ``auto`` (the estimator's surface
    variance), None stays None (keep every cell), anything else must be a positive number."""
    if isinstance(value, str):
        check_choice(value, "variance_threshold", ("auto",))
        return auto
    return None if value is None else check_positive(value, "variance_threshold")


def check_device(device: Any):
    """Return ``device`` as a ``torch.device`` after checking gpmap3d can run there.

    ``"cpu"``, or ``"cuda"`` / ``"cuda:N"`` (or an int N) when torch sees that CUDA device;
    anything else (``"mps"``, ``"meta"``, a typo) is refused here rather than failing
    inside the first computation.

    Raises
    ------
    InputError
        Naming the device and what is supported.
    """
    import torch

    if isinstance(device, bool) or not isinstance(device, str | int | torch.device):
        raise InputError(f"`device` must be a string such as 'cpu' or 'cuda', got {device!r}")
    if isinstance(device, int):  # torch's shorthand for cuda:N
        device = f"cuda:{device}"
    try:
        dev = device if isinstance(device, torch.device) else torch.device(device)
    except (RuntimeError, TypeError, ValueError) as exc:
        raise InputError(f"invalid `device` {device!r}: {exc}") from None
    if dev.type == "cpu":
        return dev
    if dev.type != "cuda":
        raise InputError(
            f"`device` {device!r} is not supported: gpmap3d runs on 'cpu' or 'cuda[:N]'"
        )
    if not torch.cuda.is_available():
        raise InputError("`device` is 'cuda' but torch reports no CUDA device")
    n = torch.cuda.device_count()
    if dev.index is not None and dev.index >= n:
        raise InputError(f"`device` {device!r}: torch sees {n} CUDA device(s), 0 to {n - 1}")
    return dev


def check_executor(executor: Any) -> Any:
    """Return ``executor`` after checking it is None, an address or a Dask client.

    An address (str) is connected by :func:`gpmap3d.distributed.connect`; any other
    object must be a ``dask.distributed.Client`` (a ``concurrent.futures`` executor has
    ``submit`` but not the cluster methods the map uses).

    Raises
    ------
    InputError
        For anything else.
    """
    if executor is None or isinstance(executor, str):
        return executor
    try:
        from distributed import Client
    except ImportError:
        Client = None  # without Dask no object can be a client
    if Client is None or not isinstance(executor, Client):
        raise InputError(
            "`executor` must be a dask.distributed.Client or a scheduler address such as "
            f"'tcp://host:8786', not {executor!r}"
        )
    return executor


def _exists(path: Path) -> bool:
    try:
        return path.exists() or path.is_symlink()
    except OSError:  # e.g. a parent that cannot be searched
        return True


def check_output_dir(path: Any, name: str = "`out`") -> Path:
    """Return ``path`` after checking it can be (or already is) a directory to write in.

    It must not be an existing non-directory, no file may lie on its way (``a/file/out``)
    and its nearest existing ancestor must be a writable directory. Nothing is created.

    Raises
    ------
    InputError
        Naming ``name`` (e.g. ``"--out"``), the path and the problem.
    """
    p = Path(path)
    if _exists(p) and not p.is_dir():
        raise InputError(f"{name} {p} exists and is not a directory")
    anc = p
    while not _exists(anc):
        anc = anc.parent
    if not anc.is_dir():
        raise InputError(f"{name} {p} lies under {anc}, which is not a directory")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise InputError(f"{name} {p}: directory {anc} is not writable")
    return p


def check_output_file(path: Any, name: str | None = None) -> Path:
    """Return the file a write to ``path`` replaces, after checking it may be replaced.

    A symbolic link is followed to its target (the file written). The target must be
    absent or a regular file that is writable (not read-only), and its directory must
    exist and be writable.

    Raises
    ------
    InputError
        A directory, device node, FIFO or socket; a read-only file; a missing or
        read-only directory. The message names ``name`` (default: "cannot write") and
        ``path``.
    """
    p = Path(path)
    lead = f"{name} {p}" if name else f"cannot write {p}"
    target = Path(os.path.realpath(p)) if p.is_symlink() else p
    parent = target.parent if str(target.parent) else Path(".")
    try:
        st = os.stat(target)
    except FileNotFoundError:
        st = None
    except OSError as exc:  # ENOTDIR: a file on the way; ELOOP: a link cycle
        raise InputError(f"{lead}: {exc.strerror}") from None
    if st is not None:
        if stat.S_ISDIR(st.st_mode):
            raise InputError(f"{lead}: it is a directory")
        if not stat.S_ISREG(st.st_mode):
            raise InputError(f"{lead}: it is not a regular file (a device, FIFO or socket)")
        if not st.st_mode & 0o222 or not os.access(target, os.W_OK):
            raise InputError(f"{lead}: the file is read-only")
    if not parent.is_dir():
        raise InputError(f"{lead}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{lead}: directory {parent} is not writable")
    return target
