"""CI regression guard: the GP/OctoMap time ratio on a reduced bunny case.

Usage::

    .venv/bin/python benchmarks/guard.py --data ../shared/data/stanford_bunny           # check
    .venv/bin/python benchmarks/guard.py --data ../shared/data/stanford_bunny --record  # re-record
    .venv/bin/python benchmarks/guard.py --backend torch ...    # the torch kernels, either way

Maps two bunny scans at 5% (``gpmap3d.experiments.timing.GUARD_CASE``) with the GP map
(cell updates, on one thread like OctoMap, so that the ratio does not depend on the
cores a machine lends) and with OctoMap, three times each, interleaved, in one process. It fails
(exit 1) when the median GP/OctoMap ratio is more than twice the ratio recorded in
``benchmarks/guard_baseline.json``. A ratio, not seconds, so that a slower or busier
machine does not trip it. The test suite runs the same check (tests/test_perf_guard.py).

The baseline file holds one record per covariance backend, ``"compiled"`` (the C kernel,
:mod:`gpmap3d.ckernel`) and ``"torch"`` (the torch formulas, where the extension is not
built, the CPU lacks AVX2/FMA, or ``config.override(compiled_kernel=False)``); the check
uses the one of :func:`gpmap3d.kernels.covariance_backend`, ``--backend torch`` forces
the torch one. ``--record`` measures ``--sessions`` times (default 3) and records the
session with the median ratio, for the backend in use only.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import sys
from pathlib import Path

from gpmap3d import config
from gpmap3d.experiments.timing import GUARD_CASE, guard_check, guard_measure
from gpmap3d.kernels import covariance_backend

BASELINE = Path(__file__).with_name("guard_baseline.json")
BACKENDS = ("compiled", "torch")


def backend_settings(backend: str | None):
    """Context in which :func:`covariance_backend` is ``backend`` (None: as configured)."""
    if backend == "torch":
        return config.override(compiled_kernel=False)
    if backend == "compiled" and covariance_backend() != "compiled":
        raise SystemExit("the compiled kernel is not in use here (gpmap3d.ckernel.available())")
    return contextlib.nullcontext()


def recorded_ratio(backend: str, path: Path = BASELINE) -> float:
    """The GP/OctoMap ratio recorded for ``backend`` ("compiled" or "torch")."""
    records = json.loads(path.read_text())
    if backend not in records:
        raise KeyError(
            f"{path} has no baseline for the {backend!r} kernels (it has {sorted(records)}); "
            f"record one with benchmarks/guard.py --backend {backend} --record"
        )
    return records[backend]["ratio"]


def record(data: str, repeats: int, sessions: int, backend: str, path: Path = BASELINE) -> dict:
    """Measure ``sessions`` times and write the median session as ``backend``'s baseline."""
    runs = [guard_measure(data, repeats) for _ in range(sessions)]
    ratios = [r["ratio"] for r in runs]
    loads = [r["machine"]["loadavg"] for r in runs]
    median = runs[ratios.index(statistics.median_low(ratios))]
    machine = median.pop("machine")
    rec = {
        "ratio": median["ratio"],
        "runs": median,
        "session_ratios": ratios,
        "session_loadavg": loads,
        "case": GUARD_CASE,
        "machine": machine,
    }
    records = json.loads(path.read_text()) if path.exists() else {}
    records[backend] = rec
    path.write_text(json.dumps(records, indent=2) + "\n")
    return rec


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/stanford_bunny")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--backend", choices=BACKENDS, help="default: the one in use")
    ap.add_argument("--record", action="store_true", help="write the baseline instead of checking")
    ap.add_argument("--sessions", type=int, default=3, help="measurements when recording")
    args = ap.parse_args(argv)
    with backend_settings(args.backend):
        backend = covariance_backend()
        if args.record:
            rec = record(args.data, args.repeats, args.sessions, backend)
            print(json.dumps(rec["runs"], indent=2))
            print(
                f"recorded ratio {rec['ratio']:.2f} for the {backend} kernels in {BASELINE} "
                f"(sessions: {', '.join(f'{r:.2f}' for r in rec['session_ratios'])})"
            )
            return 0
        res = guard_measure(args.data, args.repeats)
    print(json.dumps(res, indent=2))
    recorded = recorded_ratio(backend)
    ok = guard_check(res["ratio"], recorded)
    print(
        f"GP/OctoMap ratio {res['ratio']:.2f} with the {backend} kernels, recorded "
        f"{recorded:.2f}: {'ok' if ok else 'WORSE'}"
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
