"""Shape understanding: curvature features, MMD distances, spectral clustering (Gandler 2017)."""

from .clustering import SpectralResult, affinity, cluster_scores, purity, spectral_clustering
from .curvature import Curvatures, principal_curvatures
from .distance import kernel_mean, mmd, pairwise_distances
from .features import compress, curvature_features, noise_radius, seen_weights
from .orient import orient_faces
from .quadric import SurfaceCurvatures, surface_curvatures

__all__ = [
    "Curvatures",
    "SpectralResult",
    "SurfaceCurvatures",
    "affinity",
    "cluster_scores",
    "compress",
    "curvature_features",
    "kernel_mean",
    "mmd",
    "noise_radius",
    "orient_faces",
    "pairwise_distances",
    "principal_curvatures",
    "purity",
    "seen_weights",
    "spectral_clustering",
    "surface_curvatures",
]
