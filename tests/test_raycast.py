"""Ray casts (issue 14 item 4): ``GPMap.cast_ray`` against analytic intersections.

References: the analytic ray-sphere intersection and normal; a naive per-ray march
through ``field(..., interpolation="linear")`` with cell validity from ``predict``
(no blocks, no DDA); and the field itself at the hit (the mean is zero there).
"""

from __future__ import annotations

import numpy as np
import pytest

from gpmap3d.exceptions import InputError
from gpmap3d.raycast import RayCaster
from tests.test_field import CENTER, RADIUS, MapClass, build_sphere_map, sphere_scans


@pytest.fixture(scope="module")
def sphere_map():
    """The default map of a 3 cm sphere seen from 6 sides (as in test_field)."""
    return build_sphere_map()


def _rays(n, seed, distance=0.15, spread=0.012):
    """Rays from a sphere of radius ``distance`` around the centre, aimed near it."""
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    o = CENTER + distance * u
    d = CENTER + rng.normal(scale=spread, size=(n, 3)) - o
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def _analytic(o, d):
    """Distance to the first intersection with the sphere (inf: none)."""
    oc = o - CENTER
    b = (oc * d).sum(1)
    disc = b * b - ((oc * oc).sum(1) - RADIUS**2)
    t = -b - np.sqrt(np.maximum(disc, 0.0))
    return np.where(disc > 0, t, np.inf), disc


def test_hits_match_the_analytic_intersections(sphere_map):
    o, d = _rays(3000, 0)
    r = sphere_map.cast_ray(o, d, 1.0)
    t, disc = _analytic(o, d)
    res = sphere_map.resolution
    # Rays well inside the silhouette hit, rays well outside do not.
    clear = disc > (0.002) ** 2 * 4 * RADIUS / 0.002  # more than ~2 mm inside the rim
    assert r.hit[clear].mean() > 0.99
    miss = np.isinf(t) & (np.abs(disc) > 1e-4)
    assert miss.sum() > 50 and not r.hit[miss].any()
    both = r.hit & np.isfinite(t)
    err = np.abs(r.distance[both] - t[both]) / res
    assert np.median(err) < 0.05 and np.percentile(err, 99) < 0.25, np.percentile(err, [50, 99])
    # The point is on the ray; the normal is the sphere's outward normal.
    np.testing.assert_allclose(r.point[r.hit], o[r.hit] + r.distance[r.hit, None] * d[r.hit])
    n = r.point[both] - CENTER
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    angle = np.degrees(np.arccos(np.clip((n * r.normal[both]).sum(1), -1, 1)))
    assert np.median(angle) < 4.0 and np.percentile(angle, 95) < 12.0
    assert np.all(r.variance[r.hit] < sphere_map.surface_variance())
    assert np.all(np.isinf(r.distance[~r.hit])) and np.isnan(r.point[~r.hit]).all()


def test_hit_is_the_zero_of_the_trilinear_field(sphere_map):
    o, d = _rays(500, 1)
    r = sphere_map.cast_ray(o, d)
    f = sphere_map.field(r.point[r.hit], interpolation="linear")
    scale = np.linalg.norm(f.gradient, axis=1)
    assert np.all(np.abs(f.mean) / scale < 1e-3 * sphere_map.resolution)
    g = -f.gradient / scale[:, None]
    np.testing.assert_allclose(r.normal[r.hit], g, atol=1e-6)
    np.testing.assert_allclose(r.variance[r.hit], f.variance, rtol=1e-6)  # float32 snapshot
    cubic = sphere_map.cast_ray(o, d, interpolation="cubic")
    np.testing.assert_array_equal(cubic.distance, r.distance)
    fc = sphere_map.field(r.point[r.hit])
    np.testing.assert_allclose(cubic.variance[r.hit], fc.variance, rtol=1e-9)


def _naive_cast(m, o, d, t_max, step):
    """March one ray through the linear field, valid where all 8 corner cells are."""
    t = np.arange(0.0, t_max, step)
    x = o + t[:, None] * d
    f = m.field(x, interpolation="linear")
    base = np.floor(x / m.resolution - 0.5)
    corners = (base[:, None, :] + np.array(list(np.ndindex(2, 2, 2)))) + 0.5
    _, var = m.predict(corners.reshape(-1, 3) * m.resolution)
    valid = (var.reshape(-1, 8) <= m.surface_variance()).all(axis=1)
    inside = f.mean >= 0
    k = np.flatnonzero(valid[:-1] & valid[1:] & (inside[:-1] != inside[1:]))
    if not len(k):
        return np.inf
    k = k[0]
    return t[k] + step * f.mean[k] / (f.mean[k] - f.mean[k + 1])


def test_matches_a_naive_march(sphere_map):
    o, d = _rays(40, 2, spread=0.02)
    r = sphere_map.cast_ray(o, d, 0.3)
    ref = np.array(
        [_naive_cast(sphere_map, o[i], d[i], 0.3, sphere_map.resolution / 8) for i in range(len(o))]
    )
    assert np.mean(np.isfinite(ref) == r.hit) >= 0.95
    both = np.isfinite(ref) & r.hit
    assert both.sum() >= 15 and (~r.hit).sum() >= 3
    assert np.abs(ref[both] - r.distance[both]).max() < 0.05 * sphere_map.resolution


