import numpy as np
import pytest

from gpmap3d import InputError

pytest.importorskip("pyoctomap", reason="the OctoMap baseline needs the 'octomap' extra")
from gpmap3d.baselines import OctoMapBaseline


def test_octomap_baseline_marks_hits_occupied_and_rays_free(scene):
    from gpmap3d.datasets import synthetic

    points, origin = synthetic.scan(scene, origin=[0.3, 0.0, 0.0], n_rays=(30, 30))
    om = OctoMapBaseline(0.004)
    assert om.update(points, origin) > 0
    p_hit = om.occupancy(points)
    assert np.mean(p_hit > 0.5) > 0.85  # grazing rays clear some hit cells (OctoMap does that)
    # Half way along each ray the space was traversed: free.
    p_free = om.occupancy(0.5 * (points + origin))
    assert np.mean(p_free < 0.5) > 0.95
    assert om.occupancy([[9.0, 9.0, 9.0]])[0] == 0.5  # unknown
    assert om.n_leaves > 0


def test_octomap_baseline_per_point_origins_and_validation():
    om = OctoMapBaseline(0.01)
    pts = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    om.update(pts, np.zeros((2, 3)))
    with pytest.raises(InputError, match="NaN"):
        om.update([[np.nan, 0, 0]], [0, 0, 0])
