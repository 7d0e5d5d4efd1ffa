"""The Open3D Poisson peer (baselines.poisson_mesh) on a sampled sphere, closed form."""

import sys

import numpy as np
import pytest

from gpmap3d.baselines import poisson_mesh
from gpmap3d.exceptions import InputError, MissingDependencyError

R = 0.05


def sphere_points(n=4000, seed=0):
    d = np.random.default_rng(seed).standard_normal((n, 3))
    return R * d / np.linalg.norm(d, axis=1, keepdims=True)


def signed_volume(V, F):
    """Volume enclosed by a closed mesh, positive when its faces turn counter-clockwise
    seen from outside (divergence theorem)."""
    return np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6


def test_poisson_of_a_sampled_sphere_is_the_sphere():
    pytest.importorskip("open3d", reason="the Poisson peer needs the 'bench' extra")
    pts = sphere_points()
    mesh, seconds = poisson_mesh(pts, 3.0 * pts)  # each point seen from outside, on its ray
    r = np.linalg.norm(mesh.vertices, axis=1)
    assert np.abs(r - R).max() < 5e-4 and np.abs(r - R).mean() < 1e-4
    assert signed_volume(mesh.vertices, mesh.faces) == pytest.approx(4 / 3 * np.pi * R**3, rel=0.01)
    assert mesh.faces.dtype == np.int64 and np.isnan(mesh.vertex_variance).all()
    assert len(mesh.vertex_variance) == len(mesh.vertices) and seconds > 0


def test_normals_follow_each_points_sensor_origin():
    """Sensors at the centre see the sphere from inside: the mesh turns inside out."""
    pytest.importorskip("open3d", reason="the Poisson peer needs the 'bench' extra")
    pts = sphere_points()
    inside, _ = poisson_mesh(pts, 0.1 * pts, depth=6)
    assert signed_volume(inside.vertices, inside.faces) == pytest.approx(
        -4 / 3 * np.pi * R**3, rel=0.03
    )


def test_density_trimming_drops_the_unsupported_vertices():
    """Points on the upper hemisphere only: Poisson closes the bottom where no point
    supports it; trimming the least dense 20% of the vertices removes them there."""
    pytest.importorskip("open3d", reason="the Poisson peer needs the 'bench' extra")
    pts = sphere_points(6000)
    pts = pts[pts[:, 2] > 0]
    full, _ = poisson_mesh(pts, 3.0 * pts, depth=6)
    trimmed, _ = poisson_mesh(pts, 3.0 * pts, depth=6, density_quantile=0.2)
    assert len(trimmed.vertices) == pytest.approx(0.8 * len(full.vertices), rel=0.02)
    assert full.vertices[:, 2].min() < -0.02  # a closing cap below the data (z > 0)
    assert trimmed.vertices[:, 2].min() > -0.002


def test_poisson_validation_and_missing_open3d(monkeypatch):
    pts = sphere_points(100)
    if _has_open3d():
        with pytest.raises(InputError, match="density_quantile"):
            poisson_mesh(pts, 2 * pts, density_quantile=1.0)
        with pytest.raises(InputError, match="at least knn"):
            poisson_mesh(pts[:10], 2 * pts[:10])
    monkeypatch.setitem(sys.modules, "open3d", None)  # import open3d now raises ImportError
    with pytest.raises(MissingDependencyError, match=r"gpmap3d\[bench\]"):
        poisson_mesh(pts, 2 * pts)


def _has_open3d() -> bool:
    try:
        import open3d  # noqa: F401
    except ImportError:
        return False
    return True
