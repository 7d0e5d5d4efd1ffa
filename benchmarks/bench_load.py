"""The bunny cell map under load (issue 13): stalls next to multithreaded processes, threads.

Usage::

    .venv/bin/python benchmarks/bench_load.py --data ../shared/data/stanford_bunny \\
        --out /tmp/bench_load.json [--runs 5] [--thread-runs 3] \\
        [--phases unloaded,torch,gpmap,threads,legacy,legacy_load]

Times the bunny's cell path (``GPMap(0.002, 0.02, hyperparameters=<the paper's>)``, the
library's defaults otherwise, over the four paper scans at 10%, seed 0), in the phases
asked for (default: the first four):

- ``unloaded``: ``--runs`` times alone (median and max);
- ``torch``, ``gpmap``: ``--runs`` times while a competing process, started here, runs
  in a loop: 200×200 float64 matrix products and Cholesky factorisations with 1 ms
  sleeps on torch's default threads (multithreaded BLAS), or a second gpmap3d map (the
  bunny at 2%, library defaults) updated scan after scan;
- ``threads``: ``--thread-runs`` runs each with ``config.settings.threads`` 1 and 2,
  interleaved (the speed-up of two threads over one);
- ``legacy``: the ``unloaded`` runs with the policy before issue 13 (batches one after
  another in the calling thread, torch's own intra-op threads), for "unloaded no slower
  than today"; ``legacy_load``: the same next to the torch loop (minutes: this is the
  configuration that stalled).

Each competitor counts the work it completes; its slowdown is its rate alone (measured
first, for ``--alone`` seconds, while this process sleeps) over its rate while the map
runs. Targets (issue 13): under load, max ≤ 1.5× median and median ≤ 2× the unloaded
median; two threads ≥ 1.7× faster than one. Timings are wall clock on a shared
machine: the load average before and after each phase is recorded with them.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing as mp
import os
import statistics
import sys
import time
from pathlib import Path

from gpmap3d import GPMap, config
from gpmap3d._machine import describe
from gpmap3d.experiments.bunny import PAPER

HP = PAPER["hyperparameters"]
MAP = dict(resolution=0.002, block_size=0.02, hyperparameters=HP)
TARGETS = {"max_over_median": 1.5, "loaded_over_unloaded": 2.0, "speedup_2_over_1": 1.7}
COMPETITORS = ("torch", "gpmap")


# ---------------------------------------------------------------- competitors (own process)
def _torch_loop(count, stop, ready) -> None:
    """200×200 products and Cholesky factorisations, torch's default threads, 1 ms sleeps."""
    import torch

    g = torch.Generator().manual_seed(0)
    a = torch.randn(200, 200, dtype=torch.float64, generator=g)
    spd = a @ a.T + 200.0 * torch.eye(200, dtype=torch.float64)
    ready.set()
    while not stop.is_set():
        a @ a
        torch.linalg.cholesky(spd)
        count.value += 1
        time.sleep(0.001)


def _gpmap_loop(count, stop, ready, data: str) -> None:
    """A second gpmap3d map (bunny, 2% of the points, library defaults), scan after scan."""
    from gpmap3d.datasets.stanford import load_bunny

    scans = load_bunny(data, frac=0.02, seed=1)
    GPMap(**MAP).update(scans[0].points[:200], scans[0].origins[:200])  # first-call costs
    ready.set()
    while not stop.is_set():
        m = GPMap(**MAP)
        for s in scans:
            if stop.is_set():
                return
            m.update(s.points, s.origins)
            count.value += 1


@contextlib.contextmanager
def competitor(kind: str, data: str, alone: float):
    """Run competitor ``kind`` (see :data:`COMPETITORS`) in its own process.

    Its rate alone (units of work per second) is measured for ``alone`` seconds before
    the body runs and yielded as ``info["rate_alone"]``; ``info["rate"]()`` gives its
    rate since the body started. The process is stopped on exit.
    """
    ctx = mp.get_context("spawn")
    count, stop, ready = ctx.RawValue("q", 0), ctx.Event(), ctx.Event()
    target, args = (_torch_loop, ()) if kind == "torch" else (_gpmap_loop, (data,))
    proc = ctx.Process(target=target, args=(count, stop, ready, *args), daemon=True)
    proc.start()
    try:
        deadline = time.perf_counter() + 120
        while not ready.wait(0.2):
            if not proc.is_alive() or time.perf_counter() > deadline:
                raise RuntimeError(f"the {kind} competitor did not start (exit {proc.exitcode})")
        time.sleep(1.0)  # past its own warm-up
        c0, t0 = count.value, time.perf_counter()
        time.sleep(alone)
        info = {"rate_alone": (count.value - c0) / (time.perf_counter() - t0)}
        c1, t1 = count.value, time.perf_counter()
        info["rate"] = lambda: (count.value - c1) / (time.perf_counter() - t1)
        yield info
    finally:
        stop.set()
        proc.join(30)
        if proc.is_alive():
            proc.terminate()
            proc.join(5)


