"""Merging maps and forgetting (issue 14 items 5 and 6), against closed forms."""

import numpy as np
import pytest

from gpmap3d import GPMap, InputError
from gpmap3d.bcm import BlockState, CellState
from gpmap3d.cli import main
from gpmap3d.datasets import synthetic as sy

from .conftest import BS, HP, RES


def new_map(update="cell", **kw) -> GPMap:
    return GPMap(
        RES, BS, dtype="float64", hyperparameters=HP, update=update, max_points_per_gp=None, **kw
    )


def info(m: GPMap) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Block code → the state's arrays of that block (ξ and λ, or ξ̃ and Λ̃)."""
    arrays = m._blocks.to_arrays()
    a, b = [k for k in arrays if k != "codes"]
    return {int(c): (arrays[a][i], arrays[b][i]) for i, c in enumerate(arrays["codes"])}


@pytest.mark.parametrize("update", ["cell", "block"])
def test_merge_of_disjoint_scan_sets_equals_the_map_of_all_scans(update, small_scans):
    ref = new_map(update)
    for scan in small_scans:
        ref.update(*scan)
    a, b = new_map(update), new_map(update)
    a.update(*small_scans[0])
    for scan in small_scans[1:]:
        b.update(*scan)
    b_before = info(b)
    assert a.merge(b) is a
    assert a.n_updates == 3 and set(info(a)) == set(info(ref))
    xyz = ref.cells().xyz
    got, want = a.predict(xyz), ref.predict(xyz)
    np.testing.assert_allclose(got.mean, want.mean, rtol=1e-9, atol=1e-9 * np.abs(want.mean).max())
    np.testing.assert_allclose(got.var, want.var, rtol=1e-9)
    for code, (x, y) in info(b).items():  # the other map is not changed
        np.testing.assert_array_equal(x, b_before[code][0])
        np.testing.assert_array_equal(y, b_before[code][1])
    assert len(a.calibration.xyz) == len(ref.calibration.xyz)  # pooled, under the capacity
    assert a.calibration.n_seen == ref.calibration.n_seen


def test_merge_refuses_incompatible_maps(small_scans):
    a = new_map()
    a.update(*small_scans[0])
    with pytest.raises(InputError, match=r"resolution: 0\.004 here, 0\.002 there"):
        a.merge(GPMap(RES / 2, BS, hyperparameters=HP))
    with pytest.raises(InputError, match="hyperparameters"):
        a.merge(GPMap(RES, BS, hyperparameters={**HP, "noise_std": 1e-3}))
    with pytest.raises(InputError, match="update"):
        a.merge(new_map("block"))
    with pytest.raises(InputError, match="into itself"):
        a.merge(a)
    with pytest.raises(InputError, match="only merge a GPMap"):
        a.merge("map.gpmap")


def test_a_broken_merge_leaves_the_map_as_before(small_scans, monkeypatch):
    a, b = new_map(), new_map()
    a.update(*small_scans[0])
    b.update(*small_scans[1])
    before, n_cal = info(a), len(a.calibration.xyz)

    def broken(*args):
        raise MemoryError

    monkeypatch.setattr(CellState, "absorb", broken)
    with pytest.raises(MemoryError):
        a.merge(b)
    assert info(a).keys() == before.keys() and a.n_updates == 1
    for code, (x, y) in info(a).items():
        np.testing.assert_array_equal(x, before[code][0])
        np.testing.assert_array_equal(y, before[code][1])
    assert len(a.calibration.xyz) == n_cal


def test_merge_command(tmp_path, small_scans, capsys):
    a, b = new_map(), new_map()
    a.update(*small_scans[0])
    b.update(*small_scans[1])
    a.save(tmp_path / "a.gpmap")
    b.save(tmp_path / "b.gpmap")
    out = tmp_path / "c.gpmap"
    assert (
        main(["merge", str(tmp_path / "a.gpmap"), str(tmp_path / "b.gpmap"), "--out", str(out)])
        == 0
    )
    c = GPMap.load(out)
    a.merge(b)
    assert c.n_updates == 2 and info(c).keys() == info(a).keys()
    xyz = a.cells().xyz
    np.testing.assert_array_equal(c.predict(xyz).mean, a.predict(xyz).mean)
    other = GPMap(RES / 2, BS, hyperparameters=HP)
    other.update(*small_scans[1])
    other.save(tmp_path / "d.gpmap")
    capsys.readouterr()
    args = ["merge", str(tmp_path / "a.gpmap"), str(tmp_path / "d.gpmap"), "--out", str(out)]
    assert main(args) == 2
    assert "resolution" in capsys.readouterr().err


