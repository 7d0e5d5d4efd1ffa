"""``gpmap3d cluster``: objects → (GPIS) meshes → curvature features → distances → clusters.

Writes ``clusters.json`` of the form ``{"assignments": {"<file name>": <cluster id>},
"distances": [[...]], "files": [...]}`` plus scores against labels when given,
``report.md``, the affinity heat map and the spectral embedding.
"""

from __future__ import annotations

import csv
import dataclasses
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from ..exceptions import FileFormatError, InputError
from ..io._atomic import atomic_write
from ..shape.clustering import cluster_scores, spectral_clustering
from ..shape.curvature import principal_curvatures
from ..shape.distance import pairwise_distances
from .report import Report

__all__ = [
    "ClusterConfig",
    "benchmark_meshes",
    "cluster_meshes",
    "labels_for",
    "object_mesh",
    "read_labels",
]


@dataclasses.dataclass
class ClusterConfig:
    """Settings of the clustering pipeline."""

    n_clusters: int | None = None
    bandwidth: float | str = "median"
    max_features: int = 2000
    relative_radius: float = 0.025
    n_points: int = 1500
    num_inducing: int = 200
    seed: int = 0
    pictures: bool = True


def read_labels(path: str | Path) -> dict[str, str]:
    """``file,label`` rows (a header row is allowed): {file name or stem: label}."""
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"{path}: no such file")
    out = {}
    with open(path, newline="", encoding="utf-8") as fh:
        for lineno, row in enumerate(csv.reader(fh), 1):
            if not row or row[0].startswith("#"):
                continue
            if len(row) < 2:
                raise FileFormatError(f"{path}, line {lineno}: expected 'file,label'")
            if lineno == 1 and row[0].strip().lower() in ("file", "name", "object"):
                continue
            out[row[0].strip()] = row[1].strip()
    return out


def object_mesh(path: str | Path, *, as_mesh: bool, cfg: ClusterConfig):
    """The mesh of one object: the file itself, or a GPIS reconstruction of its points."""
    from ..gpis import GPIS
    from ..gpis.objects import load_object
    from ..io.mesh import read_mesh

    if as_mesh:
        return read_mesh(path)
    obj = load_object(path, n_points=cfg.n_points, seed=cfg.seed)
    g = GPIS(num_inducing=min(cfg.num_inducing, len(obj.points)), seed=cfg.seed).fit(obj.points)
    # The whole surface (curvatures need no holes): variance_threshold=None, not the
    # default "auto", which cuts 331 of the teddy's 46,328 faces at 1,500 points.
    v, f, _ = g.mesh(variance_threshold=None)
    return v, f


def benchmark_meshes(
    n_per_class: int,
    cfg: ClusterConfig,
    *,
    noise_pct: float = 0.5,
    progress: Callable[[str], None] | None = None,
) -> tuple[list[str], list[str], list[tuple[np.ndarray, np.ndarray]]]:
    """GPIS meshes of the generated benchmark (:func:`gpmap3d.datasets.shapes.benchmark_objects`).

    Each object's surface is sampled at ``cfg.n_points`` points, given isotropic Gaussian
    noise and reconstructed by a GPIS with ``cfg.num_inducing`` inducing variables.

    Parameters
    ----------
    n_per_class : int
        Objects per class (boxes, cylinders, ellipsoids): 3 × ``n_per_class`` in all.
    cfg : ClusterConfig
        ``n_points``, ``num_inducing`` and ``seed`` (shapes, samples, noise and GPIS).
    noise_pct : float
        Noise standard deviation, % of each object's bounding-box diagonal.
    progress : callable, optional
        Called with a short message before each object.

    Returns
    -------
    names : list of str
    labels : list of str
        The class of each object.
    meshes : list of ((V, 3) ndarray, (F, 3) ndarray)
        Vertices and faces, in the object's units.
    """
    import trimesh

    from ..datasets.shapes import benchmark_objects
    from ..gpis import GPIS
    from ..gpis.objects import add_noise

    say = progress or (lambda m: None)
    names, labels, meshes = [], [], []
    for name, cls, mesh in benchmark_objects(n_per_class, seed=cfg.seed):
        say(f"GPIS of {name}")
        pts, _ = trimesh.sample.sample_surface(mesh, cfg.n_points, seed=cfg.seed)
        std = noise_pct / 100 * float(np.linalg.norm(mesh.extents))
        pts = add_noise(pts, std, cfg.seed)
        g = GPIS(num_inducing=cfg.num_inducing, seed=cfg.seed).fit(pts)
        v, f, _ = g.mesh(variance_threshold=None)  # the whole surface, as object_mesh
        names.append(name)
        labels.append(cls)
        meshes.append((v, f))
    return names, labels, meshes


