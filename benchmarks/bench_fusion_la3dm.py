"""Fusion and chunking rules on held-out data (issue 12): the la3dm world, trained hyperparameters.

Usage::

    .venv/bin/python benchmarks/bench_fusion_la3dm.py '[{}, {"fusion": "rbcm"}]'

Maps the 8 mapped scans of la3dm ``sim_structured`` (0.1 m cells, 1 m blocks, gap 0.1 m,
the hyperparameters trained by ``gpmap3d la3dm``: σ_f 0.2115, ℓ_m 2.055, ℓ_s 2.148,
σ_n 0.0317) with each variant of ``GPMap`` keyword arguments and prints ROC AUC, F1 and
Brier on the held-out rays' labels of ``bench_la3dm.py``: with the map's own
(self-calibrated) PLSC and after ``fit_occupancy`` on labels from the mapped scans.
A variant's ``"hyperparameters"`` replaces those trained values (the sweep of σ_f and
the length-scales in BENCHMARKS.md, issue 12 item 7)::

    .venv/bin/python benchmarks/bench_fusion_la3dm.py \
        '[{"hyperparameters": {"sigma_f": 0.1, "ell_m": 2.0, "ell_s": 2.0, "noise_std": 0.03}}]'

A variant's ``"fit"`` (a dict of ``fit_hyperparameters`` options) instead trains from the
library's scale-aware start on the mapped scans, as a new user would
(``GPMap(0.1, 1.0, gap=0.1).fit_hyperparameters(scans, max_blocks=256, **fit)``), and
maps with the result: the defaults, and the choice of G by held-out occupancy log-loss::

    .venv/bin/python benchmarks/bench_fusion_la3dm.py \
        '[{"fit": {}}, {"fit": {"select_gradient": true}}]'

Every row also prints ``"ceiling"``: the held-out AUC of the best classifier of the
field's (mean, log variance) pair, a gradient-boosted tree fitted and scored by 4-fold
cross-validation on the held-out labels themselves (an oracle no user has). It bounds
what any calibration of that field (PLSC or richer) can reach; ``"ceiling_with_rays"``
is the same oracle given the rays' miss and hit counts too (maps with ``ray_evidence``).
A variant ``{"ray_evidence": false}`` gives the field-only occupancy. A second
argument picks the world (default ``sim_structured``; ``sim_unstructured`` was kept out of
every choice)::

    .venv/bin/python benchmarks/bench_fusion_la3dm.py \
        '[{"fit": {}}, {"fit": {}, "ray_evidence": false}]' sim_unstructured
"""

import json
import sys
import time

import numpy as np
from sklearn.ensemble import HistGradientBoostingClassifier
from sklearn.metrics import roc_auc_score
from sklearn.model_selection import cross_val_predict

from gpmap3d import GPMap
from gpmap3d import evaluation as ev
from gpmap3d.datasets.la3dm import load_la3dm, within_range
from gpmap3d.experiments.la3dm import LA3DMConfig, _mapped_scans, heldout_labels

# An optional second argument names the world ("sim_unstructured": held out from choices).
WORLD = sys.argv[2] if len(sys.argv) > 2 else "sim_structured"
cfg = LA3DMConfig(data="../shared/data/la3dm", out="", world=WORLD)
scans = load_la3dm(cfg.data, cfg.world)
numbers = _mapped_scans(cfg, len(scans))
held = [within_range(s, cfg.max_range) for i, s in enumerate(scans, 1) if i in cfg.heldout]
gp_scans = [within_range(scans[i - 1], cfg.max_range) for i in numbers]
xyz, labels = heldout_labels(held, 2 * cfg.resolution, seed=cfg.seed)
cal_xyz, cal_labels = heldout_labels(gp_scans, 2 * cfg.resolution, seed=cfg.seed + 1)
GRID = {"resolution": 0.1, "block_size": 1.0, "gap": 0.1}  # a variant's "gap" replaces 0.1
hp = {"sigma_f": 0.2115, "ell_m": 2.055, "ell_s": 2.148, "noise_std": 0.0317}
for kw in json.loads(sys.argv[1] if len(sys.argv) > 1 else "[{}]"):
    kw = dict(kw)
    fit_options = kw.pop("fit", None)
    fit = None
    if fit_options is not None:
        t = time.perf_counter()
        fit = (
            GPMap(**{**GRID, **kw})
            .fit_hyperparameters(
                [(s.points, s.origins) for s in gp_scans], max_blocks=256, **fit_options
            )
            .hyperparameter_fit_
        )
        kw = {**kw, "hyperparameters": fit.hyperparameters}
        kw["fit"] = {
            "options": fit_options,
            "seconds": round(time.perf_counter() - t, 1),
            "gradient": fit.gradient,
            "selection": fit.gradient_selection,
        }
    options = {"hyperparameters": hp, **{k: v for k, v in kw.items() if k != "fit"}}
    m = GPMap(**{**GRID, **options})
    t = time.perf_counter()
    for s in gp_scans:
        m.update(s.points, s.origins)
    sec = time.perf_counter() - t
    s0 = ev.occupancy_scores(m.occupancy(xyz), labels)
    mean, var = m.predict(xyz)
    features = np.c_[mean, np.log(np.maximum(var, 1e-30))]
    oracle = HistGradientBoostingClassifier(random_state=0)
    q = cross_val_predict(oracle, features, labels, cv=4, method="predict_proba")[:, 1]
    ceiling = roc_auc_score(labels, q)
    ceiling_rays = None
    if m.evidence is not None:  # the same oracle on (μ, log σ², log(1 + misses), log(1 + hits))
        rays = np.log1p(m.evidence.read(m._cell_centres(xyz)))
        q = cross_val_predict(oracle, np.c_[features, rays], labels, cv=4, method="predict_proba")
        ceiling_rays = round(float(roc_auc_score(labels, q[:, 1])), 4)
    a, b = m.occupancy_alpha, m.occupancy_beta
    weights = m.occupancy_weights
    m.fit_occupancy(cal_xyz, cal_labels)
    s1 = ev.occupancy_scores(m.occupancy(xyz), labels)
    print(
        json.dumps(
            {
                "world": WORLD,
                "kw": kw,
                "sec": round(sec, 1),
                "own": [
                    round(s0.auc, 4),
                    round(s0.f1, 4),
                    round(s0.brier, 4),
                    round(a, 2),
                    round(b, 3),
                ],
                "ceiling": round(float(ceiling), 4),
                "ceiling_with_rays": ceiling_rays,
                "weights": [round(w, 3) for w in weights],
                "labels_cal": [
                    round(s1.auc, 4),
                    round(s1.f1, 4),
                    round(s1.brier, 4),
                    round(m.occupancy_alpha, 2),
                    round(m.occupancy_beta, 3),
                ],
            }
        ),
        flush=True,
    )
