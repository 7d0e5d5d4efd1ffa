"""Datasets: the built-in synthetic scene (and, later, loaders for real scans)."""

from . import synthetic

__all__ = ["synthetic"]
