"""Continuous field queries (issue 14 item 3): ``GPMap.field`` on an analytic sphere.

The map is built with the library's defaults from synthetic scans of a sphere. The
references are independent: the cells themselves (``GPMap.cells`` / ``predict``), a
dense grid of cell values interpolated by SciPy (trilinear) or by a textbook Catmull-Rom
loop (tricubic) that knows nothing of blocks, and the sphere's analytic normal.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator

from gpmap3d import GPMap
from gpmap3d.datasets import synthetic
from gpmap3d.exceptions import InputError
from gpmap3d.queries import Queries

# GPMap gains these methods from the Queries mixin; until then, test through a subclass.
MapClass = GPMap if hasattr(GPMap, "field") else type("QMap", (GPMap, Queries), {})

CENTER = np.array([0.011, -0.007, 0.004])
RADIUS = 0.03


def sphere_scans(n_scans: int = 6, n_rays=(40, 40)):
    scene = synthetic.Scene((synthetic.Sphere(tuple(CENTER), RADIUS),))
    origins = CENTER + synthetic.demo_origins(n_scans, radius=0.2)
    return [synthetic.scan(scene, o, target=CENTER, fov_deg=22, n_rays=n_rays) for o in origins]


def build_sphere_map():
    """The default map (2 mm cells, 2 cm blocks) of a 3 cm sphere seen from 6 sides."""
    m = MapClass()
    for points, origin in sphere_scans():
        m.update(points, origin)
    return m


@pytest.fixture(scope="module")
def sphere_map():
    return build_sphere_map()


def _box_centres(m, corner, n):
    """Dense cell centres (n, n, n, 3) of the box of n³ cells from cell index ``corner``."""
    r = np.arange(n)
    ijk = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1) + corner
    return (ijk + 0.5) * m.resolution


def _catmull_rom(p0, p1, p2, p3, t):
    return 0.5 * (
        2 * p1
        + (-p0 + p2) * t
        + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t**2
        + (-p0 + 3 * p1 - 3 * p2 + p3) * t**3
    )


def _reference_cubic(values, lo, res, x):
    """Naive tricubic Catmull-Rom of a dense array ``values`` of cell values whose cell
    (0, 0, 0) has centre ``lo``, at points ``x (N, 3)``: one point at a time."""
    out = np.empty(len(x))
    for n, p in enumerate(x):
        u = (p - lo) / res
        i = np.floor(u).astype(int)
        t = u - i
        v = values[i[0] - 1 : i[0] + 3, i[1] - 1 : i[1] + 3, i[2] - 1 : i[2] + 3]
        vz = _catmull_rom(v[..., 0], v[..., 1], v[..., 2], v[..., 3], t[2])  # (4, 4)
        vy = _catmull_rom(vz[:, 0], vz[:, 1], vz[:, 2], vz[:, 3], t[1])  # (4,)
        out[n] = _catmull_rom(*vy, t[0])
    return out


@pytest.fixture(scope="module")
def border_box(sphere_map):
    """A 12³-cell box around a block corner on the sphere's surface, with its cell
    values from ``predict`` (the cell a point falls in)."""
    m = sphere_map
    corner_xyz = CENTER + RADIUS * np.array([1.0, 0.0, 0.0])
    block_corner = np.round(corner_xyz / m.block_size) * m.block_size  # a block corner
    corner = np.round(block_corner / m.resolution).astype(int) - 6
    centres = _box_centres(m, corner, 12)
    mean, var = m.predict(centres.reshape(-1, 3))
    return m, centres, mean.reshape(12, 12, 12), var.reshape(12, 12, 12), block_corner


def test_field_equals_cells_at_cell_centres(sphere_map):
    c = sphere_map.cells()
    idx = np.random.default_rng(0).choice(len(c.xyz), 3000, replace=False)
    for interpolation in ("cubic", "linear"):
        f = sphere_map.field(c.xyz[idx], interpolation=interpolation)
        np.testing.assert_allclose(f.mean, c.mean[idx], rtol=0, atol=1e-12)
        np.testing.assert_allclose(f.variance, c.var[idx], rtol=1e-12, atol=0)


@pytest.mark.parametrize("interpolation", ["linear", "cubic"])
def test_field_matches_blockless_reference_across_block_borders(border_box, interpolation):
    """Random points in a box that straddles block borders on all three axes: the field
    equals a dense-grid interpolation that knows nothing of blocks (no seams)."""
    m, centres, mean, var, _ = border_box
    res = m.resolution
    lo = centres[0, 0, 0]
    rng = np.random.default_rng(1)
    x = lo + rng.uniform(2 * res, 9 * res, (400, 3))  # the cubic stencil stays inside
    axes = [centres[:, 0, 0, 0], centres[0, :, 0, 1], centres[0, 0, :, 2]]
    if interpolation == "linear":
        ref = RegularGridInterpolator(axes, mean)
        ref_mean = ref(x)
        fd = lambda y: ref(y)  # noqa: E731
    else:
        ref_mean = _reference_cubic(mean, lo, res, x)
        fd = lambda y: _reference_cubic(mean, lo, res, y)  # noqa: E731
    f = m.field(x, interpolation=interpolation)
    np.testing.assert_allclose(f.mean, ref_mean, rtol=0, atol=1e-12)
    np.testing.assert_allclose(f.variance, RegularGridInterpolator(axes, var)(x), rtol=1e-10)
    h = 1e-7
    grad = np.stack([(fd(x + h * e) - fd(x - h * e)) / (2 * h) for e in np.eye(3)], 1)
    np.testing.assert_allclose(f.gradient, grad, rtol=0, atol=1e-5 * np.abs(grad).max())


def test_cubic_gradient_continuous_across_block_borders(border_box):
    """Either side of a block border the cubic field's value and gradient agree (C¹);
    the same holds at an interior cell face, the control."""
    m, _, _, _, block_corner = border_box
    res = m.resolution
    rng = np.random.default_rng(2)
    p = block_corner + rng.uniform(-3 * res, 3 * res, (200, 3))
    eps = 1e-9
    for axis in range(3):
        for plane in (block_corner[axis], block_corner[axis] + 2 * res):  # border, interior
            q = p.copy()
            q[:, axis] = plane
            e = eps * np.eye(3)[axis]
            a, b = m.field(q - e), m.field(q + e)
            scale = np.abs(a.gradient).max()
            assert np.abs(a.mean - b.mean).max() < 4 * eps * scale
            assert np.abs(a.gradient - b.gradient).max() < 1e-4 * scale


def test_gradient_points_along_the_true_normal(sphere_map):
    """Near the surface, -∇μ/|∇μ| is the sphere's outward normal."""
    rng = np.random.default_rng(3)
    u = rng.normal(size=(2000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    x = CENTER + (RADIUS + rng.uniform(-0.002, 0.002, (2000, 1))) * u
    for interpolation in ("cubic", "linear"):
        f = sphere_map.field(x, interpolation=interpolation)
        assert f.observed.mean() > 0.95
        g = -f.gradient[f.observed]
        g /= np.linalg.norm(g, axis=1, keepdims=True)
        angle = np.degrees(np.arccos(np.clip((g * u[f.observed]).sum(1), -1, 1)))
        assert np.median(angle) < 4.0 and np.percentile(angle, 95) < 12.0, interpolation


def test_zero_level_set_is_the_surface(sphere_map):
    """On the true sphere the mean is near zero: its first-order distance to the zero
    level set, |μ| / |∇μ|, is a fraction of a cell; off it, the sign is right (positive
    inside)."""
    rng = np.random.default_rng(4)
    u = rng.normal(size=(1000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    f = sphere_map.field(CENTER + RADIUS * u)
    off = np.abs(f.mean) / np.linalg.norm(f.gradient, axis=1)
    assert np.median(off) < 0.1 * sphere_map.resolution
    assert np.percentile(off, 95) < 0.3 * sphere_map.resolution
    s = rng.choice([-1.0, 1.0], 1000) * rng.uniform(0.0005, 0.002, 1000)  # depth inside
    f = sphere_map.field(CENTER + (RADIUS - s[:, None]) * u)
    assert np.mean(np.sign(f.mean) == np.sign(s)) > 0.99


def test_unobserved_points_take_the_prior(sphere_map):
    far = [[1.0, 1.0, 1.0], CENTER + np.array([0.0, 0.0, 0.2])]  # no block holds them
    f = sphere_map.field(far)
    assert f.mean[0] == 0.0 and f.variance[0] == sphere_map.prior_variance
    assert np.all(f.gradient[0] == 0.0)
    assert f.observed.tolist() == [False, False]


def test_empty_map_and_empty_query():
    m = MapClass()
    f = m.field(np.zeros((2, 3)))
    assert np.all(f.mean == 0) and np.all(f.variance == m.prior_variance)
    assert not f.observed.any()
    f = m.field(np.zeros((0, 3)))
    assert f.mean.shape == (0,) and f.gradient.shape == (0, 3)


@pytest.mark.parametrize(
    "xyz, kw, match",
    [
        ([1.0, 2.0, 3.0], {}, "shape"),
        ([[0.0, np.nan, 0.0]], {}, "NaN"),
        ([[0.0, 0.0, 0.0]], {"interpolation": "quadratic"}, "interpolation"),
    ],
)
def test_bad_input(xyz, kw, match):
    with pytest.raises(InputError, match=match):
        MapClass().field(xyz, **kw)
