"""Saving and loading maps: round trips, resume, atomic writes, bad files (issue 7)."""

import json
import os
import zipfile

import numpy as np
import pytest

from gpmap3d import GPMap, InputError
from gpmap3d.exceptions import FileFormatError
from gpmap3d.io import mapfile

from .conftest import BS, HP, RES


def make(update="cell", cap=60):
    return GPMap(RES, BS, hyperparameters=HP, max_points_per_gp=cap, update=update, seed=3)


def assert_same_map(a: GPMap, b: GPMap):
    assert a.n_blocks == b.n_blocks and a.n_updates == b.n_updates
    np.testing.assert_array_equal(a.block_keys, b.block_keys)
    ca, cb = a.cells(), b.cells()
    np.testing.assert_array_equal(ca.xyz, cb.xyz)
    np.testing.assert_array_equal(ca.mean, cb.mean)
    np.testing.assert_array_equal(ca.var, cb.var)


@pytest.mark.parametrize("update", ["cell", "block"])
def test_round_trip_is_exact(tmp_path, small_scans, update):
    m = make(update)
    for p, o in small_scans[:2]:
        m.update(p, o)
    path = m.save(tmp_path / "map.gpmap")
    back = GPMap.load(path)
    assert back.hyperparameters == m.hyperparameters and back.update_mode == update
    assert back.kernel.spec == m.kernel.spec and back.max_points_per_gp == m.max_points_per_gp
    assert_same_map(m, back)


@pytest.mark.parametrize("update", ["cell", "block"])
def test_resume_equals_unbroken_run(tmp_path, small_scans, update):
    """Scans 1-2, save, load, scans 3..: the same map, bit for bit, as without the break."""
    whole = make(update)
    for p, o in small_scans:
        whole.update(p, o)
    first = make(update)
    for p, o in small_scans[:2]:
        first.update(p, o)
    first.save(tmp_path / "half.gpmap")
    resumed = GPMap.load(tmp_path / "half.gpmap")
    for p, o in small_scans[2:]:
        resumed.update(p, o)
    assert_same_map(whole, resumed)


def test_failed_save_leaves_previous_file_intact(tmp_path, small_scans, monkeypatch):
    m = make()
    m.update(*small_scans[0])
    path = m.save(tmp_path / "map.gpmap")
    before = path.read_bytes()
    m.update(*small_scans[1])

    def broken_savez(fh, **members):  # writes part of the archive, then dies
        fh.write(b"PK\x03\x04 half an archive")
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(mapfile.np, "savez", broken_savez)
    with pytest.raises(RuntimeError, match="disk on fire"):
        m.save(path)
    assert path.read_bytes() == before
    assert [f.name for f in tmp_path.iterdir()] == ["map.gpmap"]  # no temporary left behind
    assert GPMap.load(path).n_updates == 1


def test_save_into_missing_directory(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        make().save(tmp_path / "nope" / "map.gpmap")


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write into read-only directories")
def test_save_into_read_only_directory(tmp_path):
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o500)
    try:
        with pytest.raises(InputError, match="not writable"):
            make().save(d / "map.gpmap")
    finally:
        d.chmod(0o700)


