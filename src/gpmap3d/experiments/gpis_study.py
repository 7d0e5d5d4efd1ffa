"""The thesis's comparisons as commands: ``gpmap3d reconstruct`` and ``gpmap3d study``.

``reconstruct`` fits one GPIS and writes its mesh (PLY with a variance property), a
PNG of the mesh coloured by variance, the grid (mean, positive inside; variance;
occupancy p(inside)) as NPZ and a JSON summary with the distances to the reference
mesh when there is one and the fitted hyperparameters in the object's units.

``study`` answers the research questions of Gandler (2017), Sec. 1.2, on one object:
kernels (SE, Matérn 5/2, thin-plate), sparse vs full GP, the number of inducing
variables, robustness to noise and to incompleteness. It writes ``study.json``,
``study.md`` with the tables and the plots. Distances are in the object's units and
as a percentage of its bounding-box diagonal; F-scores use 1% and 2% of the diagonal.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .. import evaluation as ev
from .._machine import describe
from ..gpis import GPIS
from ..gpis.objects import ObjectData, add_noise, remove_side
from ..io import write_json, write_mesh_ply
from ..io._atomic import atomic_write
from ..types import Mesh
from .report import Report, fmt, machine_sentence

__all__ = ["StudyConfig", "evaluate", "run_study", "write_reconstruction"]


def evaluate(
    g: GPIS, mesh: Mesh, obj: ObjectData, *, n_samples: int = 30_000, seed: int = 0
) -> dict:
    """Fit statistics and, with a reference, surface distances (absolute and % of diagonal)."""
    out = {
        "fit_seconds": g.fit_seconds_,
        "hyperparameters": g.hyperparameters_,
        "iterations": len(g.history_) - 1,
        "bound_or_lml": g.history_[-1],
        "faces": len(mesh.faces),
        "mean_vertex_variance": float(np.mean(mesh.vertex_variance)) if len(mesh.faces) else None,
    }
    if obj.reference is not None:
        diag = obj.diagonal
        s = ev.surface_scores(
            mesh.vertices,
            mesh.faces,
            *obj.reference,
            thresholds=(0.01 * diag, 0.02 * diag),
            n_samples=n_samples,
            seed=seed,
        )
        out.update(
            {
                "accuracy": s.accuracy,
                "completeness": s.completeness,
                "chamfer_l1": s.chamfer_l1,
                "accuracy_pct": 100 * s.accuracy / diag,
                "completeness_pct": 100 * s.completeness / diag,
                "chamfer_pct": 100 * s.chamfer_l1 / diag,
                "fscore_1pct": s.fscore[0.01 * diag],
                "fscore_2pct": s.fscore[0.02 * diag],
            }
        )
    return out


def write_reconstruction(
    g: GPIS,
    obj: ObjectData,
    out: str | Path,
    *,
    resolution: float | None = None,
    pictures: bool = True,
    config: dict | None = None,
) -> dict:
    """Write mesh.ply, mesh.png, grid.npz and summary.json for one fitted GPIS."""
    from ..viz import plot_mesh

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    grid = g.grid(resolution)
    mesh = g.mesh(grid.resolution)
    mesh_seconds = time.perf_counter() - t0
    write_mesh_ply(out / "mesh.ply", mesh)
    with atomic_write(out / "grid.npz", suffix=".npz") as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(
            fh,
            xyz=grid.xyz,
            mean=grid.mean,
            variance=grid.var,
            occupancy=grid.occupancy,
            resolution=np.float64(grid.resolution),
            shape=np.asarray(grid.shape),
        )
    files = ["mesh.ply", "grid.npz"]
    if pictures and len(mesh.faces):
        plot_mesh(
            mesh, out / "mesh.png", title=f"{obj.name}: GPIS mesh coloured by vertex variance"
        )
        files.append("mesh.png")
    summary = {
        "object": obj.name,
        "points": len(obj.points),
        **evaluate(g, mesh, obj),
        "mesh_seconds": mesh_seconds,
        "resolution": grid.resolution,
        "files": [*files, "summary.json"],
    }
    if config:
        summary["config"] = config
    write_json(out / "summary.json", summary)
    return summary


@dataclasses.dataclass
class StudyConfig:
    """Settings of ``gpmap3d study`` (defaults: the thesis's comparisons).

    ``full_points``: the sparse-vs-full comparison uses a seeded subset of this many
    points for both models, because the exact GP costs O(n³) per iteration (with normal
    offsets, 2,000 points are 6,064 training inputs: minutes per fit on 2 cores).
    """

    kernels: tuple[str, ...] = ("se", "matern52", "thinplate")
    inducing: tuple[int, ...] = (25, 50, 100, 200, 400, 800)
    base_inducing: int = 300
    base_kernel: str = "matern52"
    noise_pct: tuple[float, ...] = (0.0, 0.5, 1.0, 2.0)
    removed_fraction: float = 0.3
    full_points: int = 700
    use_normals: bool = False
    seed: int = 0
    pictures: bool = True


def _fit(obj_points, normals, cfg: StudyConfig, **kw) -> tuple[GPIS, Mesh, float]:
    t0 = time.perf_counter()
    kw = {"kernel": cfg.base_kernel, "num_inducing": cfg.base_inducing, **kw}
    kw["num_inducing"] = min(kw["num_inducing"], len(obj_points))  # small or cut clouds
    g = GPIS(seed=cfg.seed, **kw)
    g.fit(obj_points, normals=normals)
    # The study scores the whole surface, the unobserved side of the incomplete cloud
    # included, so no cell is masked by its variance. (On the duck the default "auto"
    # threshold masks nothing either: the largest variance of a mesh cell is 0.78 of it
    # with 2% noise, 0.34 with 30% of the cloud removed.)
    mesh = g.mesh(variance_threshold=None)
    return g, mesh, time.perf_counter() - t0


def run_study(
    obj: ObjectData,
    out: str | Path,
    cfg: StudyConfig | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Run the comparisons on one object; write study.json, study.md and the plots."""
    import warnings

    from ..exceptions import ConvergenceWarning

    cfg = cfg or StudyConfig()
    say = progress or (lambda msg: None)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if obj.reference is None:
        raise ValueError("a study needs a reference mesh (give a mesh file or --reference)")
    t_all = time.perf_counter()
    normals = obj.normals if cfg.use_normals else None
    rows: dict[str, list] = {"kernels": [], "sparse_vs_full": [], "inducing": [], "noise": []}
    meshes = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)  # recorded per row instead
        for k in cfg.kernels:
            say(f"kernel {k}")
            g, mesh, sec = _fit(obj.points, normals, cfg, kernel=k)
            rows["kernels"].append(
                {"kernel": k, "seconds": sec, "converged": g.converged_, **evaluate(g, mesh, obj)}
            )
            meshes[f"kernel_{k}"] = mesh
        sub = np.random.default_rng(cfg.seed).permutation(len(obj.points))[: cfg.full_points]
        sub_normals = None if normals is None else normals[sub]
        for model in ("sgpr", "exact"):
            say(f"{model} GP on {len(sub)} points")
            g, mesh, sec = _fit(
                obj.points[sub],
                sub_normals,
                cfg,
                model=model,
                num_inducing=min(cfg.base_inducing, len(sub)),
            )
            rows["sparse_vs_full"].append(
                {
                    "model": model,
                    "points": len(sub),
                    "seconds": sec,
                    "converged": g.converged_,
                    "inducing": min(cfg.base_inducing, len(sub)) if model == "sgpr" else None,
                    **evaluate(g, mesh, obj),
                }
            )
        for m in cfg.inducing:
            if m > len(obj.points):
                continue
            say(f"{m} inducing points")
            g, mesh, sec = _fit(obj.points, normals, cfg, num_inducing=m)
            rows["inducing"].append(
                {"inducing": m, "seconds": sec, "converged": g.converged_, **evaluate(g, mesh, obj)}
            )
        for pct in cfg.noise_pct:
            say(f"noise {pct}% of the diagonal")
            noisy = add_noise(obj.points, pct / 100 * obj.diagonal, seed=cfg.seed)
            g, mesh, sec = _fit(noisy, normals, cfg)
            rows["noise"].append(
                {
                    "noise_pct": pct,
                    "seconds": sec,
                    "converged": g.converged_,
                    **evaluate(g, mesh, obj),
                }
            )
            meshes[f"noise_{pct}"] = mesh
        say("one side removed")
        keep = remove_side(obj.points, cfg.removed_fraction)
        axis = int(np.argmax(obj.points.max(axis=0) - obj.points.min(axis=0)))
        cut = float(obj.points[keep, axis].max())
        g, mesh, sec = _fit(obj.points[keep], None if normals is None else normals[keep], cfg)
        side = mesh.vertices[:, axis] > cut
        incomplete = {
            "removed_fraction": cfg.removed_fraction,
            "axis": "xyz"[axis],
            "cut": cut,
            "seconds": sec,
            **evaluate(g, mesh, obj),
            "variance_removed_side": float(np.median(mesh.vertex_variance[side])),
            "variance_observed_side": float(np.median(mesh.vertex_variance[~side])),
        }
        incomplete["variance_ratio"] = (
            incomplete["variance_removed_side"] / incomplete["variance_observed_side"]
        )
        meshes["incomplete"] = mesh
    results = {
        "object": obj.name,
        "points": len(obj.points),
        "diagonal": obj.diagonal,
        "config": dataclasses.asdict(cfg),
        "machine": describe(),
        **rows,
        "incomplete": incomplete,
        "seconds": time.perf_counter() - t_all,
    }
    if cfg.pictures:
        say("figures")
        results["figures"] = _figures(out, obj, rows, meshes, incomplete)
    _report(results).write(out, results, results_name="study.json", report_name="study.md")
    return results