# ---------------------------------------------------------------- the map being timed
def load_scans(data: str, frac: float = 0.1):
    from gpmap3d.datasets.stanford import load_bunny

    return load_bunny(data, frac=frac, seed=0)


def cell_map_seconds(scans) -> float:
    """Wall time of the four-scan cell map, library defaults but the hyperparameters."""
    m = GPMap(**MAP)
    t0 = time.perf_counter()
    for s in scans:
        m.update(s.points, s.origins)
    return time.perf_counter() - t0


@contextlib.contextmanager
def legacy_policy():
    """The thread policy before issue 13: batches in order in the calling thread, with
    torch's intra-op threads (a benchmark shim around the private ``engine._run_batches``)."""
    from gpmap3d import engine, localgp

    def serial(p, nbytes, fn, *args, executor=None):
        for idx in localgp.batch_plan(p.chunks.sizes, nbytes):
            yield fn(p, idx, *args)

    real = engine._run_batches
    engine._run_batches = serial
    try:
        yield
    finally:
        engine._run_batches = real


def summary(runs: list[float]) -> dict:
    return {"runs": runs, "median": statistics.median(runs), "max": max(runs)}


def _load() -> float:
    return round(os.getloadavg()[0], 2)


PHASES = ("unloaded", "torch", "gpmap", "threads", "legacy", "legacy_load")


def measure(
    data: str,
    runs: int = 5,
    thread_runs: int = 3,
    alone: float = 5.0,
    phases=("unloaded", "torch", "gpmap", "threads"),
    frac: float = 0.1,
    say=print,
) -> dict:
    """The ``phases`` (of :data:`PHASES`), in that order; a JSON-ready dict.

    "unloaded", "torch" and "gpmap" time the map ``runs`` times alone and next to each
    competitor; "threads" times it ``thread_runs`` times with 1 and 2 threads,
    interleaved; "legacy" (and "legacy_load", next to the torch loop) with the thread
    policy before issue 13 (:func:`legacy_policy`).
    """
    unknown = set(phases) - set(PHASES)
    if unknown:
        raise ValueError(f"unknown phases {sorted(unknown)}; choose from {PHASES}")
    scans = load_scans(data, frac)
    cell_map_seconds(scans[:1])  # warm-up: first-call costs of torch and the loaders
    res: dict = {"machine": describe(), "map": {**MAP, "frac": frac, "scans": len(scans)}}

    def timed(label: str, n: int) -> dict:
        before = _load()
        out = []
        for i in range(n):
            out.append(cell_map_seconds(scans))
            say(f"{label}: run {i + 1}/{n}: {out[-1]:.2f} s")
        return summary(out) | {"loadavg_before": before, "loadavg_after": _load()}

    def loaded(label: str, kind: str) -> dict:
        say(f"{kind} competitor: its rate alone ({alone:g} s)")
        with competitor(kind, data, alone) as info:
            r = timed(label, runs)
            rate = info["rate"]()
        return r | {
            "competitor_rate_alone": info["rate_alone"],
            "competitor_rate_loaded": rate,
            "competitor_slowdown": info["rate_alone"] / rate if rate > 0 else float("inf"),
        }

    if "unloaded" in phases:
        res["unloaded"] = timed("unloaded", runs)
    for kind in COMPETITORS:
        if kind in phases:
            res[f"under_{kind}"] = loaded(f"under {kind}", kind)
    if "threads" in phases:
        th: dict[int, list[float]] = {1: [], 2: []}
        for i in range(thread_runs):
            for n in (1, 2):
                with config.override(threads=n):
                    th[n].append(cell_map_seconds(scans))
                say(f"threads={n}: run {i + 1}/{thread_runs}: {th[n][-1]:.2f} s")
        t = res["threads"] = {str(n): summary(v) for n, v in th.items()}
        t["speedup_2_over_1"] = t["1"]["median"] / t["2"]["median"]
    with legacy_policy():
        if "legacy" in phases:
            res["legacy_unloaded"] = timed("legacy, unloaded", runs)
        if "legacy_load" in phases:
            res["legacy_under_torch"] = loaded("legacy, under torch", "torch")
    res["targets"] = check(res)
    return res


