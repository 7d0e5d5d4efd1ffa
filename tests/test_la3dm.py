"""The la3dm loader, held-out labels (issue 7) and the la3dm benchmark pipeline."""

import json

import numpy as np
import pytest
import scipy.stats

from gpmap3d.datasets.la3dm import heldout_labels, load_la3dm, within_range
from gpmap3d.exceptions import FileFormatError
from gpmap3d.scans import Scan

from .conftest import SHARED_DATA

LA3DM = SHARED_DATA / "la3dm"


def test_heldout_labels_lie_on_the_rays():
    origin = np.zeros((2, 3))
    hits = np.array([[2.0, 0.0, 0.0], [0.0, 0.0, 0.1]])  # the second is too short a ray
    xyz, lab = heldout_labels([Scan(hits, origin)], margin=0.2, per_ray=5, seed=1)
    assert lab.sum() == 2 and (lab == 0).sum() == 5
    free = xyz[lab == 0]
    assert np.allclose(free[:, 1:], 0) and (free[:, 0] >= 0).all() and (free[:, 0] <= 1.8).all()


def test_within_range():
    s = Scan(np.array([[1.0, 0, 0], [9.0, 0, 0]]), np.zeros((2, 3)))
    assert len(within_range(s, 8.0).points) == 1


def test_missing_world(tmp_path):
    with pytest.raises(FileFormatError, match="unknown la3dm world"):
        load_la3dm(tmp_path, "nowhere")
    with pytest.raises(FileFormatError, match="is missing"):
        load_la3dm(tmp_path, "sim_structured")


@pytest.mark.skipif(not LA3DM.is_dir(), reason=f"the la3dm data is not at {LA3DM}")
@pytest.mark.parametrize(
    "world, origin7", [("sim_structured", (5, 5, 0.1)), ("sim_unstructured", (5.6, 7, 0.1))]
)
def test_load_la3dm(world, origin7):
    scans = load_la3dm(LA3DM, world)
    assert len(scans) == 12 and all(len(s.points) == 3500 for s in scans)
    np.testing.assert_allclose(scans[0].origins[0], (1, 1, 0.1), atol=1e-3)
    np.testing.assert_allclose(scans[6].origins[0], origin7, atol=1e-3)
    r = np.linalg.norm(scans[0].points - scans[0].origins, axis=1)
    assert 0.4 < r.min() and r.max() < 10.5  # SOURCE.md: 0.46-10.27 m


