"""Next-best-view and next-best-touch (issue 15): view_gain, touch_gain, `gpmap3d nbv`."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gpmap3d import GPMap
from gpmap3d.cli import main
from gpmap3d.cli.nbv import read_poses
from gpmap3d.exceptions import InputError
from gpmap3d.experiments.nbv import look_at, render_depth
from gpmap3d.nbv import TouchPlanning, ViewPlanning, camera_rays, ranking, touch_gain, view_gain
from gpmap3d.sensors.depth import depth_points

RES, BLOCK = 0.02, 0.1
K = np.array([[12.0, 0.0, 5.0], [0.0, 14.0, 3.0], [0.0, 0.0, 1.0]])  # off-centre on purpose
SIZE = (12, 8)  # width, height
WALL_Z = 0.5


def wall_depth(z: float = WALL_Z) -> np.ndarray:
    """The depth image (H, W), metres, of the plane z = WALL_Z seen by the identity pose."""
    return np.full((SIZE[1], SIZE[0]), z)


def pose(rotation_y_deg: float = 0.0, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    a = math.radians(rotation_y_deg)
    T = np.eye(4)
    T[:3, :3] = [[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]]
    T[:3, 3] = t
    return T


@pytest.fixture(scope="module")
def wall_map() -> GPMap:
    """A map of a wall z = 0.5 m seen three times from the identity pose."""
    m = GPMap(resolution=RES, block_size=BLOCK, dtype="float64")
    for _ in range(3):
        m.integrate_depth(wall_depth(), K, np.eye(4), depth_scale=1.0)
    return m


# --------------------------------------------------------------------- naive reference
def naive_gain(m, T, K, size, *, max_range, stride, behind, before, threshold, measure,
               visibility, bounds=None, v_s=None):  # fmt: skip
    """One view's gain, one pixel, one ray and one sample at a time (float64, no NumPy
    vectorisation): cast, sample every cell, weight, dedupe, sum the BCM gain."""
    res, k0 = m.resolution, m.prior_variance
    v_s = m.surface_variance() if v_s is None else v_s
    Kinv = np.linalg.inv(K)
    best = {}  # cell -> largest visibility weight
    for v in range(0, size[1], stride):
        for u in range(0, size[0], stride):
            c = Kinv @ np.array([u, v, 1.0])
            d = T[:3, :3] @ (c / np.linalg.norm(c))
            o = T[:3, 3]
            t0, t1 = 0.0, max_range
            if m.n_blocks:
                h = m.cast_ray(o[None], d[None], max_range, variance_threshold=threshold)
                if h.hit[0]:
                    t1 = float(h.distance[0])
                    t0 = max(t1 - before, 0.0)
            t1 = min(t1 + behind, max_range)
            if bounds is not None:
                for a in range(3):
                    if d[a] == 0:
                        if not bounds[0][a] <= o[a] <= bounds[1][a]:
                            t0, t1 = 1.0, 0.0
                        continue
                    lo, hi = sorted(((bounds[0][a] - o[a]) / d[a], (bounds[1][a] - o[a]) / d[a]))
                    t0, t1 = max(t0, lo), min(t1, hi)
            if t1 < t0:
                continue
            w = 1.0
            for k in range(math.floor((t1 - t0) / res) + 1):
                x = o + (t0 + k * res) * d
                cell = tuple(math.floor(x[i] / res) for i in range(3))
                best[cell] = max(best.get(cell, 0.0), w)
                if visibility:
                    centre = (np.array(cell) + 0.5) * res
                    p = float(m.occupancy(centre[None])[0]) if m.n_blocks else 0.5
                    w *= 1.0 - min(p, 1 - 1e-9)
    total = 0.0
    for cell, w in best.items():
        centre = (np.array(cell, dtype=float) + 0.5) * res
        var = min(float(m.predict(centre[None]).var[0]), k0)
        new = 1.0 / (1.0 / var + 1.0 / v_s - 1.0 / k0)
        g = var - new if measure == "variance" else 0.5 * math.log(var / new)
        total += (w if visibility else 1.0) * g
    return total, len(best)


CASES = {
    "defaults": {},
    "variance": dict(measure="variance"),
    "no-visibility": dict(visibility=False, behind=0.0),
    "bounds": dict(bounds=[[-0.3, -0.2, 0.1], [0.3, 0.2, 0.7]]),
    "auto-threshold": dict(variance_threshold="auto", before=0.1),
}


@pytest.mark.parametrize("case", list(CASES))
def test_view_gain_matches_naive_reference(wall_map, case):
    opts = CASES[case]
    poses = [pose(0.0, (0.05, 0.0, 0.0)), pose(25.0, (0.0, 0.03, 0.1)), pose(180.0)]
    got = view_gain(wall_map, poses, K, SIZE, max_range=0.8, stride=3, **opts)
    ref_opts = dict(
        behind=opts.get("behind", 2 * RES),
        before=opts.get("before", 2 * RES),
        threshold=(
            wall_map.surface_variance()
            if opts.get("variance_threshold") == "auto"
            else wall_map.unknown_variance()
        ),
        measure=opts.get("measure", "entropy"),
        visibility=opts.get("visibility", True),
        bounds=opts.get("bounds"),
    )
    for T, g in zip(poses, got, strict=True):
        ref, _ = naive_gain(wall_map, T, K, SIZE, max_range=0.8, stride=3, **ref_opts)
        assert g == pytest.approx(ref, rel=1e-9, abs=1e-12)


def test_empty_map_every_cell_gains_the_most():
    """Unknown space (the prior everywhere): each distinct cell gains the maximum,
    k0 − v', exactly."""
    m = GPMap(resolution=RES, block_size=BLOCK, dtype="float64")
    g = view_gain(m, np.eye(4), K, SIZE, max_range=0.3, stride=4, visibility=False)
    _, n_cells = naive_gain(m, np.eye(4), K, SIZE, max_range=0.3, stride=4, behind=0, before=0,
                            threshold=None, measure="entropy", visibility=False)  # fmt: skip
    k0, v_s = m.prior_variance, m.surface_variance()
    assert g[0] == pytest.approx(n_cells * 0.5 * math.log1p(k0 / v_s - 1.0), rel=1e-12)


