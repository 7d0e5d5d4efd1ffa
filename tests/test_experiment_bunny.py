"""The bunny experiment on a reduced run, against independent recomputations.

Two scans at 2% of the points, no block-update map: the reported occupancy scores must
equal scikit-learn's on a GP map rebuilt here with the reported hyperparameters (the
PLSC written out with SciPy), OctoMap's must equal those of a tree built here with
pyoctomap directly, the GP map must beat OctoMap on ROC AUC (the paper's ordering) and
report.md must print the numbers of results.json.
"""

import json

import numpy as np
import pytest
import scipy.stats

pytest.importorskip("pyoctomap", reason="the bunny experiment needs the 'octomap' extra")
pytest.importorskip("igl", reason="the bunny experiment needs the 'eval' extra")
from sklearn.metrics import accuracy_score, brier_score_loss, f1_score, roc_auc_score

from gpmap3d import GPMap
from gpmap3d.cli import main
from gpmap3d.experiments import PAPER, BunnyConfig, run_bunny
from gpmap3d.experiments.bunny.prepare import prepare

SCANS = ("bun000", "bun090")


@pytest.fixture(scope="module")
def reduced(bunny_dir, tmp_path_factory):
    """The reduced run: its config, its results and the data it was built from."""
    cfg = BunnyConfig(
        data=str(bunny_dir),
        out=str(tmp_path_factory.mktemp("bunny")),
        scans=SCANS,
        frac=0.02,
        train_blocks=16,
        block_update=False,
        whole_blocks=False,
        mesh_samples=20_000,
    )
    return cfg, run_bunny(cfg), prepare(cfg)


def scores(p, y) -> dict:
    """Occupancy scores computed with scikit-learn (p > 0.5 is "occupied")."""
    return {
        "auc": roc_auc_score(y, p),
        "accuracy": accuracy_score(y, p > 0.5),
        "f1": f1_score(y, p > 0.5),
        "brier": brier_score_loss(y, p),
    }


def assert_scores(reported: dict, expected: dict) -> None:
    for k, v in expected.items():
        assert reported[k] == pytest.approx(v, rel=1e-9, abs=1e-12), k


@pytest.mark.slow
def test_gp_scores_equal_sklearn_on_a_map_rebuilt_with_the_reported_hyperparameters(reduced):
    cfg, r, data = reduced
    band = data.band
    assert r["band"] == {
        "cells": len(band.xyz),
        "occupied": int(band.occupied.sum()),
        "band_m": cfg.band,
    }
    m = GPMap(
        cfg.resolution,
        cfg.block_size,
        hyperparameters=r["hyperparameters"],
        max_points_per_gp=cfg.max_points_per_gp,
        seed=cfg.seed,
    )
    alpha = 10 / cfg.resolution  # the default PLSC: α = 10 / resolution, β = 0
    for scan, rec in zip(data.scans, r["per_scan"], strict=True):
        m.update(scan.points, scan.origins)
        mean, var = m.predict(band.xyz)
        p = scipy.stats.norm.cdf(alpha * mean / np.sqrt(1 + alpha**2 * var))
        assert_scores(rec["occupancy"]["gp_cell"], scores(p, band.occupied))
        assert rec["occupied_cells"]["gp_cell"] == np.count_nonzero(p > 0.5)
    mesh = m.mesh(variance_threshold=r["variance_threshold"])
    assert r["final"]["surface"]["gp_cell"]["faces"] == len(mesh.faces) > 0
    # The PLSC fitted on one half of the band cells, scored on the other half.
    cal = r["final"]["occupancy_gp_cell_heldout_plsc"]
    half = np.random.default_rng(cfg.seed).random(len(band.xyz)) < 0.5
    z = (cal["alpha"] * mean + cal["beta"]) / np.sqrt(1 + cal["alpha"] ** 2 * var)
    assert cal["fitted_on_cells"] == half.sum()
    assert_scores(cal, scores(scipy.stats.norm.cdf(z)[~half], band.occupied[~half]))