def test_truncated_corrupted_and_foreign_files(tmp_path, small_scans):
    m = make()
    m.update(*small_scans[0])
    good = m.save(tmp_path / "map.gpmap").read_bytes()
    cases = {
        "truncated": good[: len(good) // 2],
        "corrupted": good[:100] + bytes(200) + good[300:],
        "foreign": b"ply\nformat ascii 1.0\nend_header\n",
        "empty": b"",
    }
    for name, data in cases.items():
        p = tmp_path / f"{name}.gpmap"
        p.write_bytes(data)
        with pytest.raises(FileFormatError):
            GPMap.load(p)
    with pytest.raises(FileFormatError, match="no such map file"):
        GPMap.load(tmp_path / "missing.gpmap")


def _rewrite(src, dst, header_change=None, arrays_change=None, **savez_kw):
    with np.load(src, allow_pickle=False) as z:
        header = json.loads(bytes(z["header"]).decode())
        arrays = {k: z[k] for k in z.files if k != "header"}
    header.update(header_change or {})
    arrays.update(arrays_change or {})
    members = {"header": np.frombuffer(json.dumps(header).encode(), dtype=np.uint8), **arrays}
    with open(dst, "wb") as fh:
        np.savez(fh, **members)


def test_versions_and_inconsistent_contents(tmp_path, small_scans):
    m = make()
    m.update(*small_scans[0])
    src = m.save(tmp_path / "map.gpmap")
    newer = tmp_path / "newer.gpmap"
    _rewrite(src, newer, {"version": mapfile.VERSION + 1})
    with pytest.raises(FileFormatError, match="newer than this gpmap3d reads"):
        GPMap.load(newer)
    other = tmp_path / "other.gpmap"
    _rewrite(src, other, {"format": "something-else"})
    with pytest.raises(FileFormatError, match="not a gpmap3d map"):
        GPMap.load(other)
    bad_shape = tmp_path / "shape.gpmap"
    _rewrite(src, bad_shape, arrays_change={"lam": np.ones((2, 3))})
    with pytest.raises(FileFormatError, match="'lam' has shape"):
        GPMap.load(bad_shape)
    nan = tmp_path / "nan.gpmap"
    with np.load(src) as z:
        lam = z["lam"].copy()
    lam[0, 0] = np.nan
    _rewrite(src, nan, arrays_change={"lam": lam})
    with pytest.raises(FileFormatError, match="NaN"):
        GPMap.load(nan)


def test_loading_never_unpickles(tmp_path, small_scans):
    m = make()
    m.update(*small_scans[0])
    src = m.save(tmp_path / "map.gpmap")
    evil = tmp_path / "evil.gpmap"
    _rewrite(src, evil, arrays_change={"codes": np.array([object()], dtype=object)})
    with pytest.raises(FileFormatError):
        GPMap.load(evil)
    assert zipfile.is_zipfile(src)  # the documented layout: a plain .npz archive


@pytest.mark.parametrize("update", ["cell", "block"])
def test_crop_keeps_the_region_and_spills_the_rest(tmp_path, small_scans, update):
    m = make(update)
    for p, o in small_scans[:2]:
        m.update(p, o)
    before = m.cells()
    n0, bytes0 = m.n_blocks, m.nbytes
    lo = before.xyz.min(0)
    mid = 0.5 * (lo + before.xyz.max(0))
    hi = np.array([mid[0], 10.0, 10.0])
    dropped = m.crop(lo - 1.0, hi, spill=tmp_path / "outside.gpmap")
    assert 0 < dropped < n0 and m.n_blocks == n0 - dropped and m.nbytes < bytes0
    corner = m.block_keys * m.block_size
    assert (corner[:, 0] < hi[0]).all()
    # Kept cells are unchanged; dropped ones are back at the prior here ...
    q = m.query(before.xyz)
    inside = np.isin(
        np.floor(before.xyz / m.block_size).astype(int).view([("", int)] * 3).ravel(),
        m.block_keys.view([("", int)] * 3).ravel(),
    )
    np.testing.assert_array_equal(q.mean[inside], before.mean[inside])
    np.testing.assert_array_equal(q.var[~inside], m.prior_variance)
    # ... and kept, with their values, in the spill file.
    spilled = GPMap.load(tmp_path / "outside.gpmap")
    assert spilled.n_blocks == dropped
    s = spilled.query(before.xyz[~inside])
    np.testing.assert_array_equal(s.mean, before.mean[~inside])
    # Mapping goes on after a crop.
    assert m.update(*small_scans[2]).last_update_.n_blocks > 0


def test_crop_rejects_bad_boxes():
    with pytest.raises(InputError, match="crop box"):
        make().crop([0, 0, 0], [-1, 1, 1])
