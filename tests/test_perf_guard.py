"""The CI regression guard of issue 6 (benchmarks/guard.py), and its arithmetic."""

import importlib.util
import json
from pathlib import Path

import pytest

from gpmap3d import ckernel, config
from gpmap3d.experiments.timing import guard_check, guard_measure, median_ratio
from gpmap3d.kernels import covariance_backend

GUARD_PY = Path(__file__).resolve().parents[1] / "benchmarks" / "guard.py"


def load_guard():
    spec = importlib.util.spec_from_file_location("guard", GUARD_PY)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


guard = load_guard()


def test_guard_arithmetic():
    assert median_ratio([2.0, 9.0, 4.0], [1.0, 3.0, 1.0]) == 3.0
    assert guard_check(9.9, 5.0) and not guard_check(10.1, 5.0)


def test_there_is_one_baseline_per_kernel_backend():
    records = json.loads(guard.BASELINE.read_text())
    assert sorted(records) == sorted(guard.BACKENDS) == ["compiled", "torch"]
    for rec in records.values():
        assert rec["ratio"] == rec["runs"]["ratio"]
        assert rec["ratio"] == median_ratio(
            rec["runs"]["gp_cell"]["runs"], rec["runs"]["octomap"]["runs"]
        )
    # the torch formulas are the slower backend of the GP map
    assert records["torch"]["ratio"] > records["compiled"]["ratio"]


def test_the_baseline_follows_the_backend(monkeypatch):
    records = json.loads(guard.BASELINE.read_text())
    with config.override(compiled_kernel=False):
        assert covariance_backend() == "torch"
    monkeypatch.setattr(ckernel, "_ckernel", None)  # as where the extension is not built
    assert covariance_backend() == "torch"
    assert guard.recorded_ratio(covariance_backend()) == records["torch"]["ratio"]


def test_a_missing_baseline_says_how_to_record_it(tmp_path):
    path = tmp_path / "baseline.json"
    path.write_text(json.dumps({"compiled": {"ratio": 2.0}}))
    assert guard.recorded_ratio("compiled", path) == 2.0
    with pytest.raises(KeyError, match="--backend torch --record"):
        guard.recorded_ratio("torch", path)


def test_gp_to_octomap_ratio_has_not_regressed(bunny_dir):
    """Fails when the GP map got more than 2x slower relative to OctoMap than recorded."""
    backend = covariance_backend()
    recorded = guard.recorded_ratio(backend)
    res = guard_measure(str(bunny_dir), repeats=3)
    baseline = json.loads(guard.BASELINE.read_text())[backend]
    assert guard_check(res["ratio"], recorded), (
        f"GP/OctoMap time ratio {res['ratio']:.2f} with the {backend} kernels is more than "
        f"twice the recorded {recorded:.2f} (runs: {res}; recorded on {baseline['machine']})"
    )
