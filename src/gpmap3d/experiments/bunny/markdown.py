"""The bunny experiment's ``report.md``, rendered from the results dict alone."""

from __future__ import annotations

from ..report import Report, fmt
from .config import LABELS, MIN, PAPER

__all__ = ["report"]

_HYPERPARAMETERS = {
    "sigma_f": "σ_f",
    "ell_m": "ℓ_m (m)",
    "ell_s": "ℓ_s (m)",
    "noise_std": "σ_n (m)",
}
_SURFACE_COLUMNS = [
    "scan",
    "mesh",
    "accuracy (mm)",
    "completeness (mm)",
    "Chamfer-L1 (mm)",
    "F@1 mm",
    "F@2 mm",
    "faces",
]
_TIME_COLUMNS = [
    "scan",
    "OctoMap (s)",
    "GP dep. predict (s)",
    "GP dep. update (s)",
    "GP indep. predict (s)",
    "GP indep. update (s)",
    "indep. / OctoMap",
    "paper: OctoMap (s)",
    "dep. pred.",
    "dep. upd.",
    "indep. pred.",
    "indep. upd.",
]
#: The paper's Table 2 totals, as printed there.
_PAPER_TOTALS = ["4.025", "41.74 min", "40.84 min", "5.867 min", "0.250 s"]
_CAPTIONS = {
    "hits": "Hit points of the four scans (cf. Fig. 6a).",
    "octomap": "OctoMap after each scan (cf. Fig. 6b): holes where no ray hit a cell.",
    "gp_cell": "GP map after each scan, coloured by variance (cf. Fig. 6c).",
    "block_vs_cell": "Block vs cell updates after four scans (cf. Fig. 7a–c).",
    "mesh": "GP mesh, cell updates, coloured by vertex variance (cf. Fig. 7d).",
    "roc": "ROC curves of the three maps on the band cells.",
}


def report(r: dict) -> Report:
    """The report of the results ``r`` (the contents of ``results.json``)."""
    maps = [k for k in LABELS if k in r["final"]["occupancy"]]
    rep = Report("Stanford Bunny: GP map vs OctoMap (Kim & Kim 2014, Sec. 7)")
    rep.machine(r["machine"], r["seconds"])
    rep.paragraph(_protocol(r))
    rep.section("Hyperparameters")
    hp = {"paper": PAPER["hyperparameters"], "this run": r["hyperparameters"]}
    rep.parameters(hp, _HYPERPARAMETERS)
    if tr := r["training"]:
        rep.paragraph(
            f"Trained in {tr['seconds']:.1f} s on {tr['blocks']} blocks ({tr['points']} points): "
            f"the summed log marginal likelihood rose from {tr['lml_at_paper_values']:.1f} at the "
            f"paper's values to {tr['lml_trained']:.1f} ({tr['iterations']} L-BFGS-B iterations)."
        )
    rep.paragraph(
        f"Variance threshold for pictures and GP meshes: {r['variance_threshold']:.3g} m² "
        f"(the paper's 4e-4 m² relative to its prior σ_f², applied to this run's prior)."
    )
    rep.section("Occupancy after each scan (band cells)")
    rep.table(
        ["scan", "map", "ROC AUC", "accuracy", "F1", "Brier", "known"],
        [_occupancy_row(s, k) for s in r["per_scan"] for k in maps],
    )
    cal = r["final"]["occupancy_gp_cell_heldout_plsc"]
    rep.paragraph(
        f"PLSC fitted on a random half of the band cells (α = {cal['alpha']:.4g}, "
        f"β = {cal['beta']:.4g}) and scored on the other half, GP cell map after all scans: "
        f"AUC {cal['auc']:.3f}, accuracy {cal['accuracy']:.3f}, F1 {cal['f1']:.3f}, "
        f"Brier {cal['brier']:.3f}. The tables above use the defaults (α = 10/resolution, β = 0)."
    )
    rep.section("Surface after each scan (against the zippered mesh)")
    rep.table(
        _SURFACE_COLUMNS,
        [_surface_row(s, k) for s in r["per_scan"] for k in maps],
    )
    rep.section("Run times (cf. the paper's Table 2)")
    rep.paragraph(
        f"Ours: one process, same scans and origins. Paper: C++ on an {PAPER['machine']}."
    )
    _times(rep, r)
    if "figures" in r:
        rep.figures(r["figures"], _CAPTIONS)
    return rep


