"""gpmap3d: probabilistic 3-D maps from range scans with Gaussian processes.

One continuous signed-distance field with a variance everywhere, from which come an
occupancy map and a surface mesh with per-vertex uncertainty, updated recursively
scan by scan (local GPs over octree blocks fused by Bayesian Committee Machines;
Kim & Kim 2014).
"""

from . import config, kernels
from ._version import __version__
from .exceptions import FileFormatError, InputError, NotFittedError, NumericalError
from .gpmap import GPMap
from .hyperparameters import Hyperparameters
from .kernels import make_kernel
from .types import CellTable, FieldSample, Mesh, Prediction, RayHits, UpdateStats

__all__ = [
    "CellTable",
    "FieldSample",
    "FileFormatError",
    "GPMap",
    "Hyperparameters",
    "InputError",
    "Mesh",
    "NotFittedError",
    "NumericalError",
    "Prediction",
    "RayHits",
    "UpdateStats",
    "__version__",
    "config",
    "kernels",
    "make_kernel",
]
