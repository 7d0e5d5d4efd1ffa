"""Object surfaces with (sparse variational) Gaussian-process implicit surfaces.

``GPIS(kernel="matern52", model="sgpr", num_inducing=300).fit(points)`` then
``predict``, ``grid``, ``mesh``, ``occupancy``. See :mod:`gpmap3d.gpis.model`.
"""

from .model import GPIS, GridPrediction
from .preprocess import Normalisation
from .sgpr import SGPRState, sgpr_bound, sgpr_predict

__all__ = ["GPIS", "GridPrediction", "Normalisation", "SGPRState", "sgpr_bound", "sgpr_predict"]
