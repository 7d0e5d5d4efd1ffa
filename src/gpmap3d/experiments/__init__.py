"""Reproducible experiments: one function each, called by the CLI and the benchmarks."""

from .bunny import PAPER, BunnyConfig, run_bunny

__all__ = ["PAPER", "BunnyConfig", "run_bunny"]