def _figures(out: Path, obj: ObjectData, rows: dict, meshes: dict, incomplete: dict) -> dict:
    from ..viz import _pyplot, plot_mesh

    plt = _pyplot()
    figs = {}
    r = rows["inducing"]
    if r:
        m = [x["inducing"] for x in r]
        fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), dpi=110)
        axes[0].plot(m, [x["chamfer_pct"] for x in r], "o-", label="Chamfer-L1")
        axes[0].plot(m, [x["accuracy_pct"] for x in r], "s--", label="accuracy")
        axes[0].set_ylabel("% of the bounding-box diagonal")
        axes[0].legend()
        axes[1].plot(m, [x["mean_vertex_variance"] for x in r], "o-")
        axes[1].set_ylabel("mean vertex variance")
        axes[2].plot(m, [x["seconds"] for x in r], "o-")
        axes[2].set_ylabel("fit + mesh time (s)")
        for ax in axes:
            ax.set_xscale("log")
            ax.set_xticks(m)
            ax.set_xticklabels([str(v) for v in m])
            ax.minorticks_off()
            ax.set_xlabel("inducing variables")
            ax.grid(alpha=0.3)
        fig.suptitle(f"{obj.name}: number of inducing variables (SGPR)")
        with atomic_write(out / "fig_inducing.png", suffix=".png") as tmp:
            fig.savefig(tmp, bbox_inches="tight")
        plt.close(fig)
        figs["inducing"] = "fig_inducing.png"
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), dpi=110)
    k = rows["kernels"]
    axes[0].bar([x["kernel"] for x in k], [x["chamfer_pct"] for x in k])
    axes[0].set_ylabel("Chamfer-L1, % of diagonal")
    axes[0].set_title("kernels")
    nz = rows["noise"]
    axes[1].plot([x["noise_pct"] for x in nz], [x["chamfer_pct"] for x in nz], "o-")
    axes[1].set_xlabel("added noise, % of diagonal")
    axes[1].set_ylabel("Chamfer-L1, % of diagonal")
    axes[1].set_title("robustness to noise")
    for ax in axes:
        ax.grid(alpha=0.3)
    with atomic_write(out / "fig_kernels_noise.png", suffix=".png") as tmp:
        fig.savefig(tmp, bbox_inches="tight")
    plt.close(fig)
    figs["kernels_noise"] = "fig_kernels_noise.png"
    for key in ("kernel_matern52", "incomplete"):
        if key in meshes and len(meshes[key].faces):
            title = (
                "complete cloud"
                if key != "incomplete"
                else f"{incomplete['removed_fraction']:.0%} removed ({incomplete['axis']} > "
                f"{incomplete['cut']:.3g})"
            )
            plot_mesh(
                meshes[key],
                out / f"fig_mesh_{key}.png",
                title=f"{obj.name}, Matérn 5/2 SGPR, {title}: vertex variance",
            )
            figs[f"mesh_{key}"] = f"fig_mesh_{key}.png"
    return figs


