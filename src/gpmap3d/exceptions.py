"""Exceptions and warnings raised by gpmap3d.

Every error caused by the caller's input derives from :class:`InputError`, itself a
:class:`ValueError`, so ``except ValueError`` catches all of them.
"""

from __future__ import annotations

__all__ = [
    "ConvergenceWarning",
    "FileFormatError",
    "GPMapError",
    "InputError",
    "MissingDependencyError",
    "NotFittedError",
    "NumericalError",
]


class GPMapError(Exception):
    """Base class of all gpmap3d errors."""


class InputError(GPMapError, ValueError):
    """An argument is invalid: wrong shape, dtype, value or a non-finite number."""


class FileFormatError(InputError):
    """A file cannot be read: missing, unreadable, malformed or of an unknown format.

    The message names the file and, where it applies, the line.
    """


class NumericalError(GPMapError, ArithmeticError):
    """A factorisation failed even after the largest jitter of the ladder."""


class NotFittedError(GPMapError, ValueError, AttributeError):
    """The estimator is used before it was fitted or before any data was added."""


class MissingDependencyError(GPMapError, ImportError):
    """An optional dependency is not installed; the message names the extra to install."""


class ConvergenceWarning(UserWarning):
    """An optimiser stopped before it converged."""
