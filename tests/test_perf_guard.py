"""The CI regression guard of issue 6 (benchmarks/guard.py), and its arithmetic."""

import json
from pathlib import Path

from gpmap3d.experiments.timing import guard_check, guard_measure, median_ratio

BASELINE = Path(__file__).resolve().parents[1] / "benchmarks" / "guard_baseline.json"


def test_guard_arithmetic():
    assert median_ratio([2.0, 9.0, 4.0], [1.0, 3.0, 1.0]) == 3.0
    assert guard_check(9.9, 5.0) and not guard_check(10.1, 5.0)


def test_gp_to_octomap_ratio_has_not_regressed(bunny_dir):
    """Fails when the GP map got more than 2x slower relative to OctoMap than recorded."""
    recorded = json.loads(BASELINE.read_text())["ratio"]
    res = guard_measure(str(bunny_dir), repeats=3)
    assert guard_check(res["ratio"], recorded), (
        f"GP/OctoMap time ratio {res['ratio']:.2f} is more than twice the recorded "
        f"{recorded:.2f} (runs: {res})"
    )