def test_unobserved_region_gains_more(wall_map):
    seen = np.eye(4)
    turned = pose(180.0)  # looks away from the wall, into unknown space
    aside = pose(0.0, (0.6, 0.0, 0.0))  # the same wall, 0.6 m to the side: not seen yet
    g = view_gain(wall_map, [seen, turned, aside], K, SIZE, max_range=0.8, stride=2)
    assert g[0] < 0.5 * g[1] and g[0] < 0.5 * g[2]
    assert list(ranking(g))[-1] == 0


def test_gain_at_floor_inside_observed_region(wall_map):
    """Rays that start in the wall's observed band and stay in it gain at most what a
    cell at the mesh's variance threshold gains; the same rays in unknown space gain the
    most, k0 − v' per cell."""
    T = pose(0.0, (0.0, 0.0, WALL_Z - 2 * RES))
    opts = dict(max_range=RES, stride=4, visibility=False, measure="variance", behind=0.0)
    g = view_gain(wall_map, T, K, SIZE, **opts)[0]
    ref, n_cells = naive_gain(wall_map, T, K, SIZE, max_range=RES, stride=4, behind=0, before=0,
                              threshold=wall_map.unknown_variance(), measure="variance",
                              visibility=False)  # fmt: skip
    assert g == pytest.approx(ref, rel=1e-9)
    k0, v_s = wall_map.prior_variance, wall_map.surface_variance()
    floor = v_s - 1.0 / (2.0 / v_s - 1.0 / k0)  # a cell at v = v_s seen once more
    assert g <= n_cells * floor
    empty = view_gain(GPMap(resolution=RES, block_size=BLOCK, dtype="float64"), T, K, SIZE, **opts)[
        0
    ]
    assert empty == pytest.approx(n_cells * (k0 - v_s), rel=1e-9)
    assert g < 0.01 * empty


def test_camera_rays_match_depth_backprojection():
    rng = np.random.default_rng(3)
    T = look_at([0.3, -0.2, 0.1], [0.0, 0.1, 1.0])
    depth = rng.uniform(0.5, 2.0, size=(SIZE[1], SIZE[0]))
    for stride in (1, 3):
        points, origin = depth_points(depth, K, T, depth_scale=1.0, stride=stride)
        centres, dirs = camera_rays(T, K, SIZE, stride)
        z = depth[::stride, ::stride].ravel()
        along = z / (dirs[0] @ T[:3, 2])  # distance along each unit ray
        np.testing.assert_allclose(centres[0], origin)
        np.testing.assert_allclose(centres[0] + along[:, None] * dirs[0], points, atol=1e-12)


