import json

import pytest

pytest.importorskip("pyoctomap", reason="the bunny experiment needs the 'octomap' extra")
pytest.importorskip("igl", reason="the bunny experiment needs the 'eval' extra")

from gpmap3d.cli import main


@pytest.mark.slow
def test_bunny_command_writes_report_json_and_figures(bunny_dir, tmp_path):
    out = tmp_path / "bunny"
    rc = main(
        [
            "bunny",
            "--data",
            str(bunny_dir),
            "--out",
            str(out),
            "--frac",
            "0.01",
            "--scans",
            "bun000",
            "bun090",
            "--no-block",
            "--no-progress",
        ]
    )
    assert rc == 0
    r = json.loads((out / "results.json").read_text())
    assert [s["scan"] for s in r["per_scan"]] == ["bun000", "bun090"]
    assert r["training"]["lml_trained"] >= r["training"]["lml_at_paper_values"]
    final = r["final"]
    assert set(final["occupancy"]) == {"octomap", "gp_cell", "gp_cell_whole"}
    for k in ("auc", "accuracy", "f1", "brier"):
        assert 0.0 <= final["occupancy"]["gp_cell"][k] <= 1.0
    assert r["totals"]["octomap_seconds"] > 0 and r["totals"]["gp_cell_seconds"] > 0
    report = (out / "report.md").read_text()
    for f in r["figures"].values():
        assert (out / f).stat().st_size > 0 and f"]({f})" in report
    assert "paper" in report and "Table 2" in report


def test_bunny_command_reports_missing_data(tmp_path, capsys):
    assert main(["bunny", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2
    assert "no such folder" in capsys.readouterr().err
