"""Kim & Kim (2014), Sec. 7, on the real Stanford Bunny scans, against OctoMap in the same run.

Four scans (bun000, bun090, bun180, bun270), a seeded 10% subsample, 2 mm cells and
2 cm blocks. The scans are inserted one by one into a GP map with cell updates, a GP
map with block updates and OctoMap, with the same points and sensor origins. After
every scan, each map is scored on the cells within 1 cm of the zippered surface
(occupancy) and its mesh against the zippered mesh (surface). Every number goes to
``results.json``; ``report.md`` embeds the figures and the tables, with the paper's
figures beside ours.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .. import evaluation as ev
from .._machine import describe
from ..baselines import OctoMapBaseline
from ..datasets.stanford import PAPER_SCANS, load_bunny, load_bunny_mesh
from ..gpmap import GPMap
from ..io import write_json
from ..occupancy import fit_plsc, plsc
from ..surface import marching_cubes_cells
from ..types import Mesh

__all__ = ["PAPER", "BunnyConfig", "run_bunny"]

MIN = 60.0
#: The paper's figures (Kim & Kim 2014, Sec. 7 and Table 2; times in seconds).
PAPER = {
    "hyperparameters": {
        "sigma_f": 0.1078,
        "ell_m": 0.05894,
        "ell_s": 0.06704,
        "noise_std": 2.616e-4,
    },
    "points": [4026, 3038, 4026, 3171],
    "octomap_seconds": [1.186, 0.764, 1.061, 1.014],
    "dependent_predict_seconds": [11.50 * MIN, 9.55 * MIN, 11.31 * MIN, 9.38 * MIN],
    "dependent_update_seconds": [10.10 * MIN, 9.14 * MIN, 11.96 * MIN, 9.64 * MIN],
    "independent_predict_seconds": [1.648 * MIN, 1.249 * MIN, 1.688 * MIN, 1.282 * MIN],
    "independent_update_seconds": [0.078, 0.062, 0.062, 0.047],
    "variance_threshold": 4e-4,
    "machine": "Intel Core i7-2630QM 2.0 GHz, 8 GB (C++)",
}


@dataclasses.dataclass
class BunnyConfig:
    """Settings of the bunny experiment (defaults: the paper's protocol).

    Attributes
    ----------
    data : str
        The ``stanford_bunny`` folder (holding ``data/`` and ``reconstruction/``).
    out : str
        Output folder.
    variance_ratio : float
        Cells with a variance above this fraction of the prior are removed from the
        pictures and the GP meshes. The default, 4e-4 / 0.1078², is the paper's threshold
        (4e-4 m² with σ_f = 0.1078) relative to its prior, so that it means the same with
        trained hyperparameters.
    train : bool
        Train the hyperparameters (else use the paper's).
    block_update : bool
        Also run the GP map with block updates (the slow, dependent path).
    whole_blocks : bool
        Also run a GP map with cell updates and no chunking (``max_points_per_gp=None``):
        each extended block is one GP.
    """

    data: str
    out: str
    scans: tuple[str, ...] = PAPER_SCANS
    frac: float = 0.1
    seed: int = 0
    resolution: float = 0.002
    block_size: float = 0.02
    max_points_per_gp: int | None = 100
    train: bool = True
    train_blocks: int = 256
    block_update: bool = True
    whole_blocks: bool = True
    band: float = 0.01
    variance_ratio: float = 4e-4 / 0.1078**2
    mesh_samples: int = 100_000
    pictures: bool = True


def _octomap_mesh(band: ev.BandCells, p: np.ndarray) -> Mesh:
    """Marching cubes of OctoMap's occupied-cell indicator (p > 0.5) over the band cells.

    This is how a voxel map is usually meshed: each blob of occupied cells is wrapped
    half a cell out (free and unknown cells count as empty).
    """
    return marching_cubes_cells(band.resolution, band.ijk, (p > 0.5).astype(float), level=0.5)


def _gp_stats(s, posterior_seconds: float) -> dict:
    # Block updates defer each block's posterior; this experiment scores the map after
    # every scan, so the posterior is computed then and counted as part of the update.
    return {
        "predict_seconds": s.predict_seconds,
        "update_seconds": s.update_seconds + posterior_seconds,
        "posterior_seconds": posterior_seconds,
        "seconds": s.seconds + posterior_seconds,
        "blocks": s.n_blocks,
        "chunks": s.n_chunks,
        "jitter": s.jitter,
    }


def run_bunny(cfg: BunnyConfig, progress: Callable[[str], None] | None = None) -> dict:
    """Run the experiment; write ``results.json``, ``report.md`` and the figures to ``cfg.out``.

    Parameters
    ----------
    cfg : BunnyConfig
    progress : callable, optional
        Called with a short message at the start of each stage.

    Returns
    -------
    dict
        The contents of ``results.json``.
    """
    say = progress or (lambda msg: None)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()

    say("loading scans and the reference mesh")
    scans = load_bunny(cfg.data, cfg.scans, frac=cfg.frac, seed=cfg.seed)
    V, F = load_bunny_mesh(cfg.data)
    band = ev.band_cells(V, F, cfg.resolution, cfg.band)

    hp, fit_info = dict(PAPER["hyperparameters"]), None
    if cfg.train:
        say("training hyperparameters (sum of block log marginal likelihoods)")
        probe = GPMap(
            cfg.resolution,
            cfg.block_size,
            hyperparameters=hp,
            max_points_per_gp=cfg.max_points_per_gp,
            seed=cfg.seed,
        )
        fit = probe.fit_hyperparameters(
            [tuple(s) for s in scans], max_blocks=cfg.train_blocks
        ).hyperparameter_fit_
        hp = fit.hyperparameters
        fit_info = {
            "hyperparameters": hp,
            "seconds": fit.seconds,
            "blocks": fit.n_blocks,
            "points": fit.n_points,
            "lml_at_paper_values": fit.history[0],
            "lml_trained": fit.history[-1],
            "iterations": len(fit.history) - 1,
            "message": fit.message,
        }
    common = dict(
        resolution=cfg.resolution,
        block_size=cfg.block_size,
        hyperparameters=hp,
        max_points_per_gp=cfg.max_points_per_gp,
        seed=cfg.seed,
    )
    gps = {"gp_cell": GPMap(**common, update="cell")}
    if cfg.block_update:
        gps["gp_block"] = GPMap(**common, update="block")
    if cfg.whole_blocks:
        gps["gp_cell_whole"] = GPMap(**{**common, "max_points_per_gp": None}, update="cell")
    om = OctoMapBaseline(cfg.resolution)
    threshold = cfg.variance_ratio * hp["sigma_f"] ** 2

    per_scan, snaps = [], []
    for t, scan in enumerate(scans):
        rec: dict = {"scan": scan.name, "points": len(scan.points)}
        say(f"scan {t + 1}/{len(scans)} ({scan.name}): OctoMap")
        rec["octomap_seconds"] = om.update(scan.points, scan.origins)
        for name, m in gps.items():
            say(f"scan {t + 1}/{len(scans)} ({scan.name}): {name.replace('_', ' ')}")
            stats = m.update(scan.points, scan.origins).last_update_
            rec[name] = _gp_stats(stats, m.refresh())
        say(f"scan {t + 1}/{len(scans)} ({scan.name}): evaluation")
        probs = {"octomap": om.occupancy(band.xyz)}
        meshes = {"octomap": _octomap_mesh(band, probs["octomap"])}
        for name, m in gps.items():
            probs[name] = m.occupancy(band.xyz)
            meshes[name] = m.mesh(variance_threshold=threshold)
        rec["occupancy"] = {
            k: ev.occupancy_scores(p, band.occupied).as_dict() for k, p in probs.items()
        }
        rec["surface"] = {
            k: ev.surface_scores(
                mesh.vertices, mesh.faces, V, F, n_samples=cfg.mesh_samples, seed=cfg.seed
            ).as_dict()
            | {"faces": len(mesh.faces)}
            for k, mesh in meshes.items()
        }
        per_scan.append(rec)
        snaps.append(_snapshot(gps, om, probs, band, threshold))

    final = per_scan[-1]
    roc = {k: ev.roc_curve(p, band.occupied) for k, p in probs.items()}
    calibrated = _heldout_plsc(gps["gp_cell"], band, cfg.seed)
    results = {
        "config": dataclasses.asdict(cfg),
        "machine": describe(),
        "paper": PAPER,
        "hyperparameters": hp,
        "training": fit_info,
        "variance_threshold": threshold,
        "band": {"cells": len(band.xyz), "occupied": int(band.occupied.sum()), "band_m": cfg.band},
        "per_scan": per_scan,
        "final": {
            "occupancy": final["occupancy"],
            "surface": final["surface"],
            "occupancy_gp_cell_heldout_plsc": calibrated,
        },
        "totals": _totals(per_scan, gps),
        "seconds": time.perf_counter() - t_all,
    }
    if cfg.pictures:
        say("figures")
        results["figures"] = _figures(out, scans, snaps, meshes, roc, threshold)
    write_json(out / "results.json", results)
    _write_report(out / "report.md", results)
    return results


def _snapshot(gps, om, probs, band, threshold) -> dict:
    """What the figures need after one scan: occupied cells of each map."""
    snap = {"octomap": band.xyz[probs["octomap"] > 0.5]}
    for name, m in gps.items():
        cells = m.cells()
        keep = (m.occupancy(cells.xyz) > 0.5) & (cells.var <= threshold)
        snap[name] = (cells.xyz[keep], cells.var[keep])
    return snap


def _heldout_plsc(m: GPMap, band: ev.BandCells, seed: int) -> dict:
    """PLSC α, β fitted on a random half of the band cells, scored on the other half."""
    rng = np.random.default_rng(seed)
    half = rng.random(len(band.xyz)) < 0.5
    mean, var = m.query(band.xyz)
    alpha, beta = fit_plsc(
        mean[half], var[half], band.occupied[half], alpha0=m.occupancy_alpha, beta0=m.occupancy_beta
    )
    p = plsc(mean[~half], var[~half], alpha, beta)
    scores = ev.occupancy_scores(p, band.occupied[~half]).as_dict()
    return scores | {"alpha": alpha, "beta": beta, "fitted_on_cells": int(half.sum())}


def _totals(per_scan: list[dict], gps: dict) -> dict:
    tot = {"octomap_seconds": sum(r["octomap_seconds"] for r in per_scan)}
    for name in gps:
        for k in ("predict_seconds", "update_seconds", "seconds"):
            tot[f"{name}_{k}"] = sum(r[name][k] for r in per_scan)
        tot[f"{name}_over_octomap"] = tot[f"{name}_seconds"] / tot["octomap_seconds"]
    return tot


def _figures(out: Path, scans, snaps, meshes, roc, threshold) -> dict:
    from ..viz import Layer, plot_curves, plot_mesh, plot_panels

    view = (20.0, -55.0)
    figs = {}
    panels = []
    for t, s in enumerate(scans):
        old = np.concatenate([q.points for q in scans[:t]]) if t else np.zeros((0, 3))
        panels.append(
            (
                f"({t + 1}) {s.name}",
                [
                    Layer(old, colour="0.75", size=0.6),
                    Layer(s.points, values=s.points[:, 1], size=0.8),
                ],
            )
        )
    plot_panels(
        panels,
        out / "fig_hits.png",
        up="y",
        view=view,
        label="height y (m)",
        suptitle="Hit points: new scan coloured by height, earlier scans grey",
    )
    figs["hits"] = "fig_hits.png"
    panels = [
        (f"after {s.name}", [Layer(sn["octomap"], values=sn["octomap"][:, 1], size=0.8)])
        for s, sn in zip(scans, snaps, strict=True)
    ]
    plot_panels(
        panels,
        out / "fig_octomap.png",
        up="y",
        view=view,
        label="height y (m)",
        suptitle="OctoMap: occupied cells (p > 0.5) near the surface, coloured by height",
    )
    figs["octomap"] = "fig_octomap.png"
    vmax = max(float(sn["gp_cell"][1].max(initial=0)) for sn in snaps)
    panels = [
        (f"after {s.name}", [Layer(sn["gp_cell"][0], values=sn["gp_cell"][1], size=0.8)])
        for s, sn in zip(scans, snaps, strict=True)
    ]
    plot_panels(
        panels,
        out / "fig_gp_cell.png",
        up="y",
        view=view,
        label="variance (m²)",
        vmin=0.0,
        vmax=vmax,
        suptitle=f"GP map (cell updates): occupied cells, variance > {threshold:.2g} m² removed",
    )
    figs["gp_cell"] = "fig_gp_cell.png"
    last = snaps[-1]
    allhits = np.concatenate([s.points for s in scans])
    panels = [("(a) all hit points", [Layer(allhits, colour="0.3", size=0.4)])]
    if "gp_block" in last:
        panels.append(
            (
                "(b) block updates",
                [Layer(last["gp_block"][0], values=last["gp_block"][1], size=0.8)],
            )
        )
    panels.append(
        ("(c) cell updates", [Layer(last["gp_cell"][0], values=last["gp_cell"][1], size=0.8)])
    )
    plot_panels(
        panels,
        out / "fig_block_vs_cell.png",
        up="y",
        view=view,
        label="variance (m²)",
        vmin=0.0,
        suptitle="Recursive block vs cell updates after four scans",
    )
    figs["block_vs_cell"] = "fig_block_vs_cell.png"
    plot_mesh(
        meshes["gp_cell"],
        out / "fig_mesh.png",
        up="y",
        views=((20.0, -55.0), (20.0, 125.0)),
        title="GP mesh (cell updates), coloured by vertex variance",
    )
    figs["mesh"] = "fig_mesh.png"
    labels = {
        "octomap": "OctoMap",
        "gp_cell": "GP map, cell updates",
        "gp_block": "GP map, block updates",
        "gp_cell_whole": "GP map, cell updates, whole extended blocks",
    }
    plot_curves(
        [(labels[k], fpr, tpr) for k, (fpr, tpr) in roc.items()],
        out / "fig_roc.png",
        xlabel="false-positive rate",
        ylabel="true-positive rate",
        title="Occupancy ROC, band cells, after four scans",
        diagonal=True,
    )
    figs["roc"] = "fig_roc.png"
    return figs


def _fmt(x: float, nd: int = 3) -> str:
    return "–" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def _write_report(path: Path, r: dict) -> None:
    from ..io._atomic import atomic_write

    names = {
        "octomap": "OctoMap",
        "gp_cell": "GP map, cell updates",
        "gp_block": "GP map, block updates",
        "gp_cell_whole": "GP map, cell updates, whole extended blocks",
    }
    maps = [k for k in names if k in r["final"]["occupancy"]]
    mach = r["machine"]
    L = ["# Stanford Bunny: GP map vs OctoMap (Kim & Kim 2014, Sec. 7)", ""]
    L.append(
        f"Machine: {mach['nproc']} cores, {mach['cpu']}, Python {mach['python']}, torch "
        f"{mach['torch']} ({mach['torch_threads']} threads). Whole run: {r['seconds']:.0f} s."
    )
    c = r["config"]
    L += [
        "",
        f"Scans {', '.join(c['scans'])}, seeded {c['frac']:.0%} subsample (seed {c['seed']}): "
        + ", ".join(str(s["points"]) for s in r["per_scan"])
        + " points (paper: "
        + ", ".join(map(str, PAPER["points"]))
        + "). Cells "
        f"{c['resolution'] * 1e3:g} mm, blocks {c['block_size'] * 1e2:g} cm, chunks of at most "
        f"{c['max_points_per_gp']} points. Sensor origins: per point, estimated (see "
        "`gpmap3d.datasets.stanford`). Evaluation: "
        f"{r['band']['cells']} cells within {c['band'] * 1e2:g} cm of the zippered surface "
        f"({r['band']['occupied']} occupied).",
    ]
    L += [
        "",
        "## Hyperparameters",
        "",
        "| | σ_f | ℓ_m (m) | ℓ_s (m) | σ_n (m) |",
        "|---|---|---|---|---|",
    ]
    p = PAPER["hyperparameters"]
    L.append(
        "| paper | "
        + " | ".join(f"{p[k]:.4g}" for k in ("sigma_f", "ell_m", "ell_s", "noise_std"))
        + " |"
    )
    h = r["hyperparameters"]
    L.append(
        "| this run | "
        + " | ".join(f"{h[k]:.4g}" for k in ("sigma_f", "ell_m", "ell_s", "noise_std"))
        + " |"
    )
    if r["training"]:
        tr = r["training"]
        L += [
            "",
            f"Trained in {tr['seconds']:.1f} s on {tr['blocks']} blocks ({tr['points']} points): "
            f"the summed log marginal likelihood rose from {tr['lml_at_paper_values']:.1f} at the "
            f"paper's values to {tr['lml_trained']:.1f} ({tr['iterations']} L-BFGS-B iterations).",
        ]
    L += [
        "",
        f"Variance threshold for pictures and GP meshes: {r['variance_threshold']:.3g} m² "
        f"(the paper's 4e-4 m² relative to its prior σ_f², applied to this run's prior).",
    ]
    L += [
        "",
        "## Occupancy after each scan (band cells)",
        "",
        "| scan | map | ROC AUC | accuracy | F1 | Brier | known |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in r["per_scan"]:
        for k in maps:
            o = s["occupancy"][k]
            L.append(
                f"| {s['scan']} | {names[k]} | {_fmt(o['auc'])} | {_fmt(o['accuracy'])} | "
                f"{_fmt(o['f1'])} | {_fmt(o['brier'])} | {o['known_fraction']:.0%} |"
            )
    cal = r["final"]["occupancy_gp_cell_heldout_plsc"]
    L += [
        "",
        f"PLSC fitted on a random half of the band cells (α = {cal['alpha']:.4g}, "
        f"β = {cal['beta']:.4g}) and scored on the other half, GP cell map after all scans: "
        f"AUC {cal['auc']:.3f}, accuracy {cal['accuracy']:.3f}, F1 {cal['f1']:.3f}, "
        f"Brier {cal['brier']:.3f}. The tables above use the defaults (α = 10/resolution, β = 0).",
    ]
    L += [
        "",
        "## Surface after each scan (against the zippered mesh)",
        "",
        "| scan | mesh | accuracy (mm) | completeness (mm) | Chamfer-L1 (mm) | F@1 mm | F@2 mm "
        "| faces |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in r["per_scan"]:
        for k in maps:
            m = s["surface"][k]
            label = "OctoMap, marching cubes of p > 0.5" if k == "octomap" else names[k]
            L.append(
                f"| {s['scan']} | {label} | {_fmt(m['accuracy'] * 1e3, 2)} | "
                f"{_fmt(m['completeness'] * 1e3, 2)} | {_fmt(m['chamfer_l1'] * 1e3, 2)} | "
                f"{_fmt(m['fscore']['1mm'])} | {_fmt(m['fscore']['2mm'])} | {m['faces']} |"
            )
    L += [
        "",
        "## Run times (cf. the paper's Table 2)",
        "",
        "Ours: one process, same scans and origins. Paper: C++ on an " + PAPER["machine"] + ".",
        "",
        "| scan | OctoMap (s) | GP dep. predict (s) | GP dep. update (s) | GP indep. predict (s) | "
        "GP indep. update (s) | indep. / OctoMap | paper: OctoMap (s) | dep. pred. | dep. upd. | "
        "indep. pred. | indep. upd. |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for i, s in enumerate(r["per_scan"]):
        b = s.get("gp_block")
        dep = f"{b['predict_seconds']:.2f} | {b['update_seconds']:.2f}" if b else "– | –"
        cc = s["gp_cell"]
        pp = i < len(PAPER["points"])
        paper = (
            (
                f"{PAPER['octomap_seconds'][i]:.3f} | "
                f"{PAPER['dependent_predict_seconds'][i] / MIN:.2f} min | "
                f"{PAPER['dependent_update_seconds'][i] / MIN:.2f} min | "
                f"{PAPER['independent_predict_seconds'][i] / MIN:.3f} min | "
                f"{PAPER['independent_update_seconds'][i]:.3f} s"
            )
            if pp
            else "– | – | – | – | –"
        )
        L.append(
            f"| {s['scan']} | {s['octomap_seconds']:.3f} | {dep} | {cc['predict_seconds']:.2f} | "
            f"{cc['update_seconds']:.3f} | {cc['seconds'] / s['octomap_seconds']:.1f}× | {paper} |"
        )
    t = r["totals"]
    dep = (
        f"{t['gp_block_predict_seconds']:.2f} | {t['gp_block_update_seconds']:.2f}"
        if "gp_block_seconds" in t
        else "– | –"
    )
    L.append(
        f"| total | {t['octomap_seconds']:.3f} | {dep} | {t['gp_cell_predict_seconds']:.2f} | "
        f"{t['gp_cell_update_seconds']:.3f} | {t['gp_cell_over_octomap']:.1f}× | 4.025 | "
        "41.74 min | 40.84 min | 5.867 min | 0.250 s |"
    )
    L += [
        "",
        f"GP cell updates, all {len(r['per_scan'])} scans: {t['gp_cell_seconds']:.2f} s = "
        f"{t['gp_cell_over_octomap']:.1f}× OctoMap's {t['octomap_seconds']:.2f} s (paper: 88×).",
    ]
    if "gp_block_seconds" in t:
        L.append(
            f"GP block updates: {t['gp_block_seconds']:.1f} s = {t['gp_block_over_octomap']:.0f}× "
            "OctoMap (paper: 82.6 min, about 1,230×)."
        )
    if "gp_cell_whole_seconds" in t:
        L.append(
            "GP cell updates without chunking (whole extended blocks): "
            f"{t['gp_cell_whole_seconds']:.1f} s = {t['gp_cell_whole_over_octomap']:.1f}× OctoMap."
        )
    if "figures" in r:
        f = r["figures"]
        L += ["", "## Figures", ""]
        captions = {
            "hits": "Hit points of the four scans (cf. Fig. 6a).",
            "octomap": "OctoMap after each scan (cf. Fig. 6b): holes where no ray hit a cell.",
            "gp_cell": "GP map after each scan, coloured by variance (cf. Fig. 6c).",
            "block_vs_cell": "Block vs cell updates after four scans (cf. Fig. 7a–c).",
            "mesh": "GP mesh, cell updates, coloured by vertex variance (cf. Fig. 7d).",
            "roc": "ROC curves of the three maps on the band cells.",
        }
        for key, file in f.items():
            L += [f"![{captions[key]}]({file})", "", f"*{captions[key]}*", ""]
    with atomic_write(path) as tmp:
        tmp.write_text("\n".join(L) + "\n", encoding="utf-8")
