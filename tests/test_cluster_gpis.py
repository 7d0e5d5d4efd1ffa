"""The clustering path's GPIS of a real thin-walled object (issue 16): no ghost blobs.

The reference is the scanned mesh itself.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


@pytest.mark.skipif(not (DATA / "scanned_objects").is_dir(), reason="../shared/data absent")
def test_clustering_gpis_of_the_red_bowl_has_no_ghosts():
    """1,500 samples of the scanned red bowl with 0.5 mm noise, the clustering's defaults
    (300 inducing inputs): the 95th percentile of the vertices' distance to the scanned
    mesh is 8.6 mm, under 15 mm; with the 200 inducing inputs used before it was 39-48 mm
    (ghost blobs inside the bowl)."""
    import trimesh
    from scipy.spatial import cKDTree

    from gpmap3d.experiments.clustering import ClusterConfig, gpis_mesh
    from gpmap3d.gpis.objects import add_noise, load_object

    path = DATA / "scanned_objects" / "open__red_bowl.ply"
    cfg = ClusterConfig(n_points=1500, sample_noise=0.0005)
    obj = load_object(path, n_points=cfg.n_points, seed=cfg.seed)
    v, _, opt = gpis_mesh(add_noise(obj.points, cfg.sample_noise, cfg.seed), cfg)
    ref = trimesh.load(path, force="mesh")
    rp, _ = trimesh.sample.sample_surface(ref, 200_000, seed=1)
    d = cKDTree(rp).query(v)[0]
    assert np.percentile(d, 95) < 15e-3
    # The features' noise is the GPIS likelihood's, in metres (plane fits: 2.9 mm here).
    assert 1e-3 < opt["noise_std"] < 5e-3
