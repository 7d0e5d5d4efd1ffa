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
    "accuracy, mean (mm)",
    "accuracy, median (mm)",
    "completeness, mean (mm)",
    "completeness, median (mm)",
    "Chamfer-L1 (mm)",
    "F@1 mm",
    "F@2 mm",
    "faces",
]
_UNCERTAINTY_COLUMNS = [
    "scan",
    "map",
    "observed",
    "in 50% interval",
    "in 90% interval",
    "in 95% interval",
    "NLPD (nats)",
    "median σ (mm)",
    "median error (mm)",
]
_SUMMARY_COLUMNS = [
    "map",
    "ROC AUC",
    "F1",
    "Brier",
    "mesh accuracy, mean (mm)",
    "median (mm)",
    "F@1 mm",
    "F@2 mm",
    "in 95% interval",
    "NLPD (nats)",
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
    "roc": "ROC curves of the maps on the band cells.",
}


def report(r: dict) -> Report:
    """The report of the results ``r`` (the contents of ``results.json``)."""
    final = r["final"]
    maps = [k for k in LABELS if k in final["occupancy"]]
    meshes = [k for k in LABELS if k in final["surface"]]
    rep = Report("Stanford Bunny: GP map vs OctoMap and Poisson (Kim & Kim 2014, Sec. 7)")
    rep.machine(r["machine"], r["seconds"])
    rep.paragraph(_protocol(r))
    rep.section(f"Summary after all {len(r['per_scan'])} scans")
    rep.table(_SUMMARY_COLUMNS, [_summary_row(final, k) for k in meshes])
    rep.paragraph(
        "Occupancy on the band cells (p > 0.5 is occupied); mesh distances from the mesh "
        "to the zippered mesh; the 95% interval and NLPD of the signed distance on the band "
        "cells each GP map has observed. The headline row is `GPMap(resolution, block_size, "
        "hyperparameters=…)` with every other setting at the library's default, meshed by "
        "`mesh()` with its default threshold.",
        _poisson_sentence(r["poisson"]),
    )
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
        f"Variance threshold of the pictures and of the extra paper-threshold mesh: "
        f"{r['variance_threshold']:.3g} m² (the paper's 4e-4 m² relative to its prior σ_f², "
        "applied to this run's prior)."
    )
    rep.section("Occupancy after each scan (band cells)")
    rep.table(
        ["scan", "map", "ROC AUC", "accuracy", "F1", "Brier", "known"],
        [_occupancy_row(s, k) for s in r["per_scan"] for k in maps],
    )
    rep.paragraph(_plsc_sentence(final["occupancy_gp_cell_heldout_plsc"], r["gp_map_settings"]))
    rep.section("Uncertainty after each scan (observed band cells)")
    rep.table(
        _UNCERTAINTY_COLUMNS,
        [_uncertainty_row(s, k) for s in r["per_scan"] for k in maps if k in s["uncertainty"]],
    )
    rep.paragraph(
        "Observed: band cells whose variance is below the map's unknown threshold "
        "(`GPMap.unknown_variance()`); the other columns are over those cells. A calibrated "
        "posterior holds about 50%, 90% and 95% of the true signed distances in its central "
        "50%, 90% and 95% intervals (mean ± 0.674 σ, 1.645 σ, 1.960 σ). NLPD: the mean of "
        "−log N(truth; mean, var) with distances in metres (lower is better)."
    )
    rep.section("Surface after each scan (against the zippered mesh)")
    rep.table(
        _SURFACE_COLUMNS,
        [_surface_row(s, k) for s in r["per_scan"] for k in LABELS if k in s["surface"]],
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
    c, g = r["config"], r["gp_map_settings"]
    settings = ", ".join(
        f"{k} = {v}"
        for k, v in g.items()
        if k not in ("resolution", "block_size", "hyperparameters")
    )
    return (
        f"Scans {', '.join(c['scans'])}, seeded {c['frac']:.0%} subsample (seed {c['seed']}): "
        + ", ".join(str(s["points"]) for s in r["per_scan"])
        + " points (paper: "
        + ", ".join(map(str, PAPER["points"]))
        + "). Cells "
        f"{c['resolution'] * 1e3:g} mm, blocks {c['block_size'] * 1e2:g} cm. GP map settings "
        f"after the run: {settings}. Sensor origins: per point, estimated (see "
        "`gpmap3d.datasets.stanford`). Evaluation: "
        f"{r['band']['cells']} cells within {c['band'] * 1e2:g} cm of the zippered surface "
        f"({r['band']['occupied']} occupied)."
    )


def _poisson_sentence(p: dict) -> str:
    if "skipped" in p:
        return f"Open3D Poisson: skipped ({p['skipped']})."
    return (
        f"Open3D Poisson: screened Poisson reconstruction at depth {p['depth']} of the same "
        f"{p['points']} points, normals from Open3D's 30 nearest neighbours oriented towards "
        f"each point's sensor origin, no density trimming; {p['seconds']:.2f} s for the last "
        "scan (normals and reconstruction). It has no variance and no occupancy."
        + (
            f" The trimmed row removes the vertices below the {p['trimmed_quantile']:.0%} "
            "quantile of the Poisson density (the value of Open3D's tutorial, not tuned here)."
            if p.get("trimmed_quantile", 0) > 0
            else ""
        )
    )


def _plsc_sentence(cal: dict, settings: dict) -> str:
    a, b = settings.get("occupancy_alpha"), settings.get("occupancy_beta")
    numbers = all(isinstance(x, int | float) for x in (a, b))
    used = f"α = {a:.4g}, β = {b:.4g}" if numbers else "the map's default"
    return (
        f"PLSC fitted with the ground-truth labels of a random half of the band cells "
        f"(α = {cal['alpha']:.4g}, β = {cal['beta']:.4g}) and scored on the other half, GP "
        f"map with the library defaults after all scans: AUC {cal['auc']:.3f}, accuracy "
        f"{cal['accuracy']:.3f}, F1 {cal['f1']:.3f}, Brier {cal['brier']:.3f} (a bound, as "
        f"it uses the truth). The tables use the map's own PLSC ({used})."
    )


def _summary_row(final: dict, k: str) -> list[str]:
    o, u, m = final["occupancy"].get(k), final["uncertainty"].get(k), final["surface"][k]
    occ = [fmt(o[q]) for q in ("auc", "f1", "brier")] if o else ["–"] * 3
    mm = [fmt(m[q] * 1e3, ".2f") for q in ("accuracy", "accuracy_median")]
    unc = [fmt(u["coverage95"], ".2%"), fmt(u["nlpd"], ".2f")] if u else ["–"] * 2
    label = "OctoMap (mesh: marching cubes of p > 0.5)" if k == "octomap" else LABELS[k]
    return [label, *occ, *mm, fmt(m["fscore"]["1mm"]), fmt(m["fscore"]["2mm"]), *unc]


def _occupancy_row(s: dict, k: str) -> list[str]:
    o = s["occupancy"][k]
    scores = [fmt(o[q]) for q in ("auc", "accuracy", "f1", "brier")]
    return [s["scan"], LABELS[k], *scores, f"{o['known_fraction']:.0%}"]


def _uncertainty_row(s: dict, k: str) -> list[str]:
    u = s["uncertainty"][k]
    cover = [fmt(u[q], ".2%") for q in ("coverage50", "coverage90", "coverage95")]
    mm = [fmt(u[q] * 1e3, ".3f") for q in ("std_median", "error_median")]
    return [
        s["scan"],
        LABELS[k],
        f"{u['observed_fraction']:.0%}",
        *cover,
        fmt(u["nlpd"], ".2f"),
        *mm,
    ]


def _surface_row(s: dict, k: str) -> list[str]:
    m = s["surface"][k]
    label = "OctoMap, marching cubes of p > 0.5" if k == "octomap" else LABELS[k]
    keys = ("accuracy", "accuracy_median", "completeness", "completeness_median", "chamfer_l1")
    mm = [fmt(m[q] * 1e3, ".2f") for q in keys]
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
