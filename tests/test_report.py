"""The shared report helper, and the four experiments' reports rendered from committed results."""

import json
import re
from collections import Counter
from pathlib import Path

import pytest

from gpmap3d.experiments import clustering, gpis_study, la3dm
from gpmap3d.experiments.bunny import markdown as bunny_markdown
from gpmap3d.experiments.report import Report, fmt, machine_sentence

DOCS = Path(__file__).resolve().parents[1] / "docs"
MACHINE = {
    "nproc": 4,
    "cpu": "Some CPU",
    "python": "3.11.7",
    "torch": "2.3.0",
    "torch_threads": 4,
    "cuda": None,
}


def test_markdown_blocks_tables_and_figures():
    rep = (
        Report("Title")
        .machine(MACHINE, 61.4)
        .section("Scores")
        .parameters(
            {"paper": {"a": 0.123456, "b": 2.0}, "ours": {"a": 1e-5, "b": None}},
            {"a": "α", "b": "β (m)"},
        )
        .table(["map", "AUC"], [["GP", fmt(0.97549)], ["OctoMap", 3]])
        .paragraph("line one", "line two")
        .figures({"roc": "fig_roc.png"}, {"roc": "ROC curves."})
    )
    assert rep.markdown() == (
        "# Title\n\n"
        "Machine: 4 cores, Some CPU, Python 3.11.7, torch 2.3.0 (4 threads). Whole run: 61 s.\n\n"
        "## Scores\n\n"
        "| | α | β (m) |\n|---|---|---|\n| paper | 0.1235 | 2 |\n| ours | 1e-05 | – |\n\n"
        "| map | AUC |\n|---|---|\n| GP | 0.975 |\n| OctoMap | 3 |\n\n"
        "line one\nline two\n\n"
        "## Figures\n\n![ROC curves.](fig_roc.png)\n\n*ROC curves.*\n"
    )
    assert (
        Report("T").figures({"maps": "m.png"}, heading=None).markdown() == "# T\n\n![maps](m.png)\n"
    )


def test_fmt_and_machine_sentence():
    assert fmt(None) == fmt(float("inf")) == fmt(float("nan")) == "–"
    assert fmt(2 / 3) == "0.667" and fmt(2 / 3, ".1e") == "6.7e-01"
    gpu = machine_sentence({**MACHINE, "cuda": "H100"}, 2.6, what="Whole study")
    assert gpu.endswith("(4 threads), GPU H100. Whole study: 3 s.")
    assert machine_sentence().startswith("Machine: ")  # described afresh


def test_table_rows_must_match_the_header():
    with pytest.raises(ValueError, match="3 cells for 2 columns"):
        Report("T").table(["a", "b"], [[1, 2, 3]])


def test_write_puts_the_results_and_the_report_side_by_side(tmp_path):
    results = {"auc": 0.75, "per_scan": [1, 2]}
    rep = Report("T").paragraph(f"AUC {results['auc']:.3f}")
    path = rep.write(tmp_path, results, results_name="study.json", report_name="study.md")
    assert path == tmp_path / "study.md"
    assert json.loads((tmp_path / "study.json").read_text()) == results
    assert path.read_text(encoding="utf-8") == "# T\n\nAUC 0.750\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["study.json", "study.md"]  # no temp files


# Each committed report was written by the experiment from the JSON beside it: the
# shared helper must render the same tables (same rows, same digits) from that JSON.
RENDERED = [
    ("bunny/results.json", "bunny/report.md", bunny_markdown.report),
    ("la3dm/results.json", "la3dm/report.md", la3dm._report),
    ("duck_study/study.json", "duck_study/study.md", gpis_study._report),
    *(
        (f"clustering/{k}/clusters.json", f"clustering/{k}/report.md", clustering._report)
        for k in ("generated_seed0", "generated_3per_class", "objects_gpis", "objects_meshes")
    ),
]


@pytest.mark.parametrize("results, report, render", RENDERED, ids=[r[1] for r in RENDERED])
def test_committed_reports_render_the_same_tables(results, report, render):
    if not (DOCS / results).is_file():
        pytest.skip(f"{DOCS / results} is not in this checkout")
    r = json.loads((DOCS / results).read_text(encoding="utf-8"))
    if report in ("bunny/report.md", "la3dm/report.md") and not {
        "gp_map_settings",
        "uncertainty",
    } & set(r):
        # The reports gained peers and uncertainty scores (issue 12); a committed run of
        # the older format cannot render them. Regenerate it with `gpmap3d bunny` / `la3dm`.
        pytest.skip(f"{results} predates the report format with uncertainty scores")
    new = render(r).markdown().splitlines()
    old = (DOCS / report).read_text(encoding="utf-8").splitlines()
    assert [x for x in new if x.startswith("|")] == [x for x in old if x.startswith("|")]

    def headings(lines):
        return [x for x in lines if x.startswith("#") and x != "## Figures"]

    def figures(lines):
        return re.findall(r"\]\(([^)]+)\)", "\n".join(lines))

    assert headings(new) == headings(old) and figures(new) == figures(old)
    # Every number of the old report is in the new one (which adds the Python version
    # and the thread count to some machine lines).
    numbers = Counter(re.findall(r"\d+(?:\.\d+)?", "\n".join(new)))
    numbers.subtract(re.findall(r"\d+(?:\.\d+)?", "\n".join(old)))
    assert min(numbers.values()) >= 0
    if report == "bunny/report.md":  # this one is unchanged to the byte, but a final blank line
        assert "\n".join(new).rstrip() == "\n".join(old).rstrip()
