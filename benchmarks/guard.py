"""CI regression guard: the GP/OctoMap time ratio on a reduced bunny case.

Usage::

    .venv/bin/python benchmarks/guard.py --data ../shared/data/stanford_bunny           # check
    .venv/bin/python benchmarks/guard.py --data ../shared/data/stanford_bunny --record  # re-record

Maps two bunny scans at 5% (``gpmap3d.experiments.timing.GUARD_CASE``) with the GP map
(cell updates) and with OctoMap, three times each, interleaved, in one process. It fails
(exit 1) when the median GP/OctoMap ratio is more than twice the ratio recorded in
``benchmarks/guard_baseline.json``. A ratio, not seconds, so that a slower or busier
machine does not trip it. The test suite runs the same check (tests/test_perf_guard.py).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from gpmap3d._machine import describe
from gpmap3d.experiments.timing import GUARD_CASE, guard_check, guard_measure

BASELINE = Path(__file__).with_name("guard_baseline.json")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/stanford_bunny")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--record", action="store_true", help="write the baseline instead of checking")
    args = ap.parse_args(argv)
    res = guard_measure(args.data, args.repeats)
    print(json.dumps(res, indent=2))
    if args.record:
        rec = {"ratio": res["ratio"], "runs": res, "case": GUARD_CASE, "machine": describe()}
        BASELINE.write_text(json.dumps(rec, indent=2) + "\n")
        print(f"recorded ratio {res['ratio']:.2f} in {BASELINE}")
        return 0
    recorded = json.loads(BASELINE.read_text())["ratio"]
    ok = guard_check(res["ratio"], recorded)
    print(
        f"GP/OctoMap ratio {res['ratio']:.2f}, recorded {recorded:.2f}: {'ok' if ok else 'WORSE'}"
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
