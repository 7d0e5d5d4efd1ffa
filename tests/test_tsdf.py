"""The Open3D TSDF peer: a plane it must reproduce, and its missing-dependency error."""

import sys

import numpy as np
import pytest

from gpmap3d import InputError
from gpmap3d.baselines import TSDFBaseline
from gpmap3d.exceptions import MissingDependencyError, NotFittedError

K = np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]])


def test_fused_plane_lies_on_the_plane():
    pytest.importorskip("open3d")
    # Two views of the world plane z = 1.2 m: identity pose and a camera shifted by 5 cm.
    peer = TSDFBaseline(0.02)
    with pytest.raises(NotFittedError):
        peer.mesh()
    depth = np.full((48, 64), 1.2)
    depth[:4] = 0.0  # no return
    T = np.eye(4)
    assert peer.integrate(depth, K, T) >= 0
    T[:3, 3] = [0.05, 0.0, 0.0]
    peer.integrate(depth, K, T)
    mesh = peer.mesh()
    assert len(mesh.vertices) > 100 and len(mesh.faces) > 100
    # Marching cubes on a linear TSDF is exact up to float32 round-off.
    np.testing.assert_allclose(mesh.vertices[:, 2], 1.2, atol=1e-3)
    # The patch spans the frustum at 1.2 m: |x| <= 31.5 / 60 * 1.2 (+ the 5 cm shift).
    assert mesh.vertices[:, 0].max() <= 0.63 + 0.05 + 0.02
    assert np.isnan(mesh.vertex_variance).all()
    # The weight counts images: one image is kept at the default threshold (0.5), not at 1.
    once = TSDFBaseline(0.02)
    once.integrate(depth, K, np.eye(4))
    assert len(once.mesh().vertices) > 100
    strict = TSDFBaseline(0.02, weight_threshold=1.0)
    strict.integrate(depth, K, np.eye(4))
    assert len(strict.mesh().vertices) == 0
    with pytest.raises(InputError, match="valid pixel"):
        peer.integrate(np.zeros((48, 64)), K, np.eye(4))
    with pytest.raises(InputError, match="4×4"):
        peer.integrate(depth, K, np.eye(3))


def test_missing_open3d_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "open3d", None)  # import open3d -> ImportError
    with pytest.raises(MissingDependencyError, match=r"gpmap3d\[bench\]"):
        TSDFBaseline(0.02)