@pytest.mark.slow
def test_octomap_scores_equal_a_tree_built_with_pyoctomap_directly(reduced):
    import pyoctomap

    cfg, r, data = reduced
    band = data.band
    tree = pyoctomap.OcTree(cfg.resolution)
    for scan, rec in zip(data.scans, r["per_scan"], strict=True):
        for o in np.unique(scan.origins, axis=0):  # one cloud per sensor origin
            pts = np.ascontiguousarray(scan.points[(scan.origins == o).all(axis=1)])
            tree.insertPointCloud(pts, np.ascontiguousarray(o), max_range=-1.0, lazy_eval=True)
        tree.updateInnerOccupancy()
        nodes = [tree.search(x) for x in band.xyz]
        p = np.array([0.5 if n is None else n.getOccupancy() for n in nodes])
        assert rec["occupied_cells"]["octomap"] == np.count_nonzero(p > 0.5) > 0
        assert rec["occupancy"]["octomap"]["known_fraction"] == pytest.approx(np.mean(p != 0.5))
        assert_scores(rec["occupancy"]["octomap"], scores(p, band.occupied))


@pytest.mark.slow
def test_the_gp_map_beats_octomap_and_training_raises_the_likelihood(reduced):
    _, r, _ = reduced
    occ = r["final"]["occupancy"]
    assert set(occ) == {"octomap", "gp_cell"}
    assert occ["gp_cell"]["auc"] > occ["octomap"]["auc"] + 0.05
    assert occ["gp_cell"]["brier"] < occ["octomap"]["brier"]
    assert r["training"]["lml_trained"] > r["training"]["lml_at_paper_values"]
    assert r["hyperparameters"] != PAPER["hyperparameters"]


@pytest.mark.slow
def test_report_prints_the_numbers_of_results_json(reduced):
    cfg, r, _ = reduced
    out = cfg.out
    with open(f"{out}/results.json", encoding="utf-8") as fh:
        assert json.load(fh)["final"] == json.loads(json.dumps(r["final"]))
    with open(f"{out}/report.md", encoding="utf-8") as fh:
        report = fh.read()
    for s in r["per_scan"]:
        o = s["occupancy"]["gp_cell"]
        row = f"| {s['scan']} | GP map, cell updates | {o['auc']:.3f} | {o['accuracy']:.3f} | "
        assert row + f"{o['f1']:.3f} | {o['brier']:.3f} | {o['known_fraction']:.0%} |" in report
        o = s["occupancy"]["octomap"]
        assert f"| {s['scan']} | OctoMap | {o['auc']:.3f} | {o['accuracy']:.3f} | " in report
        m = s["surface"]["gp_cell"]
        assert f"| {m['chamfer_l1'] * 1e3:.2f} | {m['fscore']['1mm']:.3f} |" in report
        assert (
            f"| {s['octomap_seconds']:.3f} | – | – | {s['gp_cell']['predict_seconds']:.2f} |"
            in report
        )
    h = r["hyperparameters"]
    assert (
        "| this run | "
        + " | ".join(f"{h[k]:.4g}" for k in ("sigma_f", "ell_m", "ell_s", "noise_std"))
        in report
    )
    assert (
        f"to {r['training']['lml_trained']:.1f} ({r['training']['iterations']} L-BFGS-B" in report
    )
    t = r["totals"]
    assert f"{t['gp_cell_seconds']:.2f} s = {t['gp_cell_over_octomap']:.1f}× OctoMap's" in report
    assert set(r["figures"]) == {"hits", "octomap", "gp_cell", "block_vs_cell", "mesh", "roc"}
    for f in r["figures"].values():
        with open(f"{out}/{f}", "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
        assert f"]({f})" in report


def test_bunny_command_reports_missing_data(tmp_path, capsys):
    assert main(["bunny", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2
    assert "no such folder" in capsys.readouterr().err