def check(res: dict) -> dict:
    """Each target of issue 13 that the phases measured: value, bound and whether met."""
    out = {}

    def target(name: str, value: float, bound: float, at_least: bool = False) -> None:
        met = value >= bound if at_least else value <= bound
        out[name] = {"value": value, "bound": bound, "at_least": at_least, "met": met}

    base = res.get("unloaded", {}).get("median")
    for key in [f"under_{k}" for k in COMPETITORS] + ["legacy_under_torch"]:
        if key in res:
            r = res[key]
            target(f"{key}: max / median", r["max"] / r["median"], TARGETS["max_over_median"])
            if base:
                target(
                    f"{key}: median / unloaded", r["median"] / base, TARGETS["loaded_over_unloaded"]
                )
    if "threads" in res:
        s = res["threads"]["speedup_2_over_1"]
        target("threads: speed-up 2 over 1", s, TARGETS["speedup_2_over_1"], at_least=True)
    if base and "legacy_unloaded" in res:
        target("unloaded / before issue 13", base / res["legacy_unloaded"]["median"], 1.0)
    return out


def report(res: dict) -> str:
    """Markdown table of :func:`measure`'s result."""
    mc = res["machine"]
    base = res.get("unloaded", {}).get("median")

    def row(label: str, r: dict, extra: str = "–") -> str:
        runs = ", ".join(f"{x:.2f}" for x in r["runs"])
        rel = f"{r['median'] / base:.2f}" if base else "–"
        return (
            f"| {label} | {runs} | {r['median']:.2f} | {r['max']:.2f} | "
            f"{r['max'] / r['median']:.2f} | {rel} | {extra} | "
            f"{r['loadavg_before']} → {r['loadavg_after']} |"
        )

    lines = [
        f"Machine: {mc['nproc']} cores, {mc['cpu']}, torch {mc['torch']}, "
        f"{mc['map_threads']} map threads.",
        "",
        "| bunny cell map, 4 scans | runs (s) | median (s) | max (s) | max / median | "
        "median / unloaded | competitor slowdown | load average |",
        "|---|---|---|---|---|---|---|---|",
    ]
    labels = {
        "unloaded": "unloaded",
        "under_torch": "under load: torch 200×200 matmul + Cholesky loop",
        "under_gpmap": "under load: a second gpmap3d map",
        "legacy_unloaded": "before issue 13, unloaded",
        "legacy_under_torch": "before issue 13, torch loop",
    }
    for key, label in labels.items():
        if key in res:
            r = res[key]
            slow = r.get("competitor_slowdown")
            lines.append(row(label, r, "–" if slow is None else f"{slow:.2f}×"))
    if "threads" in res:
        t = res["threads"]

        def runs(n: str) -> str:
            return f"{t[n]['median']:.2f} s ({', '.join(f'{x:.2f}' for x in t[n]['runs'])})"

        lines += [
            "",
            f"Threads: 1 thread {runs('1')}, 2 threads {runs('2')}: speed-up "
            f"**{t['speedup_2_over_1']:.2f}×**.",
        ]
    if res["targets"]:
        lines += [
            "",
            "Targets: "
            + "; ".join(
                f"{k} {v['value']:.2f} ({'≥' if v['at_least'] else '≤'} {v['bound']:g}: "
                f"{'met' if v['met'] else 'NOT met'})"
                for k, v in res["targets"].items()
            )
            + ".",
        ]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/stanford_bunny")
    ap.add_argument("--out", default="bench_load.json")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--thread-runs", type=int, default=3)
    ap.add_argument("--alone", type=float, default=5.0, help="seconds of each competitor alone")
    ap.add_argument("--frac", type=float, default=0.1, help="bunny points per scan (0.1: paper)")
    ap.add_argument(
        "--phases",
        default="unloaded,torch,gpmap,threads",
        help=f"comma-separated, of {','.join(PHASES)} (legacy: the policy before issue 13)",
    )
    args = ap.parse_args(argv)
    t0 = time.perf_counter()

    def say(msg: str) -> None:
        print(f"[{time.perf_counter() - t0:7.1f} s] {msg}", flush=True)

    phases = tuple(p for p in args.phases.split(",") if p)
    res = measure(args.data, args.runs, args.thread_runs, args.alone, phases, args.frac, say)
    res["seconds"] = time.perf_counter() - t0
    Path(args.out).write_text(json.dumps(res, indent=2) + "\n")
    print(report(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
