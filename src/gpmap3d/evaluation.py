"""Evaluation against ground truth: occupancy scores and surface distances (DESIGN.md §5).

- **Signed distance** to a reference mesh, positive inside, signed by the generalised
  winding number (libigl), which stays correct for meshes with holes such as the
  zippered bunny.
- **Occupancy**: cells on the map lattice within a band of the true surface, labelled
  occupied when their signed distance is ≥ −resolution/2; ROC AUC and Brier score
  (threshold-free), accuracy and F1 with "occupied" meaning p > 0.5 (an unknown
  cell, p = 0.5, is not called occupied).
- **Surface**: area-weighted samples of both meshes, exact point-to-triangle distances
  to the other mesh; accuracy (predicted → reference), completeness (reference →
  predicted), their medians, Chamfer-L1 (the mean of the two means), and precision /
  recall / F-score at thresholds.
- **Uncertainty**: on the cells the map has observed (variance below its unknown
  threshold), the fraction of true signed distances inside the map's central predictive
  intervals (50%, 90%, 95%: an honest map holds about those fractions) and the negative
  log predictive density of the truth under N(mean, var). Where the truth is known
  only to lie in a range (e.g. a held-out hit seen from a larger cell's centre), bounds
  on the coverage.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ._validation import as_points, check_positive
from .exceptions import InputError, MissingDependencyError

__all__ = [
    "BandCells",
    "CoverageBounds",
    "OccupancyScores",
    "SurfaceScores",
    "UncertaintyScores",
    "band_cells",
    "coverage_bounds",
    "lattice_cells",
    "occupancy_scores",
    "point_mesh_distance",
    "roc_curve",
    "sample_surface",
    "signed_distance",
    "surface_scores",
    "uncertainty_scores",
]


def _igl():
    try:
        import igl
    except ImportError as exc:
        raise MissingDependencyError(
            "evaluation against meshes needs libigl: pip install 'gpmap3d[eval]'"
        ) from exc
    return igl


def _mesh_arrays(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    V = as_points(vertices, "vertices")
    F = np.ascontiguousarray(faces, dtype=np.int64)
    if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
        raise InputError(f"`faces` must have shape (F, 3) with F > 0, got {F.shape}")
    if F.min() < 0 or F.max() >= len(V):
        raise InputError("`faces` index vertices that do not exist")
    return V, F


def signed_distance(xyz, vertices, faces) -> np.ndarray:
    """Signed distance (M,) of points to a mesh, metres, positive inside.

    The sign comes from the fast generalised winding number (Barill et al. 2018), so
    small holes in the mesh do not flip it.
    """
    igl = _igl()
    P = as_points(xyz, "xyz")
    V, F = _mesh_arrays(vertices, faces)
    # Exact distances from the AABB tree. libigl's signed_distance with the fast winding
    # number approximates the distance too (0.2 mm errors 5 cm from a sphere, too much for
    # 2 mm cells), so only the sign comes from the winding number.
    sq, _, _ = igl.point_mesh_squared_distance(P, V, F)
    inside = igl.fast_winding_number(V, F, P) > 0.5
    return np.where(inside, 1.0, -1.0) * np.sqrt(sq)


def point_mesh_distance(xyz, vertices, faces) -> np.ndarray:
    """Unsigned distance (M,) from points to the nearest triangle, metres."""
    igl = _igl()
    V, F = _mesh_arrays(vertices, faces)
    sq, _, _ = igl.point_mesh_squared_distance(as_points(xyz, "xyz"), V, F)
    return np.sqrt(sq)


def lattice_cells(lo, hi, resolution: float) -> tuple[np.ndarray, np.ndarray]:
    """All cells of the map lattice whose centres lie in the box [lo, hi].

    Returns ``(ijk (C, 3) int64, xyz (C, 3) float64)`` with ``xyz = (ijk + 0.5) * resolution``.
    """
    res = check_positive(resolution, "resolution")
    a = np.ceil(np.asarray(lo, float) / res - 0.5).astype(np.int64)
    b = np.floor(np.asarray(hi, float) / res - 0.5).astype(np.int64)
    axes = [np.arange(a[k], b[k] + 1) for k in range(3)]
    ijk = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    return ijk, (ijk + 0.5) * res


@dataclasses.dataclass(frozen=True)
class BandCells:
    """Evaluation cells near a reference surface.

    Attributes
    ----------
    ijk : (C, 3) int64
    xyz : (C, 3) float64
        Cell centres.
    sd : (C,) float64
        Signed distance of each centre, positive inside.
    occupied : (C,) bool
        Ground-truth label, ``sd >= -resolution / 2``.
    resolution, band : float
    """

    ijk: np.ndarray
    xyz: np.ndarray
    sd: np.ndarray
    occupied: np.ndarray
    resolution: float
    band: float


def band_cells(vertices, faces, resolution: float, band: float = 0.01) -> BandCells:
    """Lattice cells whose centres lie within ``band`` metres of the reference surface."""
    V, F = _mesh_arrays(vertices, faces)
    band = check_positive(band, "band")
    ijk, xyz = lattice_cells(V.min(0) - band, V.max(0) + band, resolution)
    sd = signed_distance(xyz, V, F)
    keep = np.abs(sd) <= band
    return BandCells(ijk[keep], xyz[keep], sd[keep], sd[keep] >= -resolution / 2, resolution, band)


@dataclasses.dataclass(frozen=True)
class OccupancyScores:
    """Occupancy classification scores (p > 0.5 is "occupied" for accuracy and F1)."""

    auc: float
    accuracy: float
    f1: float
    brier: float
    n_cells: int
    n_occupied: int
    known_fraction: float

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def _labels(p, labels) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(p, dtype=np.float64)
    y = np.asarray(labels).astype(bool)
    if p.shape != y.shape or p.ndim != 1:
        raise InputError(f"`p` and `labels` must be 1-D of equal length, got {p.shape}, {y.shape}")
    if not np.all((p >= 0) & (p <= 1)):
        raise InputError("probabilities must lie in [0, 1]")
    return p, y


def occupancy_scores(p, labels) -> OccupancyScores:
    """ROC AUC, accuracy, F1 and Brier score of probabilities ``p`` (C,) against ``labels`` (C,)."""
    from sklearn.metrics import f1_score, roc_auc_score

    p, y = _labels(p, labels)
    if y.all() or not y.any():
        raise InputError("`labels` must contain both occupied and free cells")
    pred = p > 0.5
    return OccupancyScores(
        auc=float(roc_auc_score(y, p)),
        accuracy=float(np.mean(pred == y)),
        f1=float(f1_score(y, pred)),
        brier=float(np.mean((p - y) ** 2)),
        n_cells=len(y),
        n_occupied=int(y.sum()),
        known_fraction=float(np.mean(p != 0.5)),
    )


def roc_curve(p, labels) -> tuple[np.ndarray, np.ndarray]:
    """False- and true-positive rates (for plotting)."""
    from sklearn.metrics import roc_curve as _roc

    p, y = _labels(p, labels)
    fpr, tpr, _ = _roc(y, p)
    return fpr, tpr


@dataclasses.dataclass(frozen=True)
class SurfaceScores:
    """Distances between a predicted and a reference surface, metres.

    ``accuracy`` and ``accuracy_median`` are the mean and median distance from samples
    of the prediction to the reference, ``completeness`` and ``completeness_median``
    the same from the reference to the prediction. ``fscore``, ``precision`` and
    ``recall`` map each threshold (metres) to a value.
    """

    accuracy: float
    completeness: float
    accuracy_median: float
    completeness_median: float
    chamfer_l1: float
    precision: dict
    recall: dict
    fscore: dict
    n_samples: int

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        for k in ("precision", "recall", "fscore"):
            d[k] = {f"{t * 1e3:g}mm": v for t, v in d[k].items()}
        return d


def sample_surface(vertices, faces, n: int, seed: int = 0) -> np.ndarray:
    """``n`` points (n, 3) sampled uniformly by area on a mesh (seeded)."""
    V, F = _mesh_arrays(vertices, faces)
    rng = np.random.default_rng(seed)
    tri = V[F]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if area.sum() <= 0:
        raise InputError("the mesh has zero area")
    face = rng.choice(len(F), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[face]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def surface_scores(
    pred_vertices,
    pred_faces,
    ref_vertices,
    ref_faces,
    *,
    thresholds: tuple[float, ...] = (0.001, 0.002),
    n_samples: int = 100_000,
    seed: int = 0,
) -> SurfaceScores:
    """Accuracy, completeness, Chamfer-L1 and F-scores of a predicted mesh against a reference.

    An empty prediction scores infinite distances and zero F-scores.
    """
    ref_V, ref_F = _mesh_arrays(ref_vertices, ref_faces)
    if len(pred_faces) == 0:
        inf = float("inf")
        zero = {t: 0.0 for t in thresholds}
        return SurfaceScores(inf, inf, inf, inf, inf, zero, zero, zero, 0)
    pred_V, pred_F = _mesh_arrays(pred_vertices, pred_faces)
    d_pred = point_mesh_distance(sample_surface(pred_V, pred_F, n_samples, seed), ref_V, ref_F)
    d_ref = point_mesh_distance(sample_surface(ref_V, ref_F, n_samples, seed + 1), pred_V, pred_F)
    precision = {t: float(np.mean(d_pred < t)) for t in thresholds}
    recall = {t: float(np.mean(d_ref < t)) for t in thresholds}
    fscore = {
        t: (
            2 * precision[t] * recall[t] / (precision[t] + recall[t])
            if precision[t] + recall[t]
            else 0.0
        )
        for t in thresholds
    }
    acc, comp = float(d_pred.mean()), float(d_ref.mean())
    medians = float(np.median(d_pred)), float(np.median(d_ref))
    return SurfaceScores(
        acc, comp, *medians, 0.5 * (acc + comp), precision, recall, fscore, n_samples
    )


@dataclasses.dataclass(frozen=True)
class UncertaintyScores:
    """How honest a map's signed-distance posterior is, on the cells it has observed.

    Attributes
    ----------
    coverage50, coverage90, coverage95 : float
        Fraction of the true signed distances inside the central 50%, 90% and 95%
        predictive intervals ``mean ± z σ``. A calibrated posterior gives about 0.50,
        0.90 and 0.95; more means intervals too wide, less too narrow.
    nlpd : float
        Mean negative log predictive density of the truth under N(mean, var), nats,
        with the signed distance in metres (so it depends on the unit; lower is better).
    std_median : float
        Median predictive standard deviation σ, metres (the intervals' sharpness).
    error_median : float
        Median absolute error ``|mean - truth|``, metres.
    n_cells : int
        Observed cells scored.
    observed_fraction : float
        Of all the cells given, the fraction that are observed (variance below the
        unknown threshold).
    """

    coverage50: float
    coverage90: float
    coverage95: float
    nlpd: float
    std_median: float
    error_median: float
    n_cells: int
    observed_fraction: float

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def _interval_coverage(err: np.ndarray, std: np.ndarray, level: float) -> float:
    """Fraction of ``|err| <= z std`` with ``z`` the central ``level`` quantile of N(0, 1)."""
    from scipy.special import ndtri

    return float(np.mean(np.abs(err) <= ndtri(0.5 + level / 2) * std))


def uncertainty_scores(
    mean, var, sd, *, unknown_variance: float | None = None
) -> UncertaintyScores:
    """Interval coverage and NLPD of a signed-distance posterior against the truth.

    Parameters
    ----------
    mean, var : (C,) array_like
        The map's posterior mean (metres, positive inside) and variance (m²) of each
        cell, e.g. ``GPMap.predict(band.xyz)``.
    sd : (C,) array_like
        True signed distance of each cell, metres, positive inside (e.g. ``band.sd``).
    unknown_variance : float, optional
        Cells whose variance is not below this (m²) are unobserved and left out, e.g.
        ``GPMap.unknown_variance()``; None scores every cell.

    Returns
    -------
    UncertaintyScores
        With NaN scores and ``n_cells = 0`` when no cell is observed.
    """
    mean, var, sd = (np.asarray(a, dtype=np.float64) for a in (mean, var, sd))
    if mean.ndim != 1 or mean.shape != var.shape or mean.shape != sd.shape or not len(mean):
        raise InputError(
            f"`mean`, `var` and `sd` must be 1-D of equal, non-zero length, got "
            f"{mean.shape}, {var.shape}, {sd.shape}"
        )
    if not (np.isfinite(mean).all() and np.isfinite(sd).all() and np.isfinite(var).all()):
        raise InputError("`mean`, `var` and `sd` must be finite")
    if not np.all(var > 0):
        raise InputError("`var` must be positive")
    keep = np.ones(len(var), bool)
    if unknown_variance is not None:
        keep = var < check_positive(unknown_variance, "unknown_variance")
    n = int(keep.sum())
    if n == 0:
        nan = float("nan")
        return UncertaintyScores(nan, nan, nan, nan, nan, nan, 0, 0.0)
    err, v = sd[keep] - mean[keep], var[keep]
    std = np.sqrt(v)
    nlpd = float(np.mean(0.5 * np.log(2 * np.pi * v) + 0.5 * err**2 / v))
    return UncertaintyScores(
        coverage50=_interval_coverage(err, std, 0.50),
        coverage90=_interval_coverage(err, std, 0.90),
        coverage95=_interval_coverage(err, std, 0.95),
        nlpd=nlpd,
        std_median=float(np.median(std)),
        error_median=float(np.median(np.abs(err))),
        n_cells=n,
        observed_fraction=n / len(var),
    )


@dataclasses.dataclass(frozen=True)
class CoverageBounds:
    """Bounds on a central interval's coverage when each truth is known only to a range.

    Attributes
    ----------
    level : float
        The interval, e.g. 0.95 for ``mean ± 1.96 σ``.
    lower : float
        Fraction of observed cells whose interval holds the whole truth range: covered
        whatever the truth in the range is.
    upper : float
        Fraction whose interval meets the truth range: covered for some truth in it.
    n_cells : int
        Observed cells scored.
    observed_fraction : float
        Of all the cells given, the fraction that are observed.
    """

    level: float
    lower: float
    upper: float
    n_cells: int
    observed_fraction: float

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def coverage_bounds(
    mean, var, truth_lo, truth_hi, *, level: float = 0.95, unknown_variance: float | None = None
) -> CoverageBounds:
    """Bounds on the coverage of the central ``level`` interval, truths in ``[lo, hi]``.

    Parameters
    ----------
    mean, var : (C,) array_like
        Posterior mean (metres) and variance (m²) of each cell.
    truth_lo, truth_hi : (C,) array_like
        Each cell's true signed distance lies in ``[truth_lo, truth_hi]``, metres.
    level : float
        Probability of the central interval, in (0, 1).
    unknown_variance : float, optional
        Cells whose variance is not below this are left out (see
        :func:`uncertainty_scores`).

    Returns
    -------
    CoverageBounds
        NaN bounds and ``n_cells = 0`` when no cell is observed.
    """
    from scipy.special import ndtri

    mean, var, lo, hi = (np.asarray(a, dtype=np.float64) for a in (mean, var, truth_lo, truth_hi))
    if mean.ndim != 1 or not len(mean) or any(a.shape != mean.shape for a in (var, lo, hi)):
        raise InputError("`mean`, `var`, `truth_lo` and `truth_hi` must be 1-D of equal length")
    if not np.all(var > 0) or not np.all(lo <= hi):
        raise InputError("`var` must be positive and `truth_lo` <= `truth_hi`")
    if not 0.0 < level < 1.0:
        raise InputError(f"`level` must lie in (0, 1), got {level}")
    keep = np.ones(len(var), bool)
    if unknown_variance is not None:
        keep = var < check_positive(unknown_variance, "unknown_variance")
    n = int(keep.sum())
    if n == 0:
        return CoverageBounds(level, float("nan"), float("nan"), 0, 0.0)
    half = ndtri(0.5 + level / 2) * np.sqrt(var[keep])
    a, b = mean[keep] - half, mean[keep] + half
    lower = float(np.mean((a <= lo[keep]) & (hi[keep] <= b)))
    upper = float(np.mean((a <= hi[keep]) & (lo[keep] <= b)))
    return CoverageBounds(level, lower, upper, n, n / len(var))