def _protocol(r: dict) -> str:
    c = r["config"]
    return (
        f"Scans {', '.join(c['scans'])}, seeded {c['frac']:.0%} subsample (seed {c['seed']}): "
        + ", ".join(str(s["points"]) for s in r["per_scan"])
        + " points (paper: "
        + ", ".join(map(str, PAPER["points"]))
        + "). Cells "
        f"{c['resolution'] * 1e3:g} mm, blocks {c['block_size'] * 1e2:g} cm, chunks of at most "
        f"{c['max_points_per_gp']} points. Sensor origins: per point, estimated (see "
        "`gpmap3d.datasets.stanford`). Evaluation: "
        f"{r['band']['cells']} cells within {c['band'] * 1e2:g} cm of the zippered surface "
        f"({r['band']['occupied']} occupied)."
    )


def _occupancy_row(s: dict, k: str) -> list[str]:
    o = s["occupancy"][k]
    scores = [fmt(o[q]) for q in ("auc", "accuracy", "f1", "brier")]
    return [s["scan"], LABELS[k], *scores, f"{o['known_fraction']:.0%}"]


def _surface_row(s: dict, k: str) -> list[str]:
    m = s["surface"][k]
    label = "OctoMap, marching cubes of p > 0.5" if k == "octomap" else LABELS[k]
    mm = [fmt(m[q] * 1e3, ".2f") for q in ("accuracy", "completeness", "chamfer_l1")]
    return [s["scan"], label, *mm, fmt(m["fscore"]["1mm"]), fmt(m["fscore"]["2mm"]), m["faces"]]


def _times(rep: Report, r: dict) -> None:
    """The per-scan run-time table beside the paper's Table 2, and the totals."""
    rows = []
    for i, s in enumerate(r["per_scan"]):
        b, cc = s.get("gp_block"), s["gp_cell"]
        dep = [f"{b['predict_seconds']:.2f}", f"{b['update_seconds']:.2f}"] if b else ["–", "–"]
        rows.append(
            [
                s["scan"],
                f"{s['octomap_seconds']:.3f}",
                *dep,
                f"{cc['predict_seconds']:.2f}",
                f"{cc['update_seconds']:.3f}",
                f"{cc['seconds'] / s['octomap_seconds']:.1f}×",
                *_paper_times(i),
            ]
        )
    t = r["totals"]
    block = "gp_block_seconds" in t
    dep = (
        [f"{t['gp_block_predict_seconds']:.2f}", f"{t['gp_block_update_seconds']:.2f}"]
        if block
        else ["–", "–"]
    )
    rows.append(
        [
            "total",
            f"{t['octomap_seconds']:.3f}",
            *dep,
            f"{t['gp_cell_predict_seconds']:.2f}",
            f"{t['gp_cell_update_seconds']:.3f}",
            f"{t['gp_cell_over_octomap']:.1f}×",
            *_PAPER_TOTALS,
        ]
    )
    rep.table(
        _TIME_COLUMNS,
        rows,
    )
    lines = [
        f"GP cell updates, all {len(r['per_scan'])} scans: {t['gp_cell_seconds']:.2f} s = "
        f"{t['gp_cell_over_octomap']:.1f}× OctoMap's {t['octomap_seconds']:.2f} s (paper: 88×)."
    ]
    if block:
        lines.append(
            f"GP block updates: {t['gp_block_seconds']:.1f} s = {t['gp_block_over_octomap']:.0f}× "
            "OctoMap (paper: 82.6 min, about 1,230×)."
        )
    if "gp_cell_whole_seconds" in t:
        lines.append(
            "GP cell updates without chunking (whole extended blocks): "
            f"{t['gp_cell_whole_seconds']:.1f} s = {t['gp_cell_whole_over_octomap']:.1f}× OctoMap."
        )
    rep.paragraph(*lines)


def _paper_times(i: int) -> list[str]:
    """The paper's Table 2 row of scan ``i`` (dashes past its four scans)."""
    if i >= len(PAPER["points"]):
        return ["–"] * 5
    return [
        f"{PAPER['octomap_seconds'][i]:.3f}",
        f"{PAPER['dependent_predict_seconds'][i] / MIN:.2f} min",
        f"{PAPER['dependent_update_seconds'][i] / MIN:.2f} min",
        f"{PAPER['independent_predict_seconds'][i] / MIN:.3f} min",
        f"{PAPER['independent_update_seconds'][i]:.3f} s",
    ]
