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
from ..shape.distance import pairwise_distances
from ..shape.features import DEFAULT_COMPRESSION, DEFAULT_RADIUS, compress, curvature_features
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
    """Settings of the clustering pipeline.

    ``num_inducing`` (default 300; at most the object's points; None: GPIS's own
    default ``min(1000, N // 3)``) is the GPIS's inducing count. At 200 the scanned red
    bowl's mesh (1,500 samples, 0.5 mm noise) had ghost blobs: vertex error 10.9 mm mean,
    48 mm at the 95th percentile, against 3.0 / 8.6 mm at 300 and 1.2 / 3.1 mm at 500.
    From 400 on, a single view with 1% noise becomes a thin shell hugging its points,
    which reads as seen on both sides: the realistic generated benchmark's tuning seed 1
    fell from ARI 1.0 to 0.51 (bare clouds, before the cameras were given). So 300,
    chosen on the tuning objects and seeds
    (``docs/clustering/README.md``).

    ``viewpoints``: the generated benchmark's partial views, and point cloud files with
    sensor origins, pass them to GPIS (:meth:`~gpmap3d.gpis.GPIS.fit`), as a robot's
    depth camera would; False fits the bare clouds.
    """

    n_clusters: int | None = None
    bandwidth: float | str = "median"
    max_features: int = 2000
    features: str = "quadric"
    relative_radius: float | None = None
    compression: float | None = DEFAULT_COMPRESSION
    n_points: int = 1500
    sample_noise: float = 0.0
    num_inducing: int | None = 300
    seed: int = 0
    pictures: bool = True
    viewpoints: bool = True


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
    """The mesh of one object: the file itself, or a GPIS reconstruction of its points
    (with the sensor origins a point cloud file gives, unless ``cfg.viewpoints`` is off)."""
    from ..gpis.objects import add_noise, load_object
    from ..io.mesh import read_mesh

    if as_mesh:
        return read_mesh(path)
    obj = load_object(path, n_points=cfg.n_points, seed=cfg.seed)
    eyes = obj.viewpoints if cfg.viewpoints else None
    return gpis_mesh(add_noise(obj.points, cfg.sample_noise, cfg.seed), cfg, eyes)


def benchmark_meshes(
    n_per_class: int,
    cfg: ClusterConfig,
    *,
    realistic: bool = False,
    as_mesh: bool = False,
    noise_pct: float = 0.5,
    progress: Callable[[str], None] | None = None,
) -> tuple[list[str], list[str], list[tuple[np.ndarray, np.ndarray]]]:
    """Meshes of the generated benchmark (:mod:`gpmap3d.datasets.shapes`).

    Parameters
    ----------
    n_per_class : int
        Objects per class (boxes, cylinders, ellipsoids): 3 × ``n_per_class`` in all.
    cfg : ClusterConfig
        ``n_points``, ``num_inducing`` and ``seed`` (shapes, samples, noise and GPIS).
    realistic : bool
        Scan each object under its own seeded condition
        (:func:`~gpmap3d.datasets.shapes.benchmark_scans`: 800-3,000 points, 0.25-1%
        noise, all round or one to three views; what ``gpmap3d cluster --benchmark``
        does); else ``cfg.n_points`` all-round samples with ``noise_pct`` noise (the
        original benchmark, the default here).
    as_mesh : bool
        No GPIS: each mesh itself at a random resolution (1k-20k faces) with noisy
        vertices (:func:`~gpmap3d.datasets.shapes.scan_mesh`).
    noise_pct : float
        Noise standard deviation of the non-realistic samples, % of the diagonal.
    progress : callable, optional
        Called with a short message before each object.

    Returns
    -------
    names : list of str
        Object names; with ``realistic``, the scan condition is appended.
    labels : list of str
        The class of each object.
    meshes : list of ((V, 3) ndarray, (F, 3) ndarray[, dict])
        Vertices and faces, in the object's units; GPIS meshes add the options of
        :func:`~gpmap3d.shape.features.curvature_features` they imply.
    """
    import trimesh

    from ..datasets.shapes import benchmark_objects, benchmark_scans, scan_mesh
    from ..gpis.objects import add_noise

    say = progress or (lambda m: None)
    names, labels, meshes = [], [], []
    if as_mesh:
        for i, (name, cls, mesh) in enumerate(benchmark_objects(n_per_class, seed=cfg.seed)):
            v, f = scan_mesh(mesh, seed=cfg.seed + i)
            names.append(f"{name}-{len(f)}f")
            labels.append(cls)
            meshes.append((v, f))
        return names, labels, meshes
    if realistic:
        scans = [
            (f"{n}-{c.label}", k, p, eyes)
            for n, k, p, c, eyes in benchmark_scans(n_per_class, cfg.seed)
        ]
    else:
        scans = []
        for name, cls, mesh in benchmark_objects(n_per_class, seed=cfg.seed):
            pts, _ = trimesh.sample.sample_surface(mesh, cfg.n_points, seed=cfg.seed)
            std = noise_pct / 100 * float(np.linalg.norm(mesh.extents))
            scans.append((name, cls, add_noise(pts, std, cfg.seed), None))
    for name, cls, pts, eyes in scans:
        say(f"GPIS of {name}")
        names.append(name)
        labels.append(cls)
        meshes.append(gpis_mesh(pts, cfg, eyes if cfg.viewpoints else None))
    return names, labels, meshes


