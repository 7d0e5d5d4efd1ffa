"""Validation of user input, done before any heavy work.

Each check names the argument, what was expected and what was given, and, for
non-finite values, the first offending index.
"""

from __future__ import annotations

import math
from numbers import Real
from typing import Any

import numpy as np

from .exceptions import InputError

__all__ = ["as_origins", "as_points", "check_choice", "check_int", "check_positive"]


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
    return arr


def check_positive(value: Any, name: str, *, allow_zero: bool = False) -> float:
    """Return ``value`` as a float after checking it is a finite positive real number."""
    if isinstance(value, bool) or not isinstance(value, Real | np.floating | np.integer):
        raise InputError(f"`{name}` must be a real number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        need = "non-negative" if allow_zero else "positive"
        raise InputError(f"`{name}` must be a finite {need} number, got {value!r}")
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
