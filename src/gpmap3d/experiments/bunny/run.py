"""The bunny pipeline: prepare the data, run the maps, write the results and the report."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path

from ..._machine import describe
from ...io.mapfile import map_params
from .config import PAPER, BunnyConfig
from .figures import figures
from .mapping import build_maps, heldout_plsc, insert_and_score, totals, train
from .markdown import report
from .prepare import prepare

__all__ = ["run_bunny"]


def run_bunny(cfg: BunnyConfig, progress: Callable[[str], None] | None = None) -> dict:
    """Run the experiment; write ``results.json``, ``report.md`` and the figures to ``cfg.out``.

    Parameters
    ----------
    cfg : BunnyConfig
    progress : callable, optional
        Called with a short message at the start of each stage.

    Returns
    -------
    dict
        The contents of ``results.json``: ``config``, ``machine``, ``paper``,
        ``hyperparameters``, ``training``, ``gp_map_settings`` (the constructor arguments
        of the headline map after the run), ``variance_threshold`` (the paper's, for the
        pictures and the extra mesh), ``band``, ``poisson`` (the peer's settings and
        time, or why it was skipped), ``per_scan`` (times and scores after each scan),
        ``final`` (the scores after the last scan), ``totals`` (times), ``seconds`` and,
        with pictures, ``figures``.
    """
    say = progress or (lambda msg: None)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()

    # 1. The scans, the reference mesh and the labelled band cells.
    say("loading scans and the reference mesh")
    data = prepare(cfg)

    # 2. Hyperparameters, then the scans into every map, scored after each one.
    hp, fit_info = train(cfg, data, say)
    gps, om = build_maps(cfg, hp)
    threshold = cfg.variance_ratio * hp["sigma_f"] ** 2
    run = insert_and_score(cfg, data, gps, om, threshold, say)

    # 3. The results, the figures and the report.
    final = run.per_scan[-1]
    results = {
        "config": dataclasses.asdict(cfg),
        "machine": describe(),
        "paper": PAPER,
        "hyperparameters": hp,
        "training": fit_info,
        "gp_map_settings": map_params(gps["gp_cell"]),
        "variance_threshold": threshold,
        "band": {
            "cells": len(data.band.xyz),
            "occupied": int(data.band.occupied.sum()),
            "band_m": cfg.band,
        },
        "per_scan": run.per_scan,
        "poisson": run.poisson,
        "final": {
            "occupancy": final["occupancy"],
            "surface": final["surface"],
            "uncertainty": final["uncertainty"],
            "occupancy_gp_cell_heldout_plsc": heldout_plsc(gps["gp_cell"], data.band, cfg.seed),
        },
        "totals": totals(run.per_scan, gps),
        "seconds": time.perf_counter() - t_all,
    }
    if cfg.pictures:
        say("figures")
        results["figures"] = figures(out, data, run, threshold)
    report(results).write(out, results)
    return results