@pytest.mark.slow
@pytest.mark.skipif(not LA3DM.is_dir(), reason=f"the la3dm data is not at {LA3DM}")
def test_run_la3dm_scores_equal_an_independent_computation(tmp_path):
    """One scan mapped, one held out, no Dask: the reported scores are scikit-learn's on
    labels and probabilities recomputed here (GP map rebuilt at the library's defaults
    with the reported hyperparameters, the calibrated PLSC written out with SciPy;
    OctoMap built with pyoctomap); the coverage bounds are recomputed from the cell
    centres of the held-out hits."""
    pyoctomap = pytest.importorskip("pyoctomap", reason="run_la3dm needs the 'octomap' extra")
    from sklearn.metrics import accuracy_score, brier_score_loss, f1_score, roc_auc_score

    from gpmap3d import GPMap
    from gpmap3d.experiments.la3dm import LA3DMConfig, run_la3dm

    cfg = LA3DMConfig(
        data=str(LA3DM),
        out=str(tmp_path),
        heldout=(1,),
        mapped=(2,),
        train_blocks=16,
        dask_workers=0,
        pictures=False,
    )
    r = run_la3dm(cfg)
    scans = load_la3dm(LA3DM, cfg.world)
    held, mapped = scans[0], scans[1]
    near = np.linalg.norm(mapped.points - mapped.origins, axis=1) <= cfg.max_range
    xyz, y = heldout_labels([within_range(held, cfg.max_range)], 2 * cfg.resolution, seed=0)
    assert r["points"] == {
        "mapped_hits": 3500,
        "gp_hits_within_range": int(near.sum()),
        "test_points": len(y),
        "test_occupied": int(y.sum()),
    }
    assert [s["scan"] for s in r["per_scan"]] == [2] and "skipped" in r["dask"]

    def scores(p):
        return {
            "auc": roc_auc_score(y, p),
            "accuracy": accuracy_score(y, p > 0.5),
            "f1": f1_score(y, p > 0.5),
            "brier": brier_score_loss(y, p),
            "known_fraction": np.mean(p != 0.5),
        }

    def check(reported, expected):
        for k, v in expected.items():
            assert reported[k] == pytest.approx(v, rel=1e-9, abs=1e-12), k

    m = GPMap(
        resolution=cfg.resolution,
        block_size=cfg.block_size,
        hyperparameters=r["hyperparameters"],
        gap=cfg.gap,
    ).update(mapped.points[near], mapped.origins[near])
    check(r["scores"]["gp_cell"], scores(m.occupancy(xyz)))
    mean, var = m.predict(xyz)
    a, b, gamma, eta = r["plsc"]["calibrated"]
    w = np.clip(1 - var / m.prior_variance, 0, 1)  # β scaled by the explained variance
    z = (a * mean + b * w) / np.sqrt(1 + a**2 * var)
    miss, hit = m.evidence.read((np.floor(xyz / cfg.resolution) + 0.5) * cfg.resolution).T
    z = z - gamma * np.log1p(miss) + eta * np.log1p(hit)  # the rays' counts
    check(r["scores"]["gp_cell_calibrated"], scores(scipy.stats.norm.cdf(z)))

    # Coverage bounds at the held-out hits: the truth at a cell centre is within ±d of 0.
    hits = xyz[y == 1]
    d = np.linalg.norm(hits - (np.floor(hits / cfg.resolution) + 0.5) * cfg.resolution, axis=1)
    hm, hv = m.predict(hits)
    seen = hv < m.unknown_variance()
    half = scipy.stats.norm.ppf(0.975) * np.sqrt(hv[seen])
    lo, hi = hm[seen] - half, hm[seen] + half
    u = r["uncertainty"]["gp_cell"]
    assert (u["hits"], u["n_cells"]) == (len(hits), seen.sum())
    assert u["lower"] == pytest.approx(np.mean((lo <= -d[seen]) & (d[seen] <= hi)))
    assert u["upper"] == pytest.approx(np.mean((lo <= d[seen]) & (-d[seen] <= hi)))
    assert u["max_offset"] <= np.sqrt(3) / 2 * cfg.resolution

    tree = pyoctomap.OcTree(cfg.resolution)  # every hit, rays truncated at max_range
    for o in np.unique(mapped.origins, axis=0):
        pts = np.ascontiguousarray(mapped.points[(mapped.origins == o).all(axis=1)])
        tree.insertPointCloud(pts, np.ascontiguousarray(o), max_range=cfg.max_range, lazy_eval=True)
    tree.updateInnerOccupancy()
    nodes = [tree.search(x) for x in xyz]
    check(
        r["scores"]["octomap"],
        scores(np.array([0.5 if n is None else n.getOccupancy() for n in nodes])),
    )
    assert r["totals"]["octomap_leaves"] == tree.getNumLeafNodes()

    report = (tmp_path / "report.md").read_text(encoding="utf-8")
    assert json.loads((tmp_path / "results.json").read_text())["scores"] == r["scores"]
    for name, key in (("OctoMap", "octomap"), ("GP map, library defaults", "gp_cell")):
        s = r["scores"][key]
        row = (
            f"| {name} | {s['auc']:.3f} | {s['accuracy']:.3f} | {s['f1']:.3f} | {s['brier']:.3f} |"
        )
        assert row in report
    assert "time, 1 scans (s)" in report and "Dask" not in report
    assert "no Poisson peer here" in report


def test_mapped_and_heldout_scans_are_checked(tmp_path):
    from gpmap3d.exceptions import InputError
    from gpmap3d.experiments.la3dm import LA3DMConfig, _mapped_scans

    cfg = LA3DMConfig(data="", out=str(tmp_path))
    assert _mapped_scans(cfg, 12) == (2, 3, 5, 6, 8, 9, 11, 12)
    with pytest.raises(InputError, match="mapped and held out"):
        _mapped_scans(LA3DMConfig(data="", out="", heldout=(1,), mapped=(1, 2)), 12)
    with pytest.raises(InputError, match=r"scan numbers in 1\.\.12"):
        _mapped_scans(LA3DMConfig(data="", out="", heldout=(13,)), 12)