def gpis_mesh(
    points: np.ndarray, cfg: ClusterConfig, viewpoints: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, dict]:
    """GPIS mesh (vertices, faces) of one object's points (and their sensor positions,
    if known), the whole surface, and the feature options it implies: which vertices
    were seen, and the scan's noise.

    The noise is the GPIS likelihood's (plane fits). A sensor-noise estimate on each
    point's own side of thin walls (quadric fits; red bowl 0.96 mm for 0.5 mm added,
    against 2.9 mm) was tried in its place: it kept the real scans at ARI 0.753 but took
    the six older meshes through GPIS from 0.444 to 0.074, so it was not kept
    (``docs/clustering/README.md``).
    """
    from ..gpis import GPIS
    from ..shape.features import seen_weights

    m = None if cfg.num_inducing is None else min(cfg.num_inducing, len(points))
    g = GPIS(num_inducing=m, seed=cfg.seed).fit(points, viewpoints=viewpoints)
    # The whole surface (curvatures need no holes): variance_threshold=None, not the
    # default "auto", which cuts 331 of the teddy's 46,328 faces at 1,500 points. The
    # default cell, not a thin wall's finer one: the features were chosen on it, and
    # partial views' flipped normals can read as thin walls (generated seed 4: 0.737 →
    # 0.542 with the finer cells, before the wall test's tolerance).
    v, f, var = g.mesh(g.default_resolution(), variance_threshold=None)
    noise = float(max(g.hyperparameters_["noise_std"].values()))
    return v, f, {"vertex_weights": seen_weights(var, g.surface_variance()), "noise_std": noise}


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
    for name, (v, f, *extra) in zip(names, meshes, strict=True):
        say(f"curvatures of {name}")
        k = curvature_features(
            v,
            f,
            method=cfg.features,
            relative_radius=cfg.relative_radius,
            n_points=cfg.max_features,
            seed=cfg.seed,
            **(extra[0] if extra else {}),  # a reconstruction's seen part and noise
        )
        feats.append(compress(k, cfg.compression))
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
    fig.colorbar(
        im, ax=ax, shrink=0.7, label="affinity exp(−d / √(s_i s_j)), s_i: 7th neighbour's d"
    )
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
        "Ng-Jordan-Weiss with local affinity scales, on MMD distances between "
        "principal-curvature features: "
        f"{_feature_words(r['config'])})."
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


def _feature_words(cfg: dict) -> str:
    rr = cfg.get("relative_radius")
    if cfg.get("features", "quadric") == "vertex":
        words = f"libigl per vertex, radius {0.025 if rr is None else rr:g} × diagonal"
    else:
        words = f"quadric fits in a ball of {DEFAULT_RADIUS if rr is None else rr:g} × diagonal"
    c = cfg.get("compression")
    return words + (f", kernel on arcsinh(k / {c:g})" if c else ", kernel on k")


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
