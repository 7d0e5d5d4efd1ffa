"""The map keeps each scan's sensor origin: through updates, failures, save/load, merge."""

from __future__ import annotations

import numpy as np
import pytest

from gpmap3d import GPMap
from gpmap3d.datasets import synthetic
from gpmap3d.exceptions import InputError


def _scans():
    scene = synthetic.demo_scene()
    eyes = ([0.3, 0.2, 0.25], [0.1, 0.3, 0.25])
    return [(synthetic.scan(scene, origin=o, n_rays=(12, 12))[0], np.array(o)) for o in eyes]


def _map() -> GPMap:
    return GPMap(resolution=0.01, block_size=0.05)


def test_origins_follow_updates_and_per_point_origins_average():
    (p0, o0), (p1, o1) = _scans()
    m = _map()
    assert m.scan_origins.shape == (0, 3)
    m.update(p0, o0)
    per_point = np.tile(o1, (len(p1), 1))
    per_point[: len(p1) // 2] += [0.02, 0.0, 0.0]
    m.update(p1, per_point)
    expected = np.vstack([o0, per_point.mean(axis=0)])
    np.testing.assert_allclose(m.scan_origins, expected, rtol=0, atol=1e-15)
    with pytest.raises(InputError):
        m.update(p0[:, :2], o0)
    assert len(m.scan_origins) == 2  # a refused scan leaves no origin behind
    m.reset()
    assert m.scan_origins.shape == (0, 3)


def test_origins_survive_save_load_and_merge(tmp_path):
    (p0, o0), (p1, o1) = _scans()
    a, b = _map().update(p0, o0), _map().update(p1, o1)
    loaded = GPMap.load(a.save(tmp_path / "a.gpmap"))
    np.testing.assert_array_equal(loaded.scan_origins, a.scan_origins)
    np.testing.assert_allclose(loaded.scan_origins, [o0], rtol=0, atol=1e-15)
    loaded.merge(b)
    np.testing.assert_array_equal(loaded.scan_origins, np.vstack([a.scan_origins, b.scan_origins]))
    assert loaded.n_updates == len(loaded.scan_origins)
