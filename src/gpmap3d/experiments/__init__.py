"""Reproducible experiments: one function each, called by the CLI and the benchmarks.

One module (or package) per experiment, e.g. ``bunny`` (Kim & Kim 2014 on the
Stanford Bunny), ``la3dm`` (the la3dm worlds), ``gpis_study`` and ``clustering``;
``timing`` times mapping runs for the benchmarks and the CI guard. Every experiment
writes its numbers to a JSON file and a Markdown report through the one helper
:mod:`.report`.
"""

from .bunny import PAPER, BunnyConfig, run_bunny

__all__ = ["PAPER", "BunnyConfig", "run_bunny"]
