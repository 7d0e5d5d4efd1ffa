"""Reading scans and writing maps: points (PLY/PCD/XYZ/NPY), sequences, meshes, grids.

No format read or written here can run code: NumPy arrays are read by a reader that
refuses object dtypes and checks each header's size before allocating
(:mod:`gpmap3d.io._npy`), YAML with ``safe_load``. Readers raise only
:class:`~gpmap3d.exceptions.FileFormatError` for a bad file (property-tested in
``tests/test_fuzz_readers.py``). Every write goes to a temporary file that is renamed
over the target only once complete (:func:`atomic_write`: through symbolic links, never
over a directory, device or read-only file).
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
