"""The map's occupancy: PLSC on the fused field, calibrated from the scans by default.

:class:`MapOccupancy` is a base of :class:`~gpmap3d.GPMap` (which provides ``predict``,
``cells``, ``calibration``, ``resolution``, ``prior_variance`` and the PLSC state
``_plsc``, ``_auto_plsc``, ``_plsc_stale``); the formulas are in
:mod:`gpmap3d.occupancy`.
"""

from __future__ import annotations

import numpy as np

from ._validation import check_finite, check_positive
from .occupancy import default_plsc, fit_plsc, plsc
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
        self._plsc = (check_positive(value, "occupancy_alpha"), self._plsc_params()[1])
        self._auto_plsc = self._plsc_stale = False

    @property
    def occupancy_beta(self) -> float:
        """PLSC β; setting either parameter fixes both (no more self-calibration)."""
        return self._plsc_params()[1]

    @occupancy_beta.setter
    def occupancy_beta(self, value: float) -> None:
        self._plsc = (self._plsc_params()[0], check_finite(value, "occupancy_beta"))
        self._auto_plsc = self._plsc_stale = False

    def _plsc_params(self) -> tuple[float, float]:
        # Refit lazily: once per change of the map, at the first occupancy query.
        if self._plsc_stale and len(self.calibration.xyz):
            mean, var = self.predict(self.calibration.xyz)
            a0, b0 = default_plsc(self.resolution)
            self._plsc = self.calibration.fit(mean, var, a0, b0, self.prior_variance)
        self._plsc_stale = False
        return self._plsc

    def occupancy(self, xyz) -> np.ndarray:
        """Occupancy probability (M,) in [0, 1] of the cell containing each point (PLSC)."""
        mean, var = self.predict(xyz)
        return plsc(mean, var, *self._plsc_params(), prior_var=self.prior_variance)

    def known_cells(self) -> tuple[CellTable, np.ndarray]:
        """Predicted cells whose variance is below :meth:`unknown_variance`, and their
        occupancy. Cells above it carry too little information to call free or occupied,
        and exports leave them unknown."""
        c = self.cells()
        keep = c.var < self.unknown_variance()
        c = CellTable(c.xyz[keep], c.mean[keep], c.var[keep])
        return c, plsc(c.mean, c.var, *self._plsc_params(), prior_var=self.prior_variance)

    def fit_occupancy(self, xyz, labels) -> tuple[float, float]:
        """Fit the PLSC parameters α, β to labelled points (1 = occupied) by maximum
        likelihood (:func:`~gpmap3d.occupancy.fit_plsc`) and keep them fixed from now on;
        returns the new values."""
        mean, var = self.predict(xyz)
        alpha0, beta0 = self._plsc_params()
        self._plsc = fit_plsc(
            mean, var, labels, alpha0=alpha0, beta0=beta0, prior_var=self.prior_variance
        )
        self._auto_plsc = self._plsc_stale = False
        return self._plsc
