"""A larger real benchmark: the la3dm worlds (10 m, 12 scans), GP map against OctoMap.

Protocol (documented choices, as the data set prescribes none for held-out scoring):

- scans 1, 4, 7 and 10 are held out (one per sensor origin); the other 8 are mapped;
- 0.1 m cells (the la3dm and GPOctoMap setting), 1 m blocks (10³ cells, as on the
  bunny), 100-point chunks; the virtual empty point one cell (0.1 m) before each hit;
- hits beyond 8 m are dropped for the GP map; OctoMap gets every hit with
  ``max_range = 8`` (la3dm's ``max_range``: longer rays carve free space up to 8 m);
- hyperparameters trained by the sum of block log marginal likelihoods, from
  σ_f = 1, ℓ_m = 1, ℓ_s = 2, σ_n = 0.05 m;
- labels: each held-out hit (within 8 m) is occupied; two points drawn uniformly on its
  ray, at least two cells before the hit, are free. Unknown cells count as p = 0.5;
- the PLSC is the default, and also calibrated (α, β by maximum likelihood) on labels
  drawn the same way from the *mapped* scans, never the held-out ones;
- uncertainty: taking each held-out hit to lie on the surface (signed distance 0; the
  scans are simulated), the true value at the centre of the cell holding it lies
  within ±d, d the hit's distance to that centre (distance is 1-Lipschitz); the
  fraction of observed hit cells whose 95% interval holds that whole range, and the
  fraction whose interval meets it, bound the interval's coverage from below and above
  (the world has no reference surface, so no exact coverage, NLPD or mesh score, and no
  Poisson peer: occupancy peers only);
- the same GP map is also built on a local Dask cluster of 2 worker processes.

Every number goes to ``results.json``; ``report.md`` holds the tables and the figures.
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
from ..datasets.la3dm import heldout_labels, load_la3dm, within_range
from ..exceptions import InputError
from ..gpmap import GPMap
from .report import Report, fmt

__all__ = ["LA3DMConfig", "run_la3dm"]


@dataclasses.dataclass
class LA3DMConfig:
    """Settings of the la3dm benchmark (defaults: the protocol of the module docstring).

    Attributes
    ----------
    data : str
        The ``la3dm`` folder.
    out : str
        Output folder.
    world : str
        ``"sim_structured"`` or ``"sim_unstructured"``.
    heldout : tuple of int
        Scans (numbered from 1) whose rays give the test labels.
    mapped : tuple of int, optional
        Scans inserted into the maps, in this order (default: every scan not held out).
    resolution, block_size, max_range, gap : float
        Cell and block size, the range cut and the virtual-empty-point gap, metres.
    map_options : dict
        Further keyword arguments of the GP maps (e.g. ``{"max_points_per_gp": 50}``);
        empty (default): the library's defaults.
    init_hyperparameters : dict, optional
        Where the training starts; None (default): the library's scale-aware start,
        :meth:`Hyperparameters.for_grid <gpmap3d.hyperparameters.Hyperparameters.for_grid>`.
    train_blocks : int
        Blocks used by the training.
    dask_workers : int
        Worker processes of the local Dask cluster that rebuilds the GP map (0: no Dask
        run).
    seed : int
        Seed of the labels.
    pictures : bool
        Draw the figures.
    """

    data: str
    out: str
    world: str = "sim_structured"
    heldout: tuple[int, ...] = (1, 4, 7, 10)
    mapped: tuple[int, ...] | None = None
    resolution: float = 0.1
    block_size: float = 1.0
    max_range: float = 8.0
    gap: float = 0.1
    map_options: dict = dataclasses.field(default_factory=dict)
    init_hyperparameters: dict | None = None
    train_blocks: int = 256
    dask_workers: int = 2
    seed: int = 0
    pictures: bool = True


def run_la3dm(cfg: LA3DMConfig, progress: Callable[[str], None] | None = None) -> dict:
    """Run the benchmark; write ``results.json``, ``report.md`` and figures to ``cfg.out``.

    Parameters
    ----------
    cfg : LA3DMConfig
    progress : callable, optional
        Called with a short message at the start of each stage.

    Returns
    -------
    dict
        The contents of ``results.json``: ``config``, ``machine``, ``hyperparameters``,
        ``training``, ``points``, ``plsc``, ``per_scan`` and ``totals`` (times),
        ``dask``, ``scores`` (per map, on the held-out labels), ``seconds`` and, with
        pictures, ``figures``.
    """
    say = progress or (lambda msg: None)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    scans = load_la3dm(cfg.data, cfg.world)
    numbers = _mapped_scans(cfg, len(scans))
    mapped = [scans[i - 1] for i in numbers]
    held = [within_range(s, cfg.max_range) for i, s in enumerate(scans, 1) if i in cfg.heldout]
    gp_scans = [within_range(s, cfg.max_range) for s in mapped]
    xyz, labels = heldout_labels(held, 2 * cfg.resolution, seed=cfg.seed)
    cal_xyz, cal_labels = heldout_labels(gp_scans, 2 * cfg.resolution, seed=cfg.seed + 1)

    common = dict(
        resolution=cfg.resolution, block_size=cfg.block_size, gap=cfg.gap, **cfg.map_options
    )
    say("training hyperparameters")
    fit = (
        GPMap(**common, hyperparameters=cfg.init_hyperparameters)
        .fit_hyperparameters([(s.points, s.origins) for s in gp_scans], max_blocks=cfg.train_blocks)
        .hyperparameter_fit_
    )
    hp = fit.hyperparameters

    say("OctoMap")
    om = OctoMapBaseline(cfg.resolution, max_range=cfg.max_range)
    om_seconds = [om.update(s.points, s.origins) for s in mapped]
    say("GP map (local)")
    m = GPMap(**common, hyperparameters=hp)
    gp_stats = [m.update(s.points, s.origins).last_update_ for s in gp_scans]

    if cfg.dask_workers:
        say(f"GP map on a local Dask cluster of {cfg.dask_workers} workers")
        dask = _dask_run(common, hp, gp_scans, cfg.dask_workers, m)
    else:
        dask = {"skipped": "no Dask run was asked for (dask_workers = 0)"}

    p_om = om.occupancy(xyz)
    p_gp = m.occupancy(xyz)
    scores = {
        "octomap": ev.occupancy_scores(p_om, labels).as_dict(),
        "gp_cell": ev.occupancy_scores(p_gp, labels).as_dict(),
    }
    uncertainty = _hit_coverage(m, xyz[labels == 1])
    default = [m.occupancy_alpha, m.occupancy_beta, *m.occupancy_weights]
    m.fit_occupancy(cal_xyz, cal_labels)
    calibrated = [m.occupancy_alpha, m.occupancy_beta, *m.occupancy_weights]
    p_cal = m.occupancy(xyz)
    scores["gp_cell_calibrated"] = ev.occupancy_scores(p_cal, labels).as_dict()
    results = {
        "config": dataclasses.asdict(cfg),
        "machine": describe(),
        "hyperparameters": hp,
        "training": {"seconds": fit.seconds, "blocks": fit.n_blocks, "lml": fit.history[-1]},
        "points": {
            "mapped_hits": int(sum(len(s.points) for s in mapped)),
            "gp_hits_within_range": int(sum(len(s.points) for s in gp_scans)),
            "test_points": len(labels),
            "test_occupied": int(labels.sum()),
        },
        # α, β and the ray-evidence weights γ, η (gpmap3d.occupancy.plsc)
        "plsc": {"default": default, "calibrated": calibrated},
        "per_scan": [
            {
                "scan": i,
                "octomap_seconds": o,
                "gp_seconds": g.seconds,
                "gp_blocks": g.n_blocks,
                "gp_chunks": g.n_chunks,
            }
            for i, o, g in zip(numbers, om_seconds, gp_stats, strict=True)
        ],
        "totals": {
            "octomap_seconds": float(sum(om_seconds)),
            "gp_seconds": float(sum(g.seconds for g in gp_stats)),
            "gp_over_octomap": float(sum(g.seconds for g in gp_stats) / sum(om_seconds)),
            "gp_blocks": m.n_blocks,
            "gp_cells": m.n_cells,
            "gp_state_mb": m.nbytes / 2**20,
            "octomap_leaves": om.n_leaves,
        },
        "dask": dask,
        "scores": scores,
        "uncertainty": {"gp_cell": uncertainty},
    }
    if cfg.pictures:
        say("figures")
        probs = {"OctoMap": p_om, "GP map": p_gp}
        results["figures"] = _figures(out, m, om, xyz, labels, probs, cfg.heldout)
    results["seconds"] = time.perf_counter() - t_all
    _report(results).write(out, results)
    return results


def _hit_coverage(m: GPMap, hits: np.ndarray) -> dict:
    """Bounds on the 95% interval coverage at the cells holding held-out hits.

    The signed distance is 0 at a hit, so at the centre of its cell it lies in
    ``[-d, d]`` with ``d`` the hit's distance to that centre.
    """
    mean, var = m.predict(hits)
    centre = (np.floor(hits / m.resolution) + 0.5) * m.resolution
    d = np.linalg.norm(hits - centre, axis=1)
    b = ev.coverage_bounds(mean, var, -d, d, unknown_variance=m.unknown_variance())
    return b.as_dict() | {"hits": len(hits), "max_offset": float(d.max())}


def _mapped_scans(cfg: LA3DMConfig, n: int) -> tuple[int, ...]:
    """The numbers (from 1) of the scans to map; checks them against the ``n`` scans."""
    numbers = (
        tuple(i for i in range(1, n + 1) if i not in cfg.heldout)
        if cfg.mapped is None
        else tuple(cfg.mapped)
    )
    bad = [i for i in (*numbers, *cfg.heldout) if not 1 <= i <= n]
    if bad or not numbers or not cfg.heldout:
        raise InputError(
            f"`heldout` and `mapped` must be non-empty scan numbers in 1..{n}, "
            f"got heldout={cfg.heldout}, mapped={cfg.mapped}"
        )
    if set(numbers) & set(cfg.heldout):
        raise InputError(f"scans {sorted(set(numbers) & set(cfg.heldout))} are mapped and held out")
    return numbers


def _dask_run(common: dict, hp: dict, scans, workers: int, local: GPMap) -> dict:
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        return {"skipped": "dask[distributed] is not installed"}
    with (
        LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
        ) as cluster,
        Client(cluster) as client,
    ):
        GPMap(**common, hyperparameters=hp, executor=client).update(
            scans[0].points[:200], scans[0].origins[:200]
        )  # warm the workers up (imports, first calls)
        m = GPMap(**common, hyperparameters=hp, executor=client)
        t0 = time.perf_counter()
        for s in scans:
            m.update(s.points, s.origins)
        seconds = time.perf_counter() - t0
    a, b = local.cells(), m.cells()
    return {
        "workers": workers,
        "threads_per_worker": 1,
        "seconds": seconds,
        "max_abs_mean_difference": float(np.abs(a.mean - b.mean).max()),
        "max_rel_var_difference": float(np.abs(a.var / b.var - 1).max()),
    }


def _figures(
    out: Path, m: GPMap, om: OctoMapBaseline, xyz, labels, probs: dict, heldout: tuple[int, ...]
) -> dict:
    from ..viz import Layer, plot_curves, plot_panels

    cells, p = m.known_cells()
    occ = (p > 0.5) & (cells.var <= m.surface_variance())
    lo, hi = cells.xyz.min(0), cells.xyz.max(0)
    grid = ev.lattice_cells(lo, hi, m.resolution)[1]
    p_om = om.occupancy(grid)
    g_occ = grid[p_om > 0.5]
    plot_panels(
        [
            ("OctoMap: occupied leaves (p > 0.5)", [Layer(g_occ, values=g_occ[:, 2], size=1.0)]),
            (
                "GP map: occupied cells (p > 0.5, low variance)",
                [Layer(cells.xyz[occ], values=cells.xyz[occ, 2], size=1.0)],
            ),
        ],
        out / "fig_maps.png",
        label="height z (m)",
        cmap="viridis",
        view=(55.0, -60.0),
    )
    curves = []
    for name, pr in probs.items():
        fpr, tpr = ev.roc_curve(pr, labels)
        curves.append((f"{name} (AUC {ev.occupancy_scores(pr, labels).auc:.3f})", fpr, tpr))
    plot_curves(
        curves,
        out / "fig_roc.png",
        xlabel="false positive rate",
        ylabel="true positive rate",
        title=f"held-out rays (scans {', '.join(map(str, heldout))})",
        diagonal=True,
    )
    return {"maps": "fig_maps.png", "roc": "fig_roc.png"}


_NAMES = {
    "octomap": "OctoMap",
    "gp_cell": "GP map, library defaults",
    "gp_cell_calibrated": "GP map, PLSC calibrated on the mapped scans",
}


def _report(r: dict) -> Report:
    """The report of the results ``r`` (the contents of ``results.json``)."""
    t, d, p = r["totals"], r["dask"], r["points"]
    n = len(r["per_scan"])
    rep = Report(f"la3dm {r['config']['world']}: GP map vs OctoMap")
    rep.machine(r["machine"], r["seconds"])
    hp = ", ".join(f"{k} {v:.4g}" for k, v in r["hyperparameters"].items())
    rep.paragraph(
        f"{p['mapped_hits']} hits mapped ({n} scans; {p['gp_hits_within_range']} within "
        f"{r['config']['max_range']:g} m for the GP map); {p['test_points']} held-out test "
        f"points ({p['test_occupied']} occupied). Hyperparameters trained in "
        f"{r['training']['seconds']:.1f} s: {hp}."
    )
    header = ["map", "ROC AUC", "accuracy", "F1", "Brier", "known", f"time, {n} scans (s)"]
    rep.table([*header, "/ OctoMap"], [_score_row(k, s, t) for k, s in r["scores"].items()])
    u = r["uncertainty"]["gp_cell"]
    rep.paragraph(
        f"Uncertainty of the GP map's signed distance at the {u['hits']} held-out hits "
        f"({u['observed_fraction']:.0%} of their cells observed): the 95% interval holds "
        f"between {fmt(u['lower'], '.1%')} and {fmt(u['upper'], '.1%')} of the true values "
        "(bounds, taking the hits to lie on the surface: the truth at a cell centre is "
        "known only to within the hit's offset from "
        f"it, at most {u['max_offset'] * 1e3:.0f} mm; a calibrated map holds 95%). The "
        "world has no reference surface, so there is no exact coverage, NLPD or mesh score "
        "and no Poisson peer here: OctoMap is the occupancy peer."
    )
    if "seconds" in d:
        rep.paragraph(
            f"Dask, {d['workers']} local worker processes ({d['threads_per_worker']} thread each): "
            f"{d['seconds']:.2f} s against {t['gp_seconds']:.2f} s in one process; largest "
            f"difference from the local map: mean {d['max_abs_mean_difference']:.1e} m, "
            f"variance {d['max_rel_var_difference']:.1e} relative."
        )
    rep.table(
        ["scan", "OctoMap (s)", "GP (s)", "GP blocks", "GP chunks"],
        [
            [
                s["scan"],
                f"{s['octomap_seconds']:.3f}",
                f"{s['gp_seconds']:.2f}",
                s["gp_blocks"],
                s["gp_chunks"],
            ]
            for s in r["per_scan"]
        ],
    )
    if "figures" in r:
        rep.figures(r["figures"])
    return rep


def _score_row(key: str, s: dict, totals: dict) -> list[str]:
    """One map's scores with its mapping time (both GP rows share the GP map's time)."""
    seconds = totals["octomap_seconds"] if key == "octomap" else totals["gp_seconds"]
    return [
        _NAMES[key],
        *(f"{s[q]:.3f}" for q in ("auc", "accuracy", "f1", "brier")),
        f"{s['known_fraction']:.2f}",
        f"{seconds:.2f}",
        f"{seconds / totals['octomap_seconds']:.0f}×",
    ]
