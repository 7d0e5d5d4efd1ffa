"""Object surfaces with (sparse variational) Gaussian-process implicit surfaces.

``GPIS(kernel="matern52", model="sgpr", num_inducing=300).fit(points)`` then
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
