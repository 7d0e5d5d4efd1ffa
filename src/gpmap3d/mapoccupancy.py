"""The map's occupancy: PLSC on the fused field and the rays' free-space evidence,
calibrated from the scans by default.

:class:`MapOccupancy` is a base of :class:`~gpmap3d.GPMap` (which provides ``predict``,
``cells``, ``grid``, ``calibration``, ``evidence``, ``resolution``, ``prior_variance``,
``forgetting`` and the PLSC state ``_plsc`` (α, β, γ, η), ``_auto_plsc``,
``_plsc_stale``); the formulas are in :mod:`gpmap3d.occupancy` and
:mod:`gpmap3d.rayevidence`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ._validation import check_finite, check_positive
from .config import settings
from .occupancy import default_plsc, fit_occupancy_model, plsc
from .rayevidence import EvidenceTable
from .types import CellTable

__all__ = ["MapOccupancy"]


class MapOccupancy:
    """Occupancy probabilities of a :class:`~gpmap3d.GPMap` and their PLSC parameters."""

    @property
    def occupancy_alpha(self) -> float:
        """PLSC α (1/m): fixed, or fitted to the scans' own labels (see the constructor)."""
        return self._plsc_params()[0]

    @occupancy_alpha.setter
    def occupancy_alpha(self, value: float) -> None:
        self._plsc = (check_positive(value, "occupancy_alpha"), *self._plsc_params()[1:])
        self._auto_plsc = self._plsc_stale = False

    @property
    def occupancy_beta(self) -> float:
        """PLSC β; setting either parameter fixes both (no more self-calibration)."""
        return self._plsc_params()[1]

    @occupancy_beta.setter
    def occupancy_beta(self, value: float) -> None:
        alpha, _, *weights = self._plsc_params()
        self._plsc = (alpha, check_finite(value, "occupancy_beta"), *weights)
        self._auto_plsc = self._plsc_stale = False

    @property
    def occupancy_weights(self) -> tuple[float, float]:
        """Weights (γ, η) ≥ 0 of the rays' miss and hit counts in the occupancy
        (:func:`~gpmap3d.occupancy.plsc`): fitted with α, β, or 0 (the paper's PLSC) when
        those are fixed or ``ray_evidence=False``."""
        return self._plsc_params()[2:]

    def _plsc_params(self) -> tuple[float, float, float, float]:
        # Refit lazily: once per change of the map, at the first occupancy query.
        if self._plsc_stale and len(self.calibration.xyz):
            xyz = self.calibration.xyz
            mean, var = self.predict(xyz)
            a0, b0 = default_plsc(self.resolution)
            ev = None if self.evidence is None else self.evidence.read(xyz)
            self._plsc = self.calibration.fit(mean, var, a0, b0, self.prior_variance, ev)
        self._plsc_stale = False
        return self._plsc

    def _occupancy(self, xyz, mean, var) -> np.ndarray:
        alpha, beta, *weights = self._plsc_params()
        ev = None if self.evidence is None or not any(weights) else self.evidence.read(xyz)
        return plsc(
            mean, var, alpha, beta, prior_var=self.prior_variance, evidence=ev, weights=weights
        )

    def occupancy(self, xyz) -> np.ndarray:
        """Occupancy probability (M,) in [0, 1] of the cell containing each point: PLSC
        on the field, with the rays' miss and hit counts there
        (:func:`~gpmap3d.occupancy.plsc`)."""
        mean, var = self.predict(xyz)
        return self._occupancy(self._cell_centres(xyz), mean, var)

    def _cell_centres(self, xyz) -> np.ndarray:
        """Centres (M, 3) of the cells holding points ``xyz (M, 3)`` (the grid's indexing)."""
        ijk = self.grid.cells_of(np.asarray(xyz, dtype=np.float64).reshape(-1, 3))
        return (ijk + 0.5) * self.resolution

    def unknown_variance(self) -> float:
        """Variance above which a cell is unknown: ``unknown_variance_ratio`` × prior."""
        return settings.unknown_variance_ratio * self.prior_variance

    # ------------------------------------------------------------------ the scans' rays
    def _observer(self, scan) -> Callable[[], EvidenceTable | None]:
        """Check the scan's rays now (range and memory: their refusal comes before the
        blocks', whatever the threads do) and return :meth:`_observe` of the scan, to run
        beside its local GPs (:func:`gpmap3d.threads.beside`)."""
        plan = None if self.evidence is None else self.evidence.check(scan.points, scan.origins)
        return lambda: self._observe(scan, plan)

    def _observe(self, scan, plan=None) -> EvidenceTable | None:
        """Label a scan's cells for the calibration and count its rays (fused later by
        :meth:`_fuse_rays`, once the field update has succeeded); ``plan`` from
        :meth:`RayEvidence.check <gpmap3d.rayevidence.RayEvidence.check>`."""
        table = None
        if self.evidence is not None:
            table = self.evidence.scan_table(scan.points, scan.origins, plan)
        own = None if table is None else (lambda xyz: self.evidence.read(xyz, table))
        self.calibration.add(scan.points, scan.origins, own)
        return table

    def _snapshot_rays(self) -> tuple:
        ev = None if self.evidence is None else self.evidence.rng.bit_generator.state
        return self.calibration.snapshot(), ev

    def _restore_rays(self, snapshot: tuple) -> None:
        calib, ev = snapshot
        self.calibration.restore(*calib)
        if ev is not None:
            self.evidence.rng.bit_generator.state = ev

    def _fuse_rays(self, table: EvidenceTable | None) -> None:
        if table is not None:
            self.evidence.add(table, keep=1.0 - self.forgetting)
        self._plsc_stale = self._auto_plsc

    def known_cells(self) -> tuple[CellTable, np.ndarray]:
        """Predicted cells whose variance is below :meth:`unknown_variance`, and their
        occupancy. Cells above it carry too little information to call free or occupied,
        and exports leave them unknown."""
        c = self.cells()
        keep = c.var < self.unknown_variance()
        c = CellTable(c.xyz[keep], c.mean[keep], c.var[keep])
        return c, self._occupancy(c.xyz, c.mean, c.var)

    def fit_occupancy(self, xyz, labels) -> tuple[float, float]:
        """Fit the PLSC parameters α, β (and the ray-evidence weights γ, η, when the map
        keeps evidence) to labelled points (1 = occupied) by maximum likelihood
        (:func:`~gpmap3d.occupancy.fit_occupancy_model`) and keep them fixed from now
        on; returns the new α, β."""
        mean, var = self.predict(xyz)
        alpha0, beta0, *_ = self._plsc_params()
        centres = self._cell_centres(xyz)
        ev = None if self.evidence is None else self.evidence.read(centres)
        self._plsc = fit_occupancy_model(
            mean,
            var,
            labels,
            alpha0=alpha0,
            beta0=beta0,
            prior_var=self.prior_variance,
            evidence=ev,
        )
        self._auto_plsc = self._plsc_stale = False
        return self._plsc[:2]
