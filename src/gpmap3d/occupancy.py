"""Occupancy probabilities by Probabilistic Least Squares Classification (Platt 2000).

Kim & Kim 2014, Eq. 23: ``p(occupied) = Φ((α μ + β) / sqrt(1 + α² σ²))``.

Maps scale β by the share of the prior variance that the data explain,
``w = 1 − σ²/σ0²`` (``prior_var=σ0²``): a cell never observed (μ = 0, σ² = σ0²) then
keeps p = 0.5 exactly, whatever β, while observed cells (w ≈ 1) get the usual PLSC.
The map fits α, β itself (:class:`SelfCalibration`) to cells its scans label.
"""

from __future__ import annotations

import numpy as np
import scipy.optimize
import scipy.special

from ._validation import check_positive
from .exceptions import InputError

__all__ = ["SelfCalibration", "default_plsc", "fit_plsc", "plsc", "ray_samples"]


def _z(mean, var, alpha, beta, prior_var):
    mean, var = np.asarray(mean, dtype=np.float64), np.asarray(var, dtype=np.float64)
    shift = beta if prior_var is None else beta * np.clip(1.0 - var / prior_var, 0.0, 1.0)
    return (alpha * mean + shift) / np.sqrt(1.0 + alpha**2 * var)


def plsc(
    mean: np.ndarray,
    var: np.ndarray,
    alpha: float,
    beta: float,
    *,
    prior_var: float | None = None,
) -> np.ndarray:
    """Occupancy probability of cells with posterior ``mean`` and ``var`` (same shape).

    With ``prior_var`` (σ0², m²), β is scaled by ``1 − var/σ0²`` (see the module notes).
    """
    return scipy.special.ndtr(_z(mean, var, alpha, beta, prior_var))


def default_plsc(resolution: float) -> tuple[float, float]:
    """Defaults ``α = 10 / resolution``, ``β = 0``.

    With β = 0, p = 0.5 exactly on the zero level set and at the prior (mean 0), so an
    unknown cell is never called occupied (p > 0.5); for a cell with σ ≫ resolution/10
    it is ≈ Φ(μ/σ), the posterior probability that the cell centre is inside. Fit α and
    β to labelled points (:func:`fit_plsc`) to match another labelling convention.
    """
    return 10.0 / resolution, 0.0


def fit_plsc(
    mean: np.ndarray,
    var: np.ndarray,
    labels: np.ndarray,
    *,
    alpha0: float,
    beta0: float,
    prior_var: float | None = None,
) -> tuple[float, float]:
    """Fit α > 0 and β by maximum likelihood of binary labels.

    Parameters
    ----------
    mean, var : (M,) arrays
        Posterior at the labelled points.
    labels : (M,) array of bool or {0, 1}
        1 / True for occupied.
    alpha0, beta0 : float
        Starting values.
    prior_var : float, optional
        σ0², as in :func:`plsc`.

    Returns
    -------
    alpha, beta : float

    Raises
    ------
    InputError
        Mismatched lengths, non-binary labels, or a single class.
    """
    mean = np.asarray(mean, dtype=np.float64)
    var = np.asarray(var, dtype=np.float64)
    lab = np.asarray(labels)
    if lab.shape != mean.shape:
        raise InputError(f"`labels` must have shape {mean.shape}, got {lab.shape}")
    if lab.dtype != bool and not np.isin(lab, (0, 1)).all():
        raise InputError("`labels` must be booleans or 0/1 (1 = occupied)")
    lab = lab.astype(bool)
    if lab.all() or not lab.any():
        raise InputError("`labels` must contain both occupied and free points")
    check_positive(alpha0, "alpha0")

    # Optimise log(α / α0) (positivity, and a well-scaled start) and β.
    def nll(params: np.ndarray) -> float:
        z = _z(mean, var, alpha0 * np.exp(params[0]), params[1], prior_var)
        return -(scipy.special.log_ndtr(z[lab]).sum() + scipy.special.log_ndtr(-z[~lab]).sum())

    res = scipy.optimize.minimize(nll, np.array([0.0, beta0]), method="L-BFGS-B")
    return float(alpha0 * np.exp(res.x[0])), float(res.x[1])


