"""Timing of whole mapping runs, GP map against OctoMap, for the benchmarks and the CI guard.

Both maps get the same scans (points and sensor origins) in the same process; a run
is timed from the first insertion to a map ready to be queried (for block updates
this includes the deferred block posteriors, :meth:`GPMap.refresh`).
"""

from __future__ import annotations

import resource
import statistics
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from ..baselines import OctoMapBaseline
from ..gpmap import GPMap

__all__ = [
    "GUARD_CASE",
    "guard_check",
    "guard_measure",
    "interleaved",
    "map_kwargs",
    "median_ratio",
    "peak_rss_bytes",
    "time_gpmap",
    "time_octomap",
]

#: The reduced bunny case of the CI regression guard: two scans, 5% of the points, the
#: paper's cells and blocks and the hyperparameters trained on the full protocol. The GP
#: map runs on one thread, as OctoMap does: the ratio then compares code, not how many
#: cores a machine lends (on 2 cores the two-thread ratio was 1.1-1.6 here and 2.8 in
#: CI, which lent the map about one core; the one-thread ratio is 2.3-2.6 here).
GUARD_CASE = {
    "scans": ("bun000", "bun090"),
    "frac": 0.05,
    "seed": 0,
    "resolution": 0.002,
    "block_size": 0.02,
    "max_points_per_gp": 100,
    "hyperparameters": {"sigma_f": 0.011, "ell_m": 0.0379, "ell_s": 0.0893, "noise_std": 9.68e-5},
    "threads": 1,
}


def peak_rss_bytes() -> int:
    """Peak resident memory of this process so far, bytes.

    Linux's ``VmHWM`` (high-water mark of this address space), not ``ru_maxrss``, which
    a process started by fork + exec inherits from its parent.
    """
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def time_octomap(scans: Sequence, resolution: float) -> dict:
    """Insert ``scans`` (objects with ``points`` and ``origins``) into a fresh OctoMap.

    Returns ``{"seconds": total insert time, "per_scan": [...]}``.
    """
    om = OctoMapBaseline(resolution)
    per = [om.update(s.points, s.origins) for s in scans]
    return {"seconds": float(sum(per)), "per_scan": per}


def map_kwargs(case: Mapping, hyperparameters: Mapping | None = None) -> dict:
    """The :class:`~gpmap3d.GPMap` arguments of a protocol dict (resolution, block size,
    chunk cap, seed) with its ``hyperparameters``, or the ones given."""
    return dict(
        resolution=case["resolution"],
        block_size=case["block_size"],
        hyperparameters=case["hyperparameters"] if hyperparameters is None else hyperparameters,
        max_points_per_gp=case["max_points_per_gp"],
        seed=case["seed"],
    )


def time_gpmap(scans: Sequence, **gpmap_kwargs) -> dict:
    """Map ``scans`` with a fresh :class:`GPMap` and time it.

    Returns
    -------
    dict
        ``seconds`` (total, posterior included), ``predict_seconds``, ``update_seconds``,
        ``posterior_seconds``, ``per_scan``, ``n_blocks``, ``n_cells``, ``nbytes`` (map
        state) and ``map`` (the GPMap itself, for queries).
    """
    m = GPMap(**gpmap_kwargs)
    stats = [m.update(s.points, s.origins).last_update_ for s in scans]
    post = m.refresh()
    per = [s.seconds for s in stats]
    return {
        "seconds": float(sum(per) + post),
        "predict_seconds": float(sum(s.predict_seconds for s in stats)),
        "update_seconds": float(sum(s.update_seconds for s in stats)),
        "posterior_seconds": float(post),
        "per_scan": per,
        "n_blocks": m.n_blocks,
        "n_cells": m.n_cells,
        "nbytes": m.nbytes,
        "map": m,
    }


def interleaved(
    runs: dict[str, Callable[[], float]],
    repeats: int,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Call each timing function ``repeats`` times, interleaved (a, b, a, b, ...).

    Interleaving spreads the noise of a shared machine over all contenders.

    Returns
    -------
    dict
        Per name: ``{"runs": [...], "median": ...}``.
    """
    out: dict[str, list[float]] = {k: [] for k in runs}
    for r in range(repeats):
        for name, fn in runs.items():
            if progress:
                progress(f"{name}, run {r + 1}/{repeats}")
            out[name].append(float(fn()))
    return {k: {"runs": v, "median": statistics.median(v)} for k, v in out.items()}


def median_ratio(a: Sequence[float], b: Sequence[float]) -> float:
    """Median of the per-run ratios ``a[i] / b[i]`` (runs measured side by side)."""
    return float(np.median(np.asarray(a, dtype=float) / np.asarray(b, dtype=float)))


def guard_measure(data: str, repeats: int = 3) -> dict:
    """Time the guard case: GP map (cell updates, ``GUARD_CASE["threads"]``) and OctoMap,
    interleaved.

    Returns the runs, the medians, ``ratio``, the median per-run GP/OctoMap ratio, and
    ``machine`` (:func:`gpmap3d._machine.describe`).
    """
    from .. import config
    from .._machine import describe
    from ..datasets.stanford import load_bunny

    c = GUARD_CASE
    scans = load_bunny(data, c["scans"], frac=c["frac"], seed=c["seed"])
    kw = map_kwargs(c)
    with config.override(threads=c["threads"]):
        time_gpmap(scans[:1], **kw)  # warm-up: first-call costs of torch and the loaders
        res = interleaved(
            {
                "octomap": lambda: time_octomap(scans, c["resolution"])["seconds"],
                "gp_cell": lambda: time_gpmap(scans, **kw)["seconds"],
            },
            repeats,
        )
    res["ratio"] = median_ratio(res["gp_cell"]["runs"], res["octomap"]["runs"])
    res["machine"] = describe()
    return res


def guard_check(measured_ratio: float, recorded_ratio: float, tolerance: float = 2.0) -> bool:
    """True when the ratio has not worsened by more than ``tolerance`` times the record."""
    return measured_ratio <= tolerance * recorded_ratio
