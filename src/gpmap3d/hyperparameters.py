"""The four hyperparameters shared by all local GPs of a map (Kim & Kim 2014, Sec. 4.3).

``sigma_f`` (signal standard deviation), ``ell_m`` (Matérn / squared-exponential
length-scale, metres), ``ell_s`` (support radius of the compact kernel, metres) and
``noise_std`` (observation noise standard deviation, metres). Kernels take them at call
time as a mapping of scalar tensors (:meth:`Hyperparameters.tensors`); see
:mod:`gpmap3d.kernels`, which re-exports both names.

The class defaults are the paper's bunny values, for its grid (:data:`PAPER_GRID`: 2 mm
cells, 2 cm blocks, a 1 mm gap); :meth:`Hyperparameters.for_grid` scales them to another
grid.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import torch

from ._validation import check_finite, check_positive
from .exceptions import InputError

__all__ = ["HYPERPARAMETER_NAMES", "PAPER_GRID", "Hyperparameters"]

HYPERPARAMETER_NAMES = ("sigma_f", "ell_m", "ell_s", "noise_std")

#: The grid the paper's bunny hyperparameters belong to (Kim & Kim 2014, Sec. 7.2):
#: cell edge, block edge and virtual-point gap, metres.
PAPER_GRID = {"resolution": 0.002, "block_size": 0.02, "gap": 0.001}


@dataclasses.dataclass(frozen=True)
class Hyperparameters:
    """The four hyperparameters shared by all local GPs of a map.

    The defaults are the values trained on the Stanford Bunny in Kim & Kim (2014), Sec. 7.2.

    Attributes
    ----------
    sigma_f : float
        Signal standard deviation (metres of signed distance).
    ell_m : float
        Matérn / squared-exponential length-scale, metres.
    ell_s : float
        Support radius of the compact kernel, metres.
    noise_std : float
        Observation noise standard deviation, metres.
    """

    sigma_f: float = 0.1078
    ell_m: float = 0.05894
    ell_s: float = 0.06704
    noise_std: float = 2.616e-4

    def __post_init__(self) -> None:
        for name in HYPERPARAMETER_NAMES:
            object.__setattr__(self, name, check_positive(getattr(self, name), name))

    @classmethod
    def from_any(cls, value: Hyperparameters | Mapping[str, float] | None) -> Hyperparameters:
        """Build from a mapping with (some of) the four names, or return ``value`` itself."""
        if value is None:
            return cls()
        if isinstance(value, Hyperparameters):
            return value
        if not isinstance(value, Mapping):
            raise InputError(f"`hyperparameters` must be a dict, got {type(value).__name__}")
        unknown = set(value) - set(HYPERPARAMETER_NAMES)
        if unknown:
            raise InputError(
                f"unknown hyperparameters {sorted(unknown)}; valid names are "
                f"{list(HYPERPARAMETER_NAMES)}"
            )
        return cls(**{k: check_finite(v, k) for k, v in value.items()})

    @classmethod
    def for_grid(cls, resolution: float, block_size: float, gap: float) -> Hyperparameters:
        """Scale-aware defaults: the paper's bunny values carried over to another grid.

        The map is scale-free: scaling the scene, the cells, the blocks and the gap by
        the same factor scales every length of the problem, the signed distance included.
        So the three lengths ``sigma_f`` (metres of signed distance), ``ell_m`` and
        ``ell_s`` are the paper's values times ``block_size / 0.02`` (a local GP sees its
        extended block, whose size sets the distances in the data), and ``noise_std`` is
        the paper's value times ``gap / 0.001`` (the noise is measured against the only
        difference of targets, the gap). At the paper's grid (:data:`PAPER_GRID`) they
        are exactly the paper's values; ``resolution`` is validated but does not enter.

        Parameters
        ----------
        resolution, block_size, gap : float
            Cell edge, block edge and virtual-point gap, metres.

        Returns
        -------
        Hyperparameters

        Examples
        --------
        >>> Hyperparameters.for_grid(0.002, 0.02, 0.001) == Hyperparameters()
        True
        >>> hp = Hyperparameters.for_grid(0.02, 0.2, 0.02)  # 3DMatch depth frames
        >>> round(hp.ell_m, 4), round(hp.noise_std, 6)
        (0.5894, 0.005232)
        """
        check_positive(resolution, "resolution")
        length = check_positive(block_size, "block_size") / PAPER_GRID["block_size"]
        noise = check_positive(gap, "gap") / PAPER_GRID["gap"]
        paper = cls()
        return cls(
            sigma_f=paper.sigma_f * length,
            ell_m=paper.ell_m * length,
            ell_s=paper.ell_s * length,
            noise_std=paper.noise_std * noise,
        )

    def to_dict(self) -> dict[str, float]:
        """Return the values as a plain dict."""
        return dataclasses.asdict(self)

    def tensors(self, dtype: torch.dtype, device: torch.device | str) -> dict[str, torch.Tensor]:
        """Return the values as scalar tensors, the form kernels take."""
        return {k: torch.tensor(v, dtype=dtype, device=device) for k, v in self.to_dict().items()}