def test_integrated_view_is_the_view_counted():
    """A depth image rendered at a pose and fused with integrate_depth removes the gain
    of that pose (its cells are the ones the image observed), not of a pose aside."""
    wall = (np.array([[-2, -2, WALL_Z], [2, -2, WALL_Z], [2, 2, WALL_Z], [-2, 2, WALL_Z]]),
            np.array([[0, 1, 2], [0, 2, 3]]))  # fmt: skip
    T = look_at([0.2, 0.1, 0.0], [0.35, 0.1, WALL_Z])
    other = look_at([-0.5, -0.3, 0.0], [-0.6, -0.3, WALL_Z])
    depth = render_depth(*wall, T, K, SIZE)
    assert (depth > 0).all()
    points, _ = depth_points(depth, K, T, depth_scale=1.0)
    np.testing.assert_allclose(points[:, 2], WALL_Z, atol=1e-9)
    m = GPMap(resolution=RES, block_size=BLOCK, dtype="float64")
    m.integrate_depth(render_depth(*wall, other, K, SIZE), K, other, depth_scale=1.0)
    # Without the visibility weights every cell to max_range (or to a hit) counts fully.
    opts = dict(max_range=0.8, stride=2, visibility=False)
    before = view_gain(m, [T, other], K, SIZE, **opts)
    m.integrate_depth(depth, K, T, depth_scale=1.0)
    after = view_gain(m, [T, other], K, SIZE, **opts)
    assert after[0] < 0.3 * before[0]
    assert after[1] == pytest.approx(before[1], rel=0.05)


def test_mixin_and_batching_agree(wall_map, monkeypatch):
    assert issubclass(GPMap, ViewPlanning)
    m = GPMap(resolution=RES, block_size=BLOCK, dtype="float64")
    m.integrate_depth(wall_depth(), K, np.eye(4), depth_scale=1.0)
    poses = [pose(a, (0.01 * a / 10, 0, 0)) for a in range(0, 180, 20)]
    whole = m.view_gain(poses, K, SIZE, max_range=0.8, stride=2)
    import gpmap3d.nbv as nbv

    monkeypatch.setattr(nbv, "_BATCH_SAMPLES", 50)  # one view per batch
    np.testing.assert_allclose(view_gain(m, poses, K, SIZE, max_range=0.8, stride=2), whole)
    np.testing.assert_allclose(
        [view_gain(m, T, K, SIZE, max_range=0.8, stride=2)[0] for T in poses], whole
    )


def test_touch_gain_is_the_gpis_variance():
    from gpmap3d.gpis import GPIS

    assert issubclass(GPIS, TouchPlanning)
    d = np.random.default_rng(0).normal(size=(200, 3))
    d[:, 2] = np.abs(d[:, 2])  # only the upper half seen
    g = GPIS(num_inducing=40, seed=0).fit(d / np.linalg.norm(d, axis=1, keepdims=True))
    q = np.array([[0, 0, 1.0], [0, 0, -1.0], [1.0, 0, 0], [0.0, 0.7, -0.7]])
    var = g.predict(q).var
    np.testing.assert_array_equal(g.touch_gain(q), var)
    np.testing.assert_array_equal(touch_gain(g, q), var)
    order = g.touch_ranking(q)
    assert list(order) == list(np.argsort(-var, kind="stable"))
    assert order[0] in (1, 3)  # the unseen lower half is the least certain


def test_ranking_is_descending_and_stable():
    assert ranking([1.0, 3.0, 3.0, 0.5]).tolist() == [1, 2, 0, 3]


BAD = [
    (dict(poses=np.eye(3)), "poses"),
    (dict(poses=np.full((4, 4), np.nan)), "NaN"),
    (dict(poses=np.diag([1.0, 1.0, 2.0, 1.0])), "rotation"),
    (dict(K=np.diag([-1.0, 1.0, 1.0])), "fx, fy > 0"),
    (dict(K=np.eye(2)), "3×3"),
    (dict(image_size=(12.0, 8.0)), "two integers"),
    (dict(image_size=(12,)), "two integers"),
    (dict(image_size=(0, 8)), "image_size"),
    (dict(max_range=0.0), "max_range"),
    (dict(stride=0), "stride"),
    (dict(measure="mutual"), "measure"),
    (dict(bounds=[[0, 0, 0], [0, 1, 1]]), "bounds"),
    (dict(behind=-1.0), "behind"),
    (dict(measurement_variance=1e9), "measurement_variance"),
]