def ray_samples(
    points: np.ndarray,
    origins: np.ndarray,
    resolution: float,
    n: int,
    rng: np.random.Generator,
    *,
    depth: float = 5.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Cells that a scan itself labels, for calibrating PLSC without user labels.

    A ray from its sensor origin to its hit crosses free space, and the space just
    behind the hit is occupied. For ``n`` hits drawn at random, one free and one
    occupied point are placed on the ray at ``t`` metres from the hit (``t < 0``
    towards the sensor): free at ``t ~ U(−depth, −1)`` cells, occupied at
    ``t ~ U(0, 1)`` cells (shallow, so that thin walls stay right). Each point is then
    moved to the centre of its cell and labelled as the evaluation labels cells:
    occupied when the centre lies at most half a cell in front of the hit along the ray.

    Parameters
    ----------
    points, origins : (N, 3) float arrays
        Hits and their sensor origins, metres.
    resolution : float
        Cell edge, metres.
    n : int
        Hits to sample (all of them if the scan has fewer).
    rng : numpy.random.Generator
    depth : float
        Deepest free sample in front of a hit, cells. Free space far from any surface is
        easy to call; the calibration that matters is near the surface.

    Returns
    -------
    xyz : (M, 3) float64
        Cell centres, metres (M = 2 min(n, N)).
    occupied : (M,) bool
    """
    idx = rng.choice(len(points), size=min(n, len(points)), replace=False)
    hit, org = points[idx], origins[idx]
    ray = hit - org
    rng_len = np.linalg.norm(ray, axis=1, keepdims=True)
    u = ray / rng_len
    # Free samples never reach behind the sensor.
    t_free = -np.minimum(rng.uniform(1.0, depth, len(idx)) * resolution, 0.9 * rng_len[:, 0])
    t_occ = rng.uniform(0.0, 1.0, len(idx)) * resolution
    t = np.concatenate([t_free, t_occ])
    hit2, u2 = np.concatenate([hit, hit]), np.concatenate([u, u])
    centre = (np.floor((hit2 + t[:, None] * u2) / resolution) + 0.5) * resolution
    along = np.einsum("ij,ij->i", centre - hit2, u2)
    return centre, along >= -0.5 * resolution


class SelfCalibration:
    """PLSC α, β fitted to the cells the scans label themselves (:func:`ray_samples`).

    Every scan adds labelled cells to a bounded reservoir (uniform over all scans so
    far, Vitter's algorithm R); :meth:`fit` refits α, β by maximum likelihood on the
    map's current posterior at those cells. No user labels, no per-dataset constant.

    Parameters
    ----------
    resolution : float
        Cell edge, metres.
    capacity : int
        Reservoir size (labelled cells kept).
    per_scan : int
        Hits sampled from each scan (each gives a free and an occupied cell).
    seed : int
    """

    def __init__(
        self, resolution: float, *, capacity: int = 20_000, per_scan: int = 2_000, seed: int = 0
    ):
        self.resolution = float(resolution)
        self.capacity = int(capacity)
        self.per_scan = int(per_scan)
        self.rng = np.random.default_rng([int(seed), 12])
        self.xyz = np.zeros((0, 3))
        self.occupied = np.zeros(0, dtype=bool)
        self.n_seen = 0

    def add(self, points: np.ndarray, origins: np.ndarray) -> None:
        """Add the labelled cells of one scan ``points (N, 3)``, ``origins (N, 3)``."""
        xyz, lab = ray_samples(points, origins, self.resolution, self.per_scan, self.rng)
        free = self.capacity - len(self.xyz)
        head = min(free, len(xyz))
        self.xyz = np.concatenate([self.xyz, xyz[:head]])
        self.occupied = np.concatenate([self.occupied, lab[:head]])
        # Algorithm R for the rest: item number k (0-based, over all items ever seen)
        # replaces a random slot with probability capacity / (k + 1).
        k = self.n_seen + head + np.arange(len(xyz) - head)
        slot = (self.rng.random(len(k)) * (k + 1)).astype(np.int64)
        take = slot < self.capacity
        self.xyz[slot[take]] = xyz[head:][take]
        self.occupied[slot[take]] = lab[head:][take]
        self.n_seen += len(xyz)

    def fit(
        self, mean: np.ndarray, var: np.ndarray, alpha0: float, beta0: float, prior_var: float
    ) -> tuple[float, float]:
        """α, β by maximum likelihood (:func:`fit_plsc`) given the posterior ``mean``,
        ``var`` (M,) at :attr:`xyz` and the prior variance ``prior_var`` (m²);
        ``(alpha0, beta0)`` when the reservoir lacks either class."""
        if self.occupied.all() or not self.occupied.any():
            return alpha0, beta0
        return fit_plsc(mean, var, self.occupied, alpha0=alpha0, beta0=beta0, prior_var=prior_var)

    def header(self) -> dict:
        """JSON-serialisable counters and generator state (for map files)."""
        return {
            "n_seen": int(self.n_seen),
            "n_samples": len(self.xyz),
            "rng_state": self.rng.bit_generator.state,
        }

    def merge(self, other: SelfCalibration) -> None:
        """Pool ``other``'s reservoir into this one: a sample of both maps' labelled cells
        in proportion to how many each has seen (each kept item stands for
        ``n_seen / len`` items of its own reservoir)."""
        xyz = np.concatenate([self.xyz, other.xyz])
        occupied = np.concatenate([self.occupied, other.occupied])
        if len(xyz) > self.capacity:
            w = np.concatenate(
                [np.full(len(r.xyz), r.n_seen / max(len(r.xyz), 1)) for r in (self, other)]
            )
            keep = np.sort(self.rng.choice(len(xyz), self.capacity, replace=False, p=w / w.sum()))
            xyz, occupied = xyz[keep], occupied[keep]
        self.xyz, self.occupied = xyz, occupied
        self.n_seen += other.n_seen

    def snapshot(self) -> tuple[dict, np.ndarray, np.ndarray]:
        """The state as :meth:`restore` takes it (copies), to undo an :meth:`add`."""
        return self.header(), self.xyz.copy(), self.occupied.copy()

    def restore(self, header: dict, xyz: np.ndarray, occupied: np.ndarray) -> None:
        """Set the state written as :meth:`header` and the arrays ``xyz``, ``occupied``."""
        self.n_seen = int(header["n_seen"])
        self.rng.bit_generator.state = header["rng_state"]
        self.xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        self.occupied = np.asarray(occupied) > 0.5
