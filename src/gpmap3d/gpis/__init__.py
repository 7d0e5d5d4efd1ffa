"""Object surfaces with (sparse variational) Gaussian-process implicit surfaces.

``GPIS().fit(points)`` (Matérn 5/2 SGPR, min(1000, N/3) inducing inputs) then
``predict``, ``grid``, ``mesh``, ``occupancy``; the implicit function is positive
inside. See :mod:`gpmap3d.gpis.model`.
"""

from .fitting import DEFAULT_BOUNDS, DEFAULT_HYPERPARAMETERS
from .grid import GridPrediction
from .model import GPIS
from .preprocess import Normalisation
from .sgpr import SGPRState, sgpr_bound, sgpr_predict

__all__ = [
    "DEFAULT_BOUNDS",
    "DEFAULT_HYPERPARAMETERS",
    "GPIS",
    "GridPrediction",
    "Normalisation",
    "SGPRState",
    "sgpr_bound",
    "sgpr_predict",
]
