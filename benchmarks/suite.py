"""The performance suite (issue 6): GP maps against OctoMap on the bunny, in one command.

Usage::

    .venv/bin/python benchmarks/suite.py --data ../shared/data/stanford_bunny --out bench_out \\
        [--repeats 3] [--no-block] [--no-scaling] [--no-load] [--load-runs 5]

Measures, on the paper's protocol (bun000/090/180/270, 10%, 2 mm cells, 2 cm blocks,
100-point chunks, the hyperparameters trained in issue 3):

1. OctoMap insertion and the GP map with cell updates, ``--repeats`` times, interleaved;
2. the GP map with block updates (once; posteriors included);
3. hyperparameter training (sum of block log marginal likelihoods, 256 blocks);
4. query and occupancy throughput on 2 million random points of the finished map;
5. memory: peak RSS of each configuration in a fresh process, and the map state's bytes
   per predicted cell;
6. scaling: time and peak memory against the number of hit points (10, 20, 40, 80%) and
   against the mapped volume (1, 2, 4, 8 bunnies side by side), with plots;
7. under load (issue 13, ``bench_load.py``): the cell map with the paper's
   hyperparameters ``--load-runs`` times alone, next to a multithreaded torch loop and
   next to a second gpmap3d map (median, max, the competitor's own slowdown), and with
   1 and 2 threads.

Every ratio is against OctoMap measured in the same process on the same scans. Writes
``results.json``, ``report.md``, ``scaling_points.png`` and ``scaling_volume.png``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from gpmap3d._machine import describe
from gpmap3d.experiments.bunny import PAPER
from gpmap3d.experiments.timing import (
    interleaved,
    median_ratio,
    peak_rss_bytes,
    time_gpmap,
    time_octomap,
)

HP = {"sigma_f": 0.011, "ell_m": 0.0379, "ell_s": 0.0893, "noise_std": 9.68e-5}
COMMON = dict(resolution=0.002, block_size=0.02, hyperparameters=HP, max_points_per_gp=100, seed=0)
PAPER_OCTOMAP = sum(PAPER["octomap_seconds"])
PAPER_INDEPENDENT = sum(PAPER["independent_predict_seconds"]) + sum(
    PAPER["independent_update_seconds"]
)
PAPER_DEPENDENT = sum(PAPER["dependent_predict_seconds"]) + sum(PAPER["dependent_update_seconds"])
MB = 1024.0**2


def _scans(data: str, frac: float, copies: int = 1):
    """The four paper scans; ``copies`` bunnies 0.5 m apart along x make a larger volume."""
    from gpmap3d.datasets.stanford import load_bunny
    from gpmap3d.scans import Scan

    scans = load_bunny(data, frac=frac, seed=0)
    if copies == 1:
        return scans
    out = []
    for s in scans:
        shift = [np.array([0.5 * k, 0.0, 0.0]) for k in range(copies)]
        out.append(
            Scan(
                np.concatenate([s.points + d for d in shift]),
                np.concatenate([s.origins + d for d in shift]),
            )
        )
    return out


def _child(job: dict) -> dict:
    """One configuration in a fresh process: times and the peak RSS it reached."""
    scans = _scans(job["data"], job["frac"], job.get("copies", 1))
    if job["what"] != "octomap":  # warm-up on a few points: first-call costs of torch
        from gpmap3d.scans import Scan

        time_gpmap([Scan(scans[0].points[:300], scans[0].origins[:300])], **COMMON)
    base = peak_rss_bytes()
    out = {"hits": int(sum(len(s.points) for s in scans))}
    if job["what"] == "octomap":
        out["seconds"] = time_octomap(scans, COMMON["resolution"])["seconds"]
    else:
        r = time_gpmap(scans, **COMMON, update=job["what"])
        out |= {k: v for k, v in r.items() if k != "map"}
    out["baseline_rss_mb"] = base / MB
    out["peak_rss_mb"] = peak_rss_bytes() / MB
    return out


def _in_fresh_process(job: dict) -> dict:
    with mp.get_context("spawn").Pool(1) as pool:
        return pool.apply(_child, (job,))


def _throughput(fn, xyz: np.ndarray, repeats: int = 3) -> float:
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(xyz)
        runs.append(len(xyz) / (time.perf_counter() - t0))
    return float(statistics.median(runs))


def _scaling_plot(path: Path, rows: list[dict], xkey: str, xlabel: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = np.array([r[xkey] for r in rows], dtype=float)
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for key, label in (("gp_seconds", "GP map, cell updates"), ("octomap_seconds", "OctoMap")):
        y = np.array([r[key] for r in rows])
        slope = float(np.dot(x, y) / np.dot(x, x))
        ax[0].plot(x, y, "o", label=label)
        ax[0].plot(x, slope * x, "--", color=ax[0].lines[-1].get_color(), lw=0.8)
    ax[0].set(xlabel=xlabel, ylabel="seconds, four scans", title="time (dashed: linear fit)")
    ax[0].legend()
    for key, label in (("gp_rss_mb", "GP map"), ("octomap_rss_mb", "OctoMap")):
        ax[1].plot(x, [r[key] for r in rows], "o-", label=label)
    ax[1].plot(x, [r["gp_state_mb"] for r in rows], "s:", label="GP map state (nbytes)")
    ax[1].set(xlabel=xlabel, ylabel="MB", title="memory: peak RSS above the baseline")
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _scaling(data: str, xs, key: str, say) -> list[dict]:
    rows = []
    for x in xs:
        job = {"data": data, "frac": 0.1, "copies": 1, key: x}
        say(f"scaling: {key} = {x}")
        gp = _in_fresh_process({**job, "what": "cell"})
        om = _in_fresh_process({**job, "what": "octomap"})
        rows.append(
            {
                key: x,
                "hits": gp["hits"],
                "blocks": gp["n_blocks"],
                "gp_seconds": gp["seconds"],
                "octomap_seconds": om["seconds"],
                "ratio": gp["seconds"] / om["seconds"],
                "gp_rss_mb": gp["peak_rss_mb"] - gp["baseline_rss_mb"],
                "octomap_rss_mb": om["peak_rss_mb"] - om["baseline_rss_mb"],
                "gp_state_mb": gp["nbytes"] / MB,
            }
        )
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/stanford_bunny")
    ap.add_argument("--out", default="bench_out")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-block", action="store_true")
    ap.add_argument("--no-scaling", action="store_true")
    ap.add_argument("--no-load", action="store_true", help="skip the under-load rows")
    ap.add_argument("--load-runs", type=int, default=5)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()

    def say(msg: str) -> None:
        print(f"[{time.perf_counter() - t_start:7.1f} s] {msg}", flush=True)

    from gpmap3d import GPMap

    scans = _scans(args.data, 0.1)
    res: dict = {"machine": describe(), "hyperparameters": HP, "repeats": args.repeats}
    time_gpmap(scans[:1], **COMMON)  # warm-up (first-call costs)

    # 1. Cell updates against OctoMap, interleaved.
    maps = {}

    def cell() -> float:
        r = time_gpmap(scans, **COMMON)
        maps["cell"] = r
        return r["seconds"]

    t = interleaved(
        {"octomap": lambda: time_octomap(scans, COMMON["resolution"])["seconds"], "gp_cell": cell},
        args.repeats,
        say,
    )
    t["ratio"] = median_ratio(t["gp_cell"]["runs"], t["octomap"]["runs"])
    res["bunny"] = t
    m_cell = maps["cell"]["map"]

    # 2. Block updates, once.
    if not args.no_block:
        say("block updates")
        om = time_octomap(scans, COMMON["resolution"])["seconds"]
        rb = time_gpmap(scans, **COMMON, update="block")
        res["bunny_block"] = {k: v for k, v in rb.items() if k != "map"} | {
            "octomap_seconds": om,
            "ratio": rb["seconds"] / om,
        }
        del rb

    # 3. Training.
    say("training")
    # From the paper's values, as `gpmap3d bunny` trains (COMMON holds the result).
    probe = GPMap(**{**COMMON, "hyperparameters": PAPER["hyperparameters"]})
    fit = probe.fit_hyperparameters([tuple(s) for s in scans], max_blocks=256).hyperparameter_fit_
    res["training"] = {
        "seconds": fit.seconds,
        "blocks": fit.n_blocks,
        "iterations": len(fit.history) - 1,
        "hyperparameters": fit.hyperparameters,
    }

    # 4. Queries.
    say("queries")
    keys = m_cell.block_keys
    lo, hi = keys.min(0) * COMMON["block_size"], (keys.max(0) + 1) * COMMON["block_size"]
    xyz = np.random.default_rng(0).uniform(lo, hi, (2_000_000, 3))
    res["queries"] = {
        "points": len(xyz),
        "query_per_s": _throughput(m_cell.query, xyz),
        "occupancy_per_s": _throughput(m_cell.occupancy, xyz),
    }

    # 5. Memory, each configuration in a fresh process.
    say("memory")
    mem = {}
    for what in ("octomap", "cell") + (() if args.no_block else ("block",)):
        r = _in_fresh_process({"data": args.data, "frac": 0.1, "what": what})
        mem[what] = {k: r[k] for k in ("peak_rss_mb", "baseline_rss_mb")}
        if what != "octomap":
            mem[what] |= {
                "state_mb": r["nbytes"] / MB,
                "cells": r["n_cells"],
                "bytes_per_cell": r["nbytes"] / r["n_cells"],
            }
    res["memory"] = mem

    # 6. Scaling.
    if not args.no_scaling:
        res["scaling_points"] = _scaling(args.data, (0.1, 0.2, 0.4, 0.8), "frac", say)
        res["scaling_volume"] = _scaling(args.data, (1, 2, 4, 8), "copies", say)
        _scaling_plot(out / "scaling_points.png", res["scaling_points"], "hits", "hit points")
        _scaling_plot(
            out / "scaling_volume.png", res["scaling_volume"], "copies", "bunnies (mapped volume)"
        )
    # 7. Under load, and threads.
    if not args.no_load:
        from bench_load import measure as measure_load

        say("under load")
        res["load"] = measure_load(args.data, args.load_runs, say=say)
    res["seconds"] = time.perf_counter() - t_start
    (out / "results.json").write_text(json.dumps(res, indent=2, default=float) + "\n")
    report = _report(res)
    (out / "report.md").write_text(report)
    print(report)
    return 0


def _report(r: dict) -> str:
    b, q, mem, mc = r["bunny"], r["queries"], r["memory"], r["machine"]
    lines = [
        "# Performance suite",
        "",
        f"Machine: {mc['nproc']} cores, {mc['cpu']}, Python {mc['python']}, torch "
        f"{mc['torch']} ({mc['torch_threads']} torch threads, {mc.get('map_threads', '?')} map "
        f"threads), GPU: {mc['cuda'] or 'none'}. "
        f"Whole suite: {r['seconds'] / 60:.1f} min.",
        "",
        "| what | runs (s) | median (s) | / OctoMap (same run) | paper (s) | paper / OctoMap |",
        "|---|---|---|---|---|---|",
        f"| OctoMap insertion | {', '.join(f'{x:.2f}' for x in b['octomap']['runs'])} | "
        f"{b['octomap']['median']:.2f} | 1.0× | {PAPER_OCTOMAP:.1f} | 1.0× |",
        f"| GP independent prediction + cell update | "
        f"{', '.join(f'{x:.2f}' for x in b['gp_cell']['runs'])} | {b['gp_cell']['median']:.2f} | "
        f"**{b['ratio']:.1f}×** | {PAPER_INDEPENDENT:.0f} | "
        f"{PAPER_INDEPENDENT / PAPER_OCTOMAP:.0f}× |",
    ]
    if "bunny_block" in r:
        bb = r["bunny_block"]
        lines.append(
            f"| GP dependent prediction + block update (posteriors {bb['posterior_seconds']:.1f} s)"
            f" | {bb['seconds']:.1f} | {bb['seconds']:.1f} | {bb['ratio']:.0f}× | "
            f"{PAPER_DEPENDENT:.0f} | {PAPER_DEPENDENT / PAPER_OCTOMAP:.0f}× |"
        )
    tr = r["training"]
    lines += [
        "",
        f"Training: {tr['seconds']:.1f} s ({tr['blocks']} blocks, {tr['iterations']} L-BFGS "
        "iterations).",
        f"Queries on {q['points']:,} random points: `query` "
        f"{q['query_per_s'] / 1e6:.2f} M points/s, `occupancy` "
        f"{q['occupancy_per_s'] / 1e6:.2f} M points/s.",
        "",
        "| memory (fresh process) | peak RSS (MB) | above baseline (MB) | map state (MB) | "
        "bytes per predicted cell |",
        "|---|---|---|---|---|",
    ]
    for k, v in mem.items():
        state = f"{v['state_mb']:.1f} | {v['bytes_per_cell']:.1f}" if "state_mb" in v else "– | –"
        lines.append(
            f"| {k} | {v['peak_rss_mb']:.0f} | {v['peak_rss_mb'] - v['baseline_rss_mb']:.0f} | "
            f"{state} |"
        )
    if "load" in r:
        from bench_load import report as load_report

        lines += ["", "Under load (issue 13; paper hyperparameters):", "", load_report(r["load"])]
    for key, title in (("scaling_points", "hit points"), ("scaling_volume", "mapped volume")):
        if key not in r:
            continue
        lines += [
            "",
            f"Scaling in {title}:",
            "",
            "| x | hits | blocks | GP (s) | OctoMap (s) | ratio | GP RSS (MB) | OctoMap RSS (MB) "
            "| GP state (MB) |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        xk = "frac" if key == "scaling_points" else "copies"
        for s in r[key]:
            lines.append(
                f"| {s[xk]} | {s['hits']} | {s['blocks']} | {s['gp_seconds']:.2f} | "
                f"{s['octomap_seconds']:.2f} | {s['ratio']:.1f}× | {s['gp_rss_mb']:.0f} | "
                f"{s['octomap_rss_mb']:.0f} | {s['gp_state_mb']:.1f} |"
            )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
