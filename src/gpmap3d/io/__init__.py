"""Reading scans and writing maps: points (PLY/PCD/XYZ/NPY), sequences, meshes, grids.

No format read or written here can run code: NumPy files are loaded with
``allow_pickle=False``, YAML with ``safe_load``. Every write goes to a temporary file
that is renamed over the target only once complete.
"""

from ._atomic import atomic_write
from .grid import read_occupancy, write_occupancy
from .jsonfile import write_json
from .mesh import write_mesh_ply
from .points import PointCloud, read_points
from .sequence import read_sequence

__all__ = [
    "PointCloud",
    "atomic_write",
    "read_occupancy",
    "read_points",
    "read_sequence",
    "write_json",
    "write_mesh_ply",
    "write_occupancy",
]