def cluster_meshes(
    names: Sequence[str],
    meshes: Sequence[tuple[np.ndarray, np.ndarray]],
    out: str | Path,
    cfg: ClusterConfig,
    *,
    labels: Sequence[str] | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Features, distances, clusters, scores and pictures for named meshes."""
    say = progress or (lambda m: None)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    feats = []
    for name, (v, f) in zip(names, meshes, strict=True):
        say(f"curvatures of {name}")
        feats.append(principal_curvatures(v, f, relative_radius=cfg.relative_radius).features)
    say("distances")
    D = pairwise_distances(
        feats, bandwidth=cfg.bandwidth, max_features=cfg.max_features, seed=cfg.seed
    )
    res = spectral_clustering(D, cfg.n_clusters, seed=cfg.seed)
    result = {
        "assignments": {n: int(c) for n, c in zip(names, res.labels, strict=True)},
        "distances": D.tolist(),
        "files": list(names),
        "n_clusters": res.n_clusters,
        "eigenvalues": res.eigenvalues.tolist(),
        "features_per_object": [len(f) for f in feats],
        "config": dataclasses.asdict(cfg),
    }
    if labels is not None:
        result["labels"] = dict(zip(names, labels, strict=True))
        result["scores"] = cluster_scores(labels, res.labels)
    if cfg.pictures:
        say("figures")
        result["figures"] = _figures(out, names, res, D, labels)
    result["seconds"] = time.perf_counter() - t0
    _report(result).write(out, result, results_name="clusters.json")
    return result


def _figures(out: Path, names, res, D, labels) -> dict:
    from ..viz import _pyplot

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(0.45 * len(names) + 3, 0.45 * len(names) + 2.5), dpi=110)
    im = ax.imshow(res.affinity, cmap="viridis")
    ax.set_xticks(range(len(names)), names, rotation=90, fontsize=7)
    ax.set_yticks(range(len(names)), names, fontsize=7)
    fig.colorbar(im, ax=ax, shrink=0.7, label="affinity exp(−d / median d)")
    ax.set_title("object affinity")
    with atomic_write(out / "fig_affinity.png", suffix=".png") as tmp:
        fig.savefig(tmp, bbox_inches="tight")
    plt.close(fig)
    E = res.embedding
    fig = plt.figure(figsize=(6.4, 5.6), dpi=110)
    three = E.shape[1] >= 3
    ax = fig.add_subplot(111, projection="3d" if three else None)
    cols = (
        E[:, :3] if three else (E[:, :2] if E.shape[1] >= 2 else np.c_[E[:, 0], np.zeros(len(E))])
    )
    markers = "osD^v<>pPX*"
    classes = sorted(set(labels)) if labels is not None else [None]
    for i, n in enumerate(names):
        mk = markers[classes.index(labels[i]) % len(markers)] if labels is not None else "o"
        ax.scatter(*cols[i], c=[plt.get_cmap("tab10")(res.labels[i] % 10)], marker=mk, s=60)
        ax.text(*cols[i], f" {n}", fontsize=7)
    ax.set_title(
        "spectral embedding (colour: cluster; marker: label)"
        if labels is not None
        else "spectral embedding (colour: cluster)"
    )
    with atomic_write(out / "fig_embedding.png", suffix=".png") as tmp:
        fig.savefig(tmp, bbox_inches="tight")
    plt.close(fig)
    return {"affinity": "fig_affinity.png", "embedding": "fig_embedding.png"}


def _report(r: dict) -> Report:
    """The clustering report (``report.md``), from the results ``r`` alone."""
    rep = Report("Object clustering")
    rep.paragraph(
        f"{len(r['files'])} objects, {r['n_clusters']} clusters (spectral clustering, "
        "Ng-Jordan-Weiss, on MMD distances between principal-curvature features)."
    )
    if "scores" in r:
        s = r["scores"]
        rep.paragraph(
            f"Against the labels: ARI {s['ari']:.3f}, NMI {s['nmi']:.3f}, purity {s['purity']:.3f}."
        )
    labels = r.get("labels", {})
    rep.table(
        ["object", "label", "cluster"],
        [[n, labels.get(n, "–"), r["assignments"][n]] for n in r["files"]],
    )
    rep.paragraph("Distances d_ij:")
    rep.table(
        ["", *r["files"]],
        [
            [n, *(f"{v:.3g}" for v in row)]
            for n, row in zip(r["files"], r["distances"], strict=True)
        ],
    )
    if "figures" in r:
        rep.figures(r["figures"])
    return rep


def labels_for(files: Sequence[str], table: dict[str, str]) -> list[str]:
    """The label of each file (by name, then by stem)."""
    out = []
    for f in files:
        p = Path(f)
        lab = table.get(p.name, table.get(p.stem))
        if lab is None:
            raise InputError(f"no label for {p.name} in the labels file")
        out.append(lab)
    return out