@pytest.mark.parametrize("update", ["cell", "block"])
def test_forgetting_is_exponential_in_information_form(update, small_scans):
    """With keep = 1 − ρ: blocks the second scan touches hold keep·(scan 1's information)
    + scan 2's; the others hold scan 1's alone (closed form against single-scan maps)."""
    rho = 0.4
    one, two = new_map(update), new_map(update)
    one.update(*small_scans[0])
    two.update(*small_scans[1])
    m = new_map(update, forgetting=rho)
    m.update(*small_scans[0]).update(*small_scans[1])
    i1, i2, got = info(one), info(two), info(m)
    assert set(got) == set(i1) | set(i2)
    n = next(iter(got.values()))[0].shape[0]
    prior = (
        (np.zeros(n), np.full(n, 1 / m.prior_variance))
        if update == "cell"
        else (
            np.zeros(n),
            np.tril(np.eye(n)),  # the stored lower triangle of Λ̃ = I
        )
    )
    for code, (x, y) in got.items():
        ex = [i1.get(code, prior), i2.get(code, prior)]
        keep = 1 - rho if code in i2 else 1.0
        want_x = keep * ex[0][0] + ex[1][0]
        want_y = prior[1] + keep * (ex[0][1] - prior[1]) + (ex[1][1] - prior[1])
        if update == "block":
            y = np.tril(y)
            want_y = np.tril(want_y)
        np.testing.assert_allclose(x, want_x, rtol=1e-10, atol=1e-12 * np.abs(want_x).max())
        np.testing.assert_allclose(y, want_y, rtol=1e-10, atol=1e-10)
    assert (m.forgetting, GPMap(RES, BS).forgetting) == (rho, 0.0)
    with pytest.raises(InputError, match=r"forgetting.*\[0, 1\)"):
        GPMap(RES, BS, forgetting=1.0)


def _box_scans(scene, n):
    rng = np.random.default_rng(0)
    origins = [
        (0.12 * np.cos(a), 0.12 * np.sin(a), 0.25) for a in np.linspace(0, 2 * np.pi, n + 1)[:-1]
    ]
    return [
        sy.scan(scene, o, target=(0, 0, 0), n_rays=(40, 40), noise_std=2e-4, rng=rng)
        for o in origins
    ]


def test_a_box_that_moved_away_fades_with_forgetting_and_stays_without():
    """A 4 cm box on a floor, scanned six times, is taken away; six scans of the bare
    floor follow. With forgetting 0.5 the box's centre turns free and its top leaves the
    mesh; the static field (forgetting 0) keeps both, unless the occupancy also weighs
    the rays, which now cross the empty place (as OctoMap's would)."""
    floor = sy.Box((0.0, 0.0, -0.005), (0.12, 0.12, 0.005))
    box = sy.Box((0.0, 0.0, 0.02), (0.02, 0.02, 0.02))
    centre = np.array([[0.0, 0.0, 0.02]])
    result = {}
    for rho, rays in ((0.0, False), (0.5, True), (0.0, True)):
        m = GPMap(RES, BS, forgetting=rho, ray_evidence=rays)
        for scan in _box_scans(sy.Scene((floor, box)), 6):
            m.update(*scan)
        assert m.occupancy(centre)[0] > 0.7  # the box is mapped
        for scan in _box_scans(sy.Scene((floor,)), 6):
            m.update(*scan)
        v = m.mesh().vertices
        top = (np.abs(v[:, 2] - 0.04) < 0.004) & (np.abs(v[:, :2]).max(axis=1) < 0.015)
        result[rho, rays] = m.occupancy(centre)[0], int(top.sum())
    assert result[0.0, False][0] > 0.8 and result[0.0, False][1] > 20
    assert result[0.5, True][0] < 0.45 and result[0.5, True][1] == 0
    assert result[0.0, True][0] < 0.45 and result[0.0, True][1] > 20


def test_forgetting_survives_save_and_load(tmp_path, small_scans):
    m = new_map(forgetting=0.25)
    m.update(*small_scans[0])
    m.save(tmp_path / "m.gpmap")
    back = GPMap.load(tmp_path / "m.gpmap")
    assert back.forgetting == 0.25
    back.update(*small_scans[1])
    m.update(*small_scans[1])
    for code, (x, _) in info(m).items():
        np.testing.assert_array_equal(info(back)[code][0], x)


def test_state_absorb_and_forget_are_their_closed_forms(rng):
    """The two new state operations on hand-made information (cell and block states)."""
    import torch

    from .test_bcm import prior_args

    kernel, theta, offsets, k0 = prior_args()
    q = offsets.shape[0]
    for cls in (CellState, BlockState):
        s, o = cls.at_prior(kernel, theta, offsets, k0), cls.at_prior(kernel, theta, offsets, k0)
        s.extend(2)
        o.extend(1)
        if cls is CellState:
            for st in (s, o):
                st.add(
                    np.arange(len(st)),
                    torch.as_tensor(rng.normal(size=(len(st), q))),
                    torch.as_tensor(rng.uniform(1, 2, (len(st), q))),
                )
        else:
            for st in (s, o):
                st.add(
                    np.arange(len(st)),
                    torch.as_tensor(rng.normal(size=(len(st), q, 3))),
                    torch.as_tensor(rng.normal(size=(len(st), q))),
                )
        a0, b0 = (v.copy() for v in s.to_arrays().values())
        ao, bo = (v for v in o.to_arrays().values())
        s.absorb(np.array([1]), o, np.array([0]))
        a1, b1 = s.to_arrays().values()
        prior = 1 / k0 if cls is CellState else np.tril(np.eye(q))
        np.testing.assert_allclose(a1[1], a0[1] + ao[0], rtol=1e-12)
        np.testing.assert_allclose(b1[1], b0[1] + bo[0] - prior, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(a1[0], a0[0])
        s.forget(np.array([0]), 0.3)
        a2, b2 = s.to_arrays().values()
        np.testing.assert_allclose(a2[0], 0.3 * a0[0], rtol=1e-12)
        np.testing.assert_allclose(b2[0], prior + 0.3 * (b0[0] - prior), rtol=1e-12, atol=1e-12)