_COLUMNS = [
    "Chamfer-L1 %",
    "accuracy %",
    "completeness %",
    "F@1%",
    "F@2%",
    "mean vertex var",
    "fit+mesh s",
]


def _cells(x: dict) -> list[str]:
    """The surface scores and time of one fit, as table cells."""
    pct = [fmt(x[k], ".2f") for k in ("chamfer_pct", "accuracy_pct", "completeness_pct")]
    return [
        *pct,
        fmt(x["fscore_1pct"]),
        fmt(x["fscore_2pct"]),
        fmt(x["mean_vertex_variance"], ".3g"),
        fmt(x["seconds"], ".1f"),
    ]


def _report(r: dict) -> Report:
    """The study's report (``study.md``), from the results ``r`` alone."""
    c, inc = r["config"], r["incomplete"]
    normals_src = "from the mesh" if c["use_normals"] else "estimated from the cloud"
    rep = Report(f"GPIS study: {r['object']}")
    rep.paragraph(
        f"{r['points']} points sampled from the mesh (seed {c['seed']}); bounding-box "
        f"diagonal {r['diagonal']:.4g}. Distances as % of the diagonal; F-scores at 1% and 2% "
        f"of it. Normals {normals_src}. "
        + machine_sentence(r["machine"], r["seconds"], what="Whole study")
    )
    rep.section(f"Kernels (SGPR, {c['base_inducing']} inducing)")
    rep.table(["kernel", *_COLUMNS], [[x["kernel"], *_cells(x)] for x in r["kernels"]])
    rep.section(
        f"Sparse vs full GP ({c['base_kernel']}; both on the same seeded subset "
        f"of {r['sparse_vs_full'][0]['points']} points)"
    )
    rep.table(
        ["model", *_COLUMNS],
        [
            [x["model"] + ("" if x["inducing"] is None else f" ({x['inducing']})"), *_cells(x)]
            for x in r["sparse_vs_full"]
        ],
    )
    rep.section("Number of inducing variables")
    rep.table(["inducing", *_COLUMNS], [[x["inducing"], *_cells(x)] for x in r["inducing"]])
    rep.section("Robustness to noise (Gaussian, per axis)")
    rep.table(
        ["noise % of diagonal", *_COLUMNS],
        [[f"{x['noise_pct']:g}", *_cells(x)] for x in r["noise"]],
    )
    rep.section("Robustness to incompleteness")
    rep.paragraph(
        f"The {inc['removed_fraction']:.0%} of the points with the largest {inc['axis']} "
        f"were removed. Chamfer-L1 {fmt(inc['chamfer_pct'], '.2f')}%, accuracy "
        f"{fmt(inc['accuracy_pct'], '.2f')}%, completeness {fmt(inc['completeness_pct'], '.2f')}% "
        f"of the diagonal. Median vertex variance on the removed side "
        f"{inc['variance_removed_side']:.3g} vs {inc['variance_observed_side']:.3g} on the "
        f"observed side ({inc['variance_ratio']:.1f}×)."
    )
    if "figures" in r:
        rep.figures(r["figures"])
    return rep
