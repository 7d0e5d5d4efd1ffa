"""Peers of the GP map, for comparisons in the same run.

:class:`OctoMapBaseline` has the GPMap query interface (occupancy); :func:`poisson_mesh`
meshes the same hits with Open3D's screened Poisson reconstruction; :class:`TSDFBaseline`
fuses depth images into Open3D's TSDF voxel grid.
"""

from .octomap import OctoMapBaseline
from .poisson import poisson_mesh
from .tsdf import TSDFBaseline

__all__ = ["OctoMapBaseline", "TSDFBaseline", "poisson_mesh"]