@pytest.mark.parametrize(("change", "match"), BAD)
def test_bad_input(wall_map, change, match):
    args = dict(poses=np.eye(4), K=K, image_size=SIZE, max_range=0.8, stride=4)
    args.update(change)
    extra = {k: args.pop(k) for k in ("measure", "bounds", "behind", "measurement_variance")
             if k in args}  # fmt: skip
    with pytest.raises(InputError, match=match):
        view_gain(wall_map, args["poses"], args["K"], args["image_size"],
                  max_range=args["max_range"], stride=args["stride"], **extra)  # fmt: skip


# --------------------------------------------------------------------- CLI
def test_cli_ranks_like_view_gain(wall_map, tmp_path, capsys):
    path = wall_map.save(tmp_path / "wall.gpmap")
    T1, T2 = pose(180.0, (0.1, 0.2, 0.0)), np.eye(4)
    q = [0.0, 1.0, 0.0, 0.0]  # 180° about y, as (qx, qy, qz, qw)
    text = (
        "# candidates\n"
        + " ".join(map(str, T2.ravel())) + "\n\n"
        + "0.1 0.2 0.0 " + " ".join(map(str, q)) + "  # turned around\n"
        + "17.5 0.6 0 0 0 0 0 1\n"
    )  # fmt: skip
    cand = tmp_path / "poses.txt"
    cand.write_text(text)
    poses = read_poses(cand)
    np.testing.assert_allclose(poses[1], T1, atol=1e-12)
    np.testing.assert_allclose(poses[2, :3, 3], [0.6, 0, 0])
    k = ["--K", "12", "14", "5", "3", "--size", "12", "8", "--max-range", "0.8", "--stride", "2"]
    assert main(["nbv", str(path), "--candidates", str(cand), *k]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].split() == ["rank", "index", "gain", "x", "y", "z"]
    rows = [line.split("\t") for line in lines[1:]]
    gains = view_gain(wall_map, poses, K, SIZE, max_range=0.8, stride=2)
    assert [int(r[1]) for r in rows] == list(ranking(gains))
    for r in rows:
        i = int(r[1])
        assert float(r[2]) == pytest.approx(gains[i], rel=1e-5)
        np.testing.assert_allclose([float(x) for x in r[3:]], poses[i, :3, 3], atol=1e-4)
    assert main(["nbv", str(path), "--candidates", str(cand), *k, "--top", "1"]) == 0
    assert len(capsys.readouterr().out.strip().splitlines()) == 2
    assert main(["nbv", str(path), "--candidates", str(cand), *k, "--explore"]) == 0
    rows = [line.split("\t") for line in capsys.readouterr().out.strip().splitlines()[1:]]
    explore = view_gain(wall_map, poses, K, SIZE, max_range=0.8, stride=2, visibility=False)
    assert [int(r[1]) for r in rows] == list(ranking(explore))
    assert float(rows[0][2]) == pytest.approx(explore.max(), rel=1e-5)


def test_exploration_mode_prefers_unknown_space():
    """visibility=False counts every cell to the hit or max_range: the more scans of a
    wall, the less its view gains, and a view into unknown space gains the most."""
    c = [np.eye(4), pose(0.0, (0.3, 0.0, 0.0)), pose(180.0)]
    gains = []
    for n in (1, 3):
        m = GPMap(resolution=RES, block_size=BLOCK, dtype="float64")
        for _ in range(n):
            m.integrate_depth(wall_depth(), K, np.eye(4), depth_scale=1.0)
        gains.append(view_gain(m, c, K, SIZE, max_range=0.8, stride=2, visibility=False))
    assert list(ranking(gains[1])) == [2, 1, 0]
    assert gains[1][0] < gains[0][0]


@pytest.mark.parametrize(
    ("text", "match"),
    [("1 2 3\n", "3 values"), ("1 2 3 0 0 0 0\n", "quaternion is zero"), ("# none\n", "no pose"),
     ("1 2 x 0 0 0 1\n", "not all numbers")],
)  # fmt: skip
def test_cli_bad_candidates(wall_map, tmp_path, capsys, text, match):
    path = wall_map.save(tmp_path / "wall.gpmap")
    cand = tmp_path / "poses.txt"
    cand.write_text(text)
    assert main(["nbv", str(path), "--candidates", str(cand)]) == 2
    assert match in capsys.readouterr().err


def test_look_at_is_the_opencv_frame():
    T = look_at([1.0, 2.0, 0.5], [0.0, 0.0, 0.5])
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 2], -np.array([1.0, 2.0, 0.0]) / math.sqrt(5))  # +z: ahead
    assert R[:, 0] @ [0, 0, 1] == pytest.approx(0.0)  # x level
    assert R[:, 1] @ [0, 0, 1] == pytest.approx(-1.0)  # y down
