"""Peers with the GPMap query interface, for comparisons in the same run."""

from .octomap import OctoMapBaseline

__all__ = ["OctoMapBaseline"]
