"""The bunny experiment on a reduced run, against independent recomputations.

Two scans at 2% of the points, no block-update map: the reported occupancy scores must
equal scikit-learn's on a GP map rebuilt here at the library's defaults with the
reported hyperparameters, its uncertainty scores those written out with SciPy, its
meshes those of the rebuilt map, OctoMap's scores those of a tree built here with
pyoctomap directly, the Poisson peer's mesh one built here with Open3D on the same
points; the GP map must beat OctoMap on ROC AUC (the paper's ordering) and report.md
must print the numbers of results.json.
"""

import json
import sys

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
    # The headline map: the library's defaults, only cells, blocks and hyperparameters set.
    m = GPMap(
        resolution=cfg.resolution, block_size=cfg.block_size, hyperparameters=r["hyperparameters"]
    )
    z95 = scipy.stats.norm.ppf(0.975)
    for scan, rec in zip(data.scans, r["per_scan"], strict=True):
        m.update(scan.points, scan.origins)
        p = m.occupancy(band.xyz)
        assert_scores(rec["occupancy"]["gp_cell"], scores(p, band.occupied))
        assert rec["occupied_cells"]["gp_cell"] == np.count_nonzero(p > 0.5)
        mean, var = m.predict(band.xyz)
        seen = var < m.unknown_variance()
        err, sd = band.sd[seen] - mean[seen], np.sqrt(var[seen])
        u = rec["uncertainty"]["gp_cell"]
        assert u["n_cells"] == seen.sum() > 0
        assert u["coverage95"] == pytest.approx(np.mean(np.abs(err) <= z95 * sd), abs=1e-12)
        nlpd = -scipy.stats.norm.logpdf(band.sd[seen], mean[seen], sd).mean()
        assert u["nlpd"] == pytest.approx(nlpd, rel=1e-9)
    assert r["final"]["surface"]["gp_cell"]["faces"] == len(m.mesh().faces) > 0
    paper = m.mesh(variance_threshold=r["variance_threshold"])
    assert r["final"]["surface"]["gp_cell_paper_threshold"]["faces"] == len(paper.faces)
    # The PLSC fitted on one half of the band cells, scored on the other half.
    cal = r["final"]["occupancy_gp_cell_heldout_plsc"]
    half = np.random.default_rng(cfg.seed).random(len(band.xyz)) < 0.5
    w = np.clip(1 - var / m.prior_variance, 0, 1)  # β scaled by the explained variance
    z = (cal["alpha"] * mean + cal["beta"] * w) / np.sqrt(1 + cal["alpha"] ** 2 * var)
    assert cal["fitted_on_cells"] == half.sum()
    assert_scores(cal, scores(scipy.stats.norm.cdf(z)[~half], band.occupied[~half]))


@pytest.mark.slow
def test_poisson_peer_meshes_the_same_points(reduced):
    o3d = pytest.importorskip("open3d", reason="the Poisson peer needs the 'bench' extra")
    import igl

    cfg, r, data = reduced
    pts = np.concatenate([s.points for s in data.scans])
    org = np.concatenate([s.origins for s in data.scans])
    assert r["poisson"]["points"] == len(pts) and r["poisson"]["depth"] == cfg.poisson_depth
    assert r["per_scan"][-1]["poisson_seconds"] == r["poisson"]["seconds"] > 0
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(30))
    n = np.asarray(pcd.normals)
    n *= np.sign(np.sum(n * (org - pts), axis=1))[:, None]
    pcd.normals = o3d.utility.Vector3dVector(n)
    mesh, _ = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
        pcd, depth=cfg.poisson_depth
    )
    s = r["final"]["surface"]["poisson"]
    assert s["faces"] == pytest.approx(len(mesh.triangles), rel=0.02)
    # Its accuracy, recomputed with Open3D's own area samples and libigl's distances.
    x = np.asarray(mesh.sample_points_uniformly(cfg.mesh_samples).points)
    d = np.sqrt(igl.point_mesh_squared_distance(x, data.vertices, data.faces)[0])
    assert s["accuracy_median"] == pytest.approx(np.median(d), rel=0.05)
    # The mean of a heavy tail (Poisson's closing sheets): two independent samples of the
    # same surface agree within their standard errors (Open3D's sampler is unseeded).
    se = d.std() / np.sqrt(len(d))
    assert abs(s["accuracy"] - d.mean()) < 6 * se + 0.02 * d.mean()
    trimmed = r["final"]["surface"]["poisson_trimmed"]  # the same surface, fewer vertices
    assert 0.9 * s["faces"] < trimmed["faces"] < s["faces"]


def test_missing_open3d_skips_the_poisson_row(bunny_dir, monkeypatch):
    from gpmap3d.experiments.bunny.mapping import _poisson
    from gpmap3d.experiments.bunny.markdown import _poisson_sentence

    monkeypatch.setitem(sys.modules, "open3d", None)  # import open3d raises ImportError
    record = {"depth": 8, "trimmed_quantile": 0.01}
    scan = type("S", (), {"points": np.ones((40, 3)), "origins": np.zeros((40, 3))})
    assert _poisson([scan], record) == {}
    assert "gpmap3d[bench]" in record["skipped"]
    assert _poisson_sentence(record).startswith("Open3D Poisson: skipped (")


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
    assert set(r["final"]["uncertainty"]) == {"gp_cell"}
    assert set(r["final"]["surface"]) >= {"octomap", "gp_cell", "gp_cell_paper_threshold"}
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
        row = f"| {s['scan']} | GP map, library defaults | {o['auc']:.3f} | {o['accuracy']:.3f} | "
        assert row + f"{o['f1']:.3f} | {o['brier']:.3f} | {o['known_fraction']:.0%} |" in report
        o = s["occupancy"]["octomap"]
        assert f"| {s['scan']} | OctoMap | {o['auc']:.3f} | {o['accuracy']:.3f} | " in report
        m = s["surface"]["gp_cell"]
        assert f"| {m['chamfer_l1'] * 1e3:.2f} | {m['fscore']['1mm']:.3f} |" in report
        assert f"| {m['accuracy'] * 1e3:.2f} | {m['accuracy_median'] * 1e3:.2f} |" in report
        u = s["uncertainty"]["gp_cell"]
        assert f"| {u['coverage90']:.2%} | {u['coverage95']:.2%} | {u['nlpd']:.2f} |" in report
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
    f = r["final"]
    o, m, u = f["occupancy"]["gp_cell"], f["surface"]["gp_cell"], f["uncertainty"]["gp_cell"]
    summary = (
        f"| GP map, library defaults | {o['auc']:.3f} | {o['f1']:.3f} | {o['brier']:.3f} | "
        f"{m['accuracy'] * 1e3:.2f} | {m['accuracy_median'] * 1e3:.2f} | "
        f"{m['fscore']['1mm']:.3f} | {m['fscore']['2mm']:.3f} | {u['coverage95']:.2%} | "
        f"{u['nlpd']:.2f} |"
    )
    assert summary in report
    if "skipped" not in r["poisson"]:
        assert "| Open3D Poisson, same points | – | – | – |" in report
    t = r["totals"]
    assert f"{t['gp_cell_seconds']:.2f} s = {t['gp_cell_over_octomap']:.1f}× OctoMap's" in report
    assert set(r["figures"]) == {"hits", "octomap", "gp_cell", "block_vs_cell", "mesh", "roc"}
    for f in r["figures"].values():
        with open(f"{out}/{f}", "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
        assert f"]({f})" in report


def test_bunny_command_reports_missing_data(tmp_path, capsys):
    assert main(["bunny", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2
    assert "--data" in (err := capsys.readouterr().err) and "no such" in err
