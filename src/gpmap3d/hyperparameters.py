"""The four hyperparameters shared by all local GPs of a map (Kim & Kim 2014, Sec. 4.3).

``sigma_f`` (signal standard deviation), ``ell_m`` (Matérn / squared-exponential
length-scale, metres), ``ell_s`` (support radius of the compact kernel, metres) and
``noise_std`` (observation noise standard deviation, metres). Kernels take them at call
time as a mapping of scalar tensors (:meth:`Hyperparameters.tensors`); see
:mod:`gpmap3d.kernels`, which re-exports both names.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import torch

from ._validation import check_positive
from .exceptions import InputError

__all__ = ["HYPERPARAMETER_NAMES", "Hyperparameters"]

HYPERPARAMETER_NAMES = ("sigma_f", "ell_m", "ell_s", "noise_std")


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
        return cls(**{k: float(v) for k, v in value.items()})

    def to_dict(self) -> dict[str, float]:
        """Return the values as a plain dict."""
        return dataclasses.asdict(self)

    def tensors(self, dtype: torch.dtype, device: torch.device | str) -> dict[str, torch.Tensor]:
        """Return the values as scalar tensors, the form kernels take."""
        return {k: torch.tensor(v, dtype=dtype, device=device) for k, v in self.to_dict().items()}
