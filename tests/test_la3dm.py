"""The la3dm loader and held-out labels (issue 7)."""

import numpy as np
import pytest

from gpmap3d.datasets.la3dm import heldout_labels, load_la3dm, within_range
from gpmap3d.exceptions import FileFormatError
from gpmap3d.scans import Scan

from .conftest import SHARED_DATA

LA3DM = SHARED_DATA / "la3dm"


def test_heldout_labels_lie_on_the_rays():
    origin = np.zeros((2, 3))
    hits = np.array([[2.0, 0.0, 0.0], [0.0, 0.0, 0.1]])  # the second is too short a ray
    xyz, lab = heldout_labels([Scan(hits, origin)], margin=0.2, per_ray=5, seed=1)
    assert lab.sum() == 2 and (lab == 0).sum() == 5
    free = xyz[lab == 0]
    assert np.allclose(free[:, 1:], 0) and (free[:, 0] >= 0).all() and (free[:, 0] <= 1.8).all()


def test_within_range():
    s = Scan(np.array([[1.0, 0, 0], [9.0, 0, 0]]), np.zeros((2, 3)))
    assert len(within_range(s, 8.0).points) == 1


def test_missing_world(tmp_path):
    with pytest.raises(FileFormatError, match="unknown la3dm world"):
        load_la3dm(tmp_path, "nowhere")
    with pytest.raises(FileFormatError, match="is missing"):
        load_la3dm(tmp_path, "sim_structured")


@pytest.mark.skipif(not LA3DM.is_dir(), reason=f"the la3dm data is not at {LA3DM}")
@pytest.mark.parametrize(
    "world, origin7", [("sim_structured", (5, 5, 0.1)), ("sim_unstructured", (5.6, 7, 0.1))]
)
def test_load_la3dm(world, origin7):
    scans = load_la3dm(LA3DM, world)
    assert len(scans) == 12 and all(len(s.points) == 3500 for s in scans)
    np.testing.assert_allclose(scans[0].origins[0], (1, 1, 0.1), atol=1e-3)
    np.testing.assert_allclose(scans[6].origins[0], origin7, atol=1e-3)
    r = np.linalg.norm(scans[0].points - scans[0].origins, axis=1)
    assert 0.4 < r.min() and r.max() < 10.5  # SOURCE.md: 0.46-10.27 m
