"""Running the bunny maps: training, scan-by-scan insertion and the scores after every scan."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from ... import evaluation as ev
from ...baselines import OctoMapBaseline, poisson_mesh
from ...exceptions import MissingDependencyError
from ...gpmap import GPMap
from ...occupancy import default_plsc, fit_plsc, plsc
from ...surface import marching_cubes_cells
from ...types import Mesh, UpdateStats
from .config import PAPER, BunnyConfig
from .prepare import BunnyData

__all__ = [
    "MapRun",
    "build_maps",
    "gp_map",
    "heldout_plsc",
    "insert_and_score",
    "totals",
    "train",
]


def gp_map(cfg: BunnyConfig, hp: dict, **extra) -> GPMap:
    """An empty GP map of the run: the library's defaults, with ``cfg.map_options`` and
    ``extra`` (the variants' differences) on top."""
    options = {**cfg.map_options, **extra}
    return GPMap(
        resolution=cfg.resolution, block_size=cfg.block_size, hyperparameters=hp, **options
    )


def train(
    cfg: BunnyConfig, data: BunnyData, say: Callable[[str], None]
) -> tuple[dict, dict | None]:
    """The hyperparameters of the run and the training record (None when not trained).

    Trained by the sum of block log marginal likelihoods over all scans, starting at the
    paper's values; the paper's values themselves when ``cfg.train`` is false.
    """
    hp = dict(PAPER["hyperparameters"])
    if not cfg.train:
        return hp, None
    say("training hyperparameters (sum of block log marginal likelihoods)")
    fit = (
        gp_map(cfg, hp)
        .fit_hyperparameters([tuple(s) for s in data.scans], max_blocks=cfg.train_blocks)
        .hyperparameter_fit_
    )
    return fit.hyperparameters, {
        "hyperparameters": fit.hyperparameters,
        "seconds": fit.seconds,
        "blocks": fit.n_blocks,
        "points": fit.n_points,
        "lml_at_paper_values": fit.history[0],
        "lml_trained": fit.history[-1],
        "iterations": len(fit.history) - 1,
        "message": fit.message,
    }


def build_maps(cfg: BunnyConfig, hp: dict) -> tuple[dict[str, GPMap], OctoMapBaseline]:
    """Empty maps: ``{"gp_cell", "gp_block"?, "gp_cell_whole"?: GPMap}`` and OctoMap.

    ``gp_cell`` is ``GPMap(resolution, block_size, hyperparameters=hp)`` with every
    other setting at the library's default; the variants change one setting each.
    """
    gps = {"gp_cell": gp_map(cfg, hp)}
    if cfg.block_update:
        gps["gp_block"] = gp_map(cfg, hp, update="block")
    if cfg.whole_blocks:
        gps["gp_cell_whole"] = gp_map(cfg, hp, max_points_per_gp=None)
    return gps, OctoMapBaseline(cfg.resolution)


@dataclasses.dataclass
class MapRun:
    """The maps after all scans, with what was recorded on the way.

    Attributes
    ----------
    per_scan : list of dict
        Per scan: points, times of every map, occupancy scores, occupied-cell counts and
        uncertainty scores on the band cells, surface scores of every mesh.
    snapshots : list of dict
        Per scan, what the figures draw: OctoMap's occupied band cells (K, 3) and each
        GP map's occupied, low-variance cells with their variances ``((K, 3), (K,))``.
    probs : dict
        Occupancy (C,) of the band cells after the last scan, per map.
    meshes : dict
        Mesh of every map (and of the Poisson peer) after the last scan.
    poisson : dict
        The Poisson peer's settings and last time, or ``{"skipped": reason}``.
    """

    per_scan: list[dict]
    snapshots: list[dict]
    probs: dict[str, np.ndarray]
    meshes: dict[str, Mesh]
    poisson: dict


def insert_and_score(
    cfg: BunnyConfig,
    data: BunnyData,
    gps: dict[str, GPMap],
    om: OctoMapBaseline,
    threshold: float,
    say: Callable[[str], None],
) -> MapRun:
    """Insert the scans one by one into every map and score all maps after each scan.

    After each scan the Poisson peer meshes all the points inserted so far (the same
    points and origins the GP maps got). ``threshold`` (m²): GP cells with a larger
    variance are left out of the pictures and of the extra paper-threshold mesh.
    """
    band = data.band
    per_scan, snaps = [], []
    probs: dict[str, np.ndarray] = {}
    meshes: dict[str, Mesh] = {}
    poisson: dict = (
        {"depth": cfg.poisson_depth, "trimmed_quantile": cfg.poisson_trim}
        if cfg.poisson
        else {"skipped": "not asked for (poisson = False)"}
    )
    n = len(data.scans)
    for t, scan in enumerate(data.scans):
        rec: dict = {"scan": scan.name, "points": len(scan.points)}
        say(f"scan {t + 1}/{n} ({scan.name}): OctoMap")
        rec["octomap_seconds"] = om.update(scan.points, scan.origins)
        for name, m in gps.items():
            say(f"scan {t + 1}/{n} ({scan.name}): {name.replace('_', ' ')}")
            stats = m.update(scan.points, scan.origins).last_update_
            rec[name] = _gp_stats(stats, m.refresh())
        pmeshes = {}
        if "skipped" not in poisson:
            say(f"scan {t + 1}/{n} ({scan.name}): Open3D Poisson")
            pmeshes = _poisson(data.scans[: t + 1], poisson)
            if pmeshes:
                rec["poisson_seconds"] = poisson["seconds"]
        say(f"scan {t + 1}/{n} ({scan.name}): evaluation")
        probs = {"octomap": om.occupancy(band.xyz)}
        meshes = {"octomap": _octomap_mesh(band, probs["octomap"])}
        rec["uncertainty"] = {}
        for name, m in gps.items():
            probs[name] = m.occupancy(band.xyz)
            meshes[name] = m.mesh()
            rec["uncertainty"][name] = _uncertainty(m, band)
        meshes["gp_cell_paper_threshold"] = gps["gp_cell"].mesh(variance_threshold=threshold)
        meshes |= pmeshes
        rec["occupancy"] = {
            k: ev.occupancy_scores(p, band.occupied).as_dict() for k, p in probs.items()
        }
        rec["occupied_cells"] = {k: int(np.count_nonzero(p > 0.5)) for k, p in probs.items()}
        rec["surface"] = {
            k: _surface(mesh, data, cfg.mesh_samples, cfg.seed) for k, mesh in meshes.items()
        }
        per_scan.append(rec)
        snaps.append(_snapshot(gps, probs, band, threshold))
    return MapRun(per_scan, snaps, probs, meshes, poisson)


def _poisson(scans: list, record: dict) -> dict[str, Mesh]:
    """Poisson meshes of all points of ``scans``: ``{"poisson": untrimmed,
    "poisson_trimmed": trimmed}`` (the second only when ``record["trimmed_quantile"]``
    is above 0). Notes the times in ``record``; when Open3D is missing, notes why in
    ``record["skipped"]`` and returns ``{}``."""
    points = np.concatenate([s.points for s in scans])
    origins = np.concatenate([s.origins for s in scans])
    try:
        mesh, seconds = poisson_mesh(points, origins, depth=record["depth"])
    except MissingDependencyError as exc:
        record.clear()
        record["skipped"] = str(exc)
        return {}
    record.update(points=len(points), seconds=seconds)
    meshes = {"poisson": mesh}
    if (q := record["trimmed_quantile"]) > 0:
        meshes["poisson_trimmed"], record["trimmed_seconds"] = poisson_mesh(
            points, origins, depth=record["depth"], density_quantile=q
        )
    return meshes


def _uncertainty(m: GPMap, band: ev.BandCells) -> dict:
    """Interval coverage and NLPD of the map's posterior on the observed band cells."""
    mean, var = m.predict(band.xyz)
    return ev.uncertainty_scores(
        mean, var, band.sd, unknown_variance=m.unknown_variance()
    ).as_dict()


def _gp_stats(s: UpdateStats, posterior_seconds: float) -> dict:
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


def _octomap_mesh(band: ev.BandCells, p: np.ndarray) -> Mesh:
    """Marching cubes of OctoMap's occupied-cell indicator (p > 0.5) over the band cells.

    This is how a voxel map is usually meshed: each blob of occupied cells is wrapped
    half a cell out (free and unknown cells count as empty).
    """
    return marching_cubes_cells(band.resolution, band.ijk, (p > 0.5).astype(float), level=0.5)


def _surface(mesh: Mesh, data: BunnyData, n_samples: int, seed: int) -> dict:
    """Surface scores of ``mesh`` against the zippered mesh, with its face count."""
    s = ev.surface_scores(
        mesh.vertices, mesh.faces, data.vertices, data.faces, n_samples=n_samples, seed=seed
    )
    return s.as_dict() | {"faces": len(mesh.faces)}


def _snapshot(gps: dict[str, GPMap], probs: dict, band: ev.BandCells, threshold: float) -> dict:
    """What the figures need after one scan: occupied cells of each map."""
    snap: dict = {"octomap": band.xyz[probs["octomap"] > 0.5]}
    for name, m in gps.items():
        cells = m.cells()
        keep = (m.occupancy(cells.xyz) > 0.5) & (cells.var <= threshold)
        snap[name] = (cells.xyz[keep], cells.var[keep])
    return snap


def heldout_plsc(m: GPMap, band: ev.BandCells, seed: int) -> dict:
    """PLSC α, β fitted on a random half of the band cells (ground-truth labels, from
    the fixed default start), scored on the other half: the best this field allows."""
    rng = np.random.default_rng(seed)
    half = rng.random(len(band.xyz)) < 0.5
    mean, var = m.predict(band.xyz)
    a0, b0 = default_plsc(m.resolution)
    s0 = m.prior_variance  # the map's PLSC form: β scaled by the explained variance
    alpha, beta = fit_plsc(
        mean[half], var[half], band.occupied[half], alpha0=a0, beta0=b0, prior_var=s0
    )
    p = plsc(mean[~half], var[~half], alpha, beta, prior_var=s0)
    scores = ev.occupancy_scores(p, band.occupied[~half]).as_dict()
    return scores | {"alpha": alpha, "beta": beta, "fitted_on_cells": int(half.sum())}


def totals(per_scan: list[dict], gps: dict) -> dict:
    """Run times summed over the scans, per map, and each GP map's ratio to OctoMap."""
    tot = {"octomap_seconds": sum(r["octomap_seconds"] for r in per_scan)}
    for name in gps:
        for k in ("predict_seconds", "update_seconds", "seconds"):
            tot[f"{name}_{k}"] = sum(r[name][k] for r in per_scan)
        tot[f"{name}_over_octomap"] = tot[f"{name}_seconds"] / tot["octomap_seconds"]
    return tot