def test_matches_a_naive_march_where_the_valid_band_is_thin():
    """4 mm cells and 4 scans of the demo scene: the band of cubes below the surface
    variance is about a cube thick, so a one-cell step often lands an unobserved sample
    next to the crossing; the cast must still find it."""
    from gpmap3d.datasets import synthetic

    scene = synthetic.demo_scene()
    m = MapClass(resolution=0.004, block_size=0.02)
    for points, origin in synthetic.demo_scans(scene, n_scans=4, n_rays=(24, 24)):
        m.update(points, origin)
    rng = np.random.default_rng(7)
    eyes = scene.center + synthetic.demo_origins(4)
    o = np.repeat(eyes, 10, axis=0)
    targets = np.array([s.center for s in scene.shapes])[rng.integers(0, 3, len(o))]
    d = targets + rng.normal(scale=0.01, size=o.shape) - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = m.cast_ray(o, d, 0.5)
    ref = np.array([_naive_cast(m, o[i], d[i], 0.5, m.resolution / 8) for i in range(len(o))])
    assert np.isfinite(ref).sum() >= 20
    assert np.mean(np.isfinite(ref) == r.hit) >= 0.95
    both = np.isfinite(ref) & r.hit
    # Where the mean crosses zero right at the edge of the observed band, which of two
    # discretisations sees a valid sample first is a matter of luck: allow one ray in 20.
    agree = np.abs(ref[both] - r.distance[both]) < 0.05 * m.resolution
    assert agree.mean() >= 0.95, (ref[both][~agree], r.distance[both][~agree])


@pytest.fixture(scope="module")
def half_map():
    """The sphere seen from one side only."""
    m = MapClass()
    points, origin = sphere_scans(n_scans=1)[0]
    return m.update(points, origin), origin


def test_unobserved_space_is_not_a_hit(half_map, sphere_map):
    m, origin = half_map
    far = CENTER - (origin - CENTER)  # the opposite side, never seen
    rng = np.random.default_rng(3)
    d = CENTER + rng.normal(scale=0.005, size=(500, 3)) - far
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t, _ = _analytic(np.broadcast_to(far, d.shape), d)
    # Stop a centimetre past the unseen back surface: inside the sphere, before the front.
    reach = t + 0.01
    assert sphere_map.cast_ray(far, d, reach).hit.mean() > 0.95  # seen from all sides: hit
    assert not m.cast_ray(far, d, reach).hit.any()
    # Nothing out in empty space either, and every hit of the one-sided map is on the sphere.
    assert not m.cast_ray(CENTER + np.full(3, 0.5), [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]).hit.any()
    o, d = _rays(2000, 4, distance=0.2, spread=0.05)
    r = m.cast_ray(o, d, 1.0)
    assert r.hit.sum() > 100
    off = np.abs(np.linalg.norm(r.point[r.hit] - CENTER, axis=1) - RADIUS)
    assert off.max() < 0.5 * m.resolution


def test_max_range_and_thresholds(sphere_map):
    o, d = _rays(300, 5, spread=0.005)
    full = sphere_map.cast_ray(o, d)
    assert full.hit.all()
    short = sphere_map.cast_ray(o, d, full.distance - 0.001)
    assert not short.hit.any()
    per_ray = np.where(np.arange(300) % 2 == 0, 1.0, full.distance - 0.001)
    np.testing.assert_array_equal(sphere_map.cast_ray(o, d, per_ray).hit, np.arange(300) % 2 == 0)
    assert not sphere_map.cast_ray(o, d, variance_threshold=1e-12).hit.any()
    # A caster is a snapshot: the same answers, batch after batch.
    caster = RayCaster(sphere_map)
    np.testing.assert_array_equal(caster.cast(o, d).distance, full.distance)
    np.testing.assert_array_equal(
        sphere_map.ray_caster().cast(o[:7], d[:7]).distance, full.distance[:7]
    )


def test_rays_from_inside_hit_the_surface_from_within(sphere_map):
    rng = np.random.default_rng(6)
    d = rng.normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = CENTER + 0.01 * d[::-1]  # inside, 1 cm from the centre
    r = sphere_map.cast_ray(o, d)
    t, _ = _analytic(o, d)
    exit_t = -((o - CENTER) * d).sum(1) + np.sqrt(
        ((o - CENTER) * d).sum(1) ** 2 - ((o - CENTER) ** 2).sum(1) + RADIUS**2
    )
    assert np.all(np.isinf(t) | (t < 0))
    assert r.hit.mean() > 0.95
    assert np.percentile(np.abs(r.distance[r.hit] - exit_t[r.hit]), 99) < sphere_map.resolution


def test_empty_map_and_no_rays():
    m = MapClass()
    r = m.cast_ray([0.0, 0.0, 0.0], [[1.0, 0.0, 0.0]])
    assert not r.hit.any() and np.isinf(r.distance).all()
    r = m.cast_ray(np.zeros(3), np.zeros((0, 3)))
    assert r.hit.shape == (0,) and r.point.shape == (0, 3)


@pytest.mark.parametrize(
    "args, kw, match",
    [
        (([0.0, 0, 0], [[0.0, 0, 0]]), {}, "zero"),
        (([0.0, 0, 0], [1.0, 0, 0]), {}, "shape"),
        ((np.zeros((2, 3)), np.ones((3, 3))), {}, "origins"),
        (([0.0, 0, 0], [[np.inf, 0, 0]]), {}, "infinite"),
        (([0.0, 0, 0], [[1.0, 0, 0]], -1.0), {}, "max_range"),
        (([0.0, 0, 0], [[1.0, 0, 0]], [1.0, 2.0]), {}, "max_range"),
        (([0.0, 0, 0], [[1.0, 0, 0]]), {"step": 0.01}, "step"),
        (([0.0, 0, 0], [[1.0, 0, 0]]), {"interpolation": "nearest"}, "interpolation"),
        (([0.0, 0, 0], [[1.0, 0, 0]]), {"variance_threshold": -1.0}, "variance_threshold"),
    ],
)
def test_bad_input(sphere_map, args, kw, match):
    with pytest.raises(InputError, match=match):
        sphere_map.cast_ray(*args, **kw)
