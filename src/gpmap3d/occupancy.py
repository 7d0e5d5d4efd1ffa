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

__all__ = [
    "SelfCalibration",
    "default_plsc",
    "fit_occupancy_model",
    "fit_plsc",
    "plsc",
    "ray_samples",
]


def _z(mean, var, alpha, beta, prior_var, evidence=None, weights=(0.0, 0.0)):
    mean, var = np.asarray(mean, dtype=np.float64), np.asarray(var, dtype=np.float64)
    shift = beta if prior_var is None else beta * np.clip(1.0 - var / prior_var, 0.0, 1.0)
    z = (alpha * mean + shift) / np.sqrt(1.0 + alpha**2 * var)
    if evidence is not None and (weights[0] or weights[1]):
        ev = np.log1p(np.maximum(np.asarray(evidence, dtype=np.float64), 0.0))
        z = z - weights[0] * ev[:, 0] + weights[1] * ev[:, 1]
    return z


def plsc(
    mean: np.ndarray,
    var: np.ndarray,
    alpha: float,
    beta: float,
    *,
    prior_var: float | None = None,
    evidence: np.ndarray | None = None,
    weights: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """Occupancy probability of cells with posterior ``mean`` and ``var`` (M,).

    With ``prior_var`` (σ0², m²), β is scaled by ``1 − var/σ0²`` (see the module notes).
    With ``evidence`` (M, 2), the rays' miss and hit counts at the cells
    (:class:`~gpmap3d.rayevidence.RayEvidence`), and ``weights`` (γ, η) ≥ 0, the probit
    argument gains ``− γ log(1 + miss) + η log(1 + hit)``: a cell rays crossed is less
    likely occupied, one they ended in more. A cell with neither keeps the plain PLSC.
    """
    return scipy.special.ndtr(_z(mean, var, alpha, beta, prior_var, evidence, weights))


def default_plsc(resolution: float) -> tuple[float, float]:
    """Defaults ``α = 10 / resolution``, ``β = 0``.

    With β = 0, p = 0.5 exactly on the zero level set and at the prior (mean 0), so an
    unknown cell is never called occupied (p > 0.5); for a cell with σ ≫ resolution/10
    it is ≈ Φ(μ/σ), the posterior probability that the cell centre is inside. Fit α and
    β to labelled points (:func:`fit_plsc`) to match another labelling convention.
    """
    return 10.0 / resolution, 0.0


def fit_plsc(mean: np.ndarray, var: np.ndarray, labels: np.ndarray, **start) -> tuple[float, float]:
    """Fit α > 0 and β by maximum likelihood of binary labels: :func:`fit_occupancy_model`
    without ray evidence (``start``: ``alpha0``, ``beta0`` and optionally ``prior_var``);
    returns ``(α, β)``."""
    return fit_occupancy_model(mean, var, labels, **start)[:2]


def fit_occupancy_model(
    mean: np.ndarray,
    var: np.ndarray,
    labels: np.ndarray,
    *,
    alpha0: float,
    beta0: float,
    prior_var: float | None = None,
    evidence: np.ndarray | None = None,
) -> tuple[float, float, float, float]:
    """Fit PLSC α > 0, β and the ray-evidence weights γ, η ≥ 0 of :func:`plsc` by
    maximum likelihood of binary labels.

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
    evidence : (M, 2) array, optional
        The rays' miss and hit counts at the points; None: γ = η = 0 (plain PLSC).

    Returns
    -------
    alpha, beta, gamma, eta : float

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
    n_w = 0 if evidence is None else 2

    # Optimise log(α / α0) (positivity, and a well-scaled start), β, and γ, η ≥ 0.
    def nll(params: np.ndarray) -> float:
        w = (params[2], params[3]) if n_w else (0.0, 0.0)
        z = _z(mean, var, alpha0 * np.exp(params[0]), params[1], prior_var, evidence, w)
        return -(scipy.special.log_ndtr(z[lab]).sum() + scipy.special.log_ndtr(-z[~lab]).sum())

    start = np.array([0.0, beta0] + [0.1] * n_w)
    bounds = [(None, None), (None, None)] + [(0.0, None)] * n_w
    res = scipy.optimize.minimize(nll, start, method="L-BFGS-B", bounds=bounds)
    w = (float(res.x[2]), float(res.x[3])) if n_w else (0.0, 0.0)
    return float(alpha0 * np.exp(res.x[0])), float(res.x[1]), *w


def ray_samples(
    points: np.ndarray,
    origins: np.ndarray,
    resolution: float,
    n: int,
    rng: np.random.Generator,
    *,
    depth: float = 5.0,
    far: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Cells that a scan itself labels, for calibrating PLSC without user labels.

    A ray from its sensor origin to its hit crosses free space, and the space just
    behind the hit is occupied. For ``n`` hits drawn at random, one free and one
    occupied point are placed on the ray at ``t`` metres from the hit (``t < 0``
    towards the sensor): free at ``t ~ U(−depth, −1)`` cells, occupied at
    ``t ~ U(0, 1)`` cells (shallow, so that thin walls stay right); and (``far``) for
    half of them a second free point anywhere on the ray, up to two cells before the hit (the
    free space far from walls, which the rays' evidence, not the field, calls). Each
    point is then moved to the centre of its cell and labelled as the evaluation labels
    cells: occupied when the centre lies at most half a cell in front of the hit along
    the ray.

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
        Deepest near free sample in front of a hit, cells.
    far : bool
        Add the far free samples (False: the field's own labels, as the choice of the
        gradient scale uses).

    Returns
    -------
    xyz : (M, 3) float64
        Cell centres, metres (M = 2 n' + n' // 2, n' = min(n, N); 2 n' without ``far``).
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
    far = np.arange(len(idx) // 2 if far else 0)
    reach = np.maximum(rng_len[far, 0] - 2.0 * resolution, 0.0)
    t_far = -rng_len[far, 0] + rng.uniform(0.0, 1.0, len(far)) * reach
    t = np.concatenate([t_free, t_occ, t_far])
    hit2, u2 = np.concatenate([hit, hit, hit[far]]), np.concatenate([u, u, u[far]])
    centre = (np.floor((hit2 + t[:, None] * u2) / resolution) + 0.5) * resolution
    along = np.einsum("ij,ij->i", centre - hit2, u2)
    return centre, along >= -0.5 * resolution


class SelfCalibration:
    """PLSC α, β and the ray-evidence weights γ, η fitted to the cells the scans label
    themselves (:func:`ray_samples`).

    Every scan adds labelled cells to a bounded reservoir (uniform over all scans so
    far, Vitter's algorithm R), each with the ray evidence its own scan gave it; :meth:`fit`
    refits by maximum likelihood on the map's current posterior and evidence at those
    cells, less that own share: a scan's cells are judged by the other scans' rays, as
    new places are (the rays that label a free cell crossed it). No user labels, no
    per-dataset constant.

    Parameters
    ----------
    resolution : float
        Cell edge, metres.
    capacity : int
        Reservoir size (labelled cells kept).
    per_scan : int
        Hits sampled from each scan (each gives a free and an occupied cell, half of them
        a second free cell).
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
        self.own = np.zeros((0, 2))
        self.n_seen = 0

    def add(self, points: np.ndarray, origins: np.ndarray, own=None) -> None:
        """Add the labelled cells of one scan ``points (N, 3)``, ``origins (N, 3)``;
        ``own(xyz) -> (M, 2)`` gives the scan's own ray evidence there (None: zero)."""
        xyz, lab = ray_samples(points, origins, self.resolution, self.per_scan, self.rng)
        mine = np.zeros((len(xyz), 2)) if own is None else np.asarray(own(xyz), np.float64)
        free = self.capacity - len(self.xyz)
        head = min(free, len(xyz))
        self.xyz = np.concatenate([self.xyz, xyz[:head]])
        self.occupied = np.concatenate([self.occupied, lab[:head]])
        self.own = np.concatenate([self.own, mine[:head]])
        # Algorithm R for the rest: item number k (0-based, over all items ever seen)
        # replaces a random slot with probability capacity / (k + 1).
        k = self.n_seen + head + np.arange(len(xyz) - head)
        slot = (self.rng.random(len(k)) * (k + 1)).astype(np.int64)
        take = slot < self.capacity
        self.xyz[slot[take]] = xyz[head:][take]
        self.occupied[slot[take]] = lab[head:][take]
        self.own[slot[take]] = mine[head:][take]
        self.n_seen += len(xyz)

    def fit(
        self,
        mean: np.ndarray,
        var: np.ndarray,
        alpha0: float,
        beta0: float,
        prior_var: float,
        evidence: np.ndarray | None = None,
    ) -> tuple[float, float, float, float]:
        """α, β, γ, η by maximum likelihood (:func:`fit_occupancy_model`) given the
        posterior ``mean``, ``var`` (M,) and the map's ray ``evidence`` (M, 2) (None:
        plain PLSC, γ = η = 0) at :attr:`xyz`, and the prior variance ``prior_var``
        (m²); the defaults ``(alpha0, beta0, 0, 0)`` when the reservoir lacks a class."""
        if self.occupied.all() or not self.occupied.any():
            return alpha0, beta0, 0.0, 0.0
        others = None if evidence is None else np.maximum(evidence - self.own, 0.0)
        return fit_occupancy_model(
            mean,
            var,
            self.occupied,
            alpha0=alpha0,
            beta0=beta0,
            prior_var=prior_var,
            evidence=others,
        )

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
        own = np.concatenate([self.own, other.own])
        if len(xyz) > self.capacity:
            w = np.concatenate(
                [np.full(len(r.xyz), r.n_seen / max(len(r.xyz), 1)) for r in (self, other)]
            )
            keep = np.sort(self.rng.choice(len(xyz), self.capacity, replace=False, p=w / w.sum()))
            xyz, occupied, own = xyz[keep], occupied[keep], own[keep]
        self.xyz, self.occupied, self.own = xyz, occupied, own
        self.n_seen += other.n_seen

    def snapshot(self) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray]:
        """The state as :meth:`restore` takes it (copies), to undo an :meth:`add`."""
        return self.header(), self.xyz.copy(), self.occupied.copy(), self.own.copy()

    def restore(
        self, header: dict, xyz: np.ndarray, occupied: np.ndarray, own: np.ndarray | None = None
    ) -> None:
        """Set the state written as :meth:`header` and the arrays ``xyz``, ``occupied``
        and ``own`` (None: zero, as in files written before the ray evidence)."""
        self.n_seen = int(header["n_seen"])
        self.rng.bit_generator.state = header["rng_state"]
        self.xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        self.occupied = np.asarray(occupied) > 0.5
        own = np.zeros((len(self.xyz), 2)) if own is None else np.asarray(own, np.float64)
        if own.shape != (len(self.xyz), 2) or (own.size and own.min() < 0):
            raise ValueError("calibration own evidence must be (n, 2) and not negative")
        self.own = own
