"""Map files checked for values, members and header fields (issue 17, items 3 and 6).

Each hostile file is a valid map file with one thing changed, rewritten member by member
(:func:`rewrite`); every one must be refused with a :class:`FileFormatError` that says
what is wrong, before a map is built.
"""

import io
import json
import tracemalloc
import zipfile

import numpy as np
import pytest

from gpmap3d import GPMap
from gpmap3d.blocks import decode
from gpmap3d.exceptions import FileFormatError
from gpmap3d.io import mapfile

from .conftest import BS, HP, RES


@pytest.fixture(scope="module")
def saved(tmp_path_factory, small_scans):
    """A saved map of each update mode (a few dozen blocks)."""
    d = tmp_path_factory.mktemp("maps")
    out = {}
    for mode in ("cell", "block"):
        m = GPMap(
            RES, BS, dtype="float64", hyperparameters=HP, update=mode, max_points_per_gp=60, seed=3
        )
        m.update(small_scans[0][0][:40], small_scans[0][1])
        out[mode] = (m.save(d / f"{mode}.gpmap"), m.prior_variance)
    return out


def members(path) -> tuple[dict, dict[str, np.ndarray]]:
    """The header and arrays of a map file, read with NumPy (an independent reader)."""
    with np.load(path, allow_pickle=False) as z:
        header = json.loads(bytes(z["header"]).decode())
        return header, {k: z[k].copy() for k in z.files if k != "header"}


def rewrite(path, header, arrays, *, compression=zipfile.ZIP_STORED, extra=None):
    """Write ``header`` and ``arrays`` as a map file (``extra``: raw members by name)."""
    blob = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    with zipfile.ZipFile(path, "w", compression=compression) as z:
        for name, arr in {"header": blob, **arrays}.items():
            with z.open(f"{name}.npy", "w") as fh:
                np.lib.format.write_array(fh, np.asarray(arr), allow_pickle=False)
        for name, raw in (extra or {}).items():
            z.writestr(name, raw)
    return path


def refused(path, match):
    with pytest.raises(FileFormatError, match=match):
        GPMap.load(path)


def test_unchanged_rewrite_loads(tmp_path, saved):
    """The rewriting itself keeps a map loadable, bit for bit (so the refusals below are
    caused by the change alone)."""
    for mode, (src, _) in saved.items():
        header, arrays = members(src)
        a = GPMap.load(src)
        b = GPMap.load(rewrite(tmp_path / f"{mode}.gpmap", header, arrays))
        np.testing.assert_array_equal(a.cells().var, b.cells().var)


@pytest.mark.parametrize("value", [0.0, -1.0, "half"])
def test_cell_precision_below_the_prior_is_refused(tmp_path, saved, value):
    """λ = 1/σ² only grows from λ0 = 1/prior variance: λ = 0 would give an infinite
    variance, λ < 0 a negative one, λ just below λ0 a variance above the prior."""
    src, prior_var = saved["cell"]
    header, arrays = members(src)
    lam = arrays["lam"]
    lam[3, 7] = 0.5 / prior_var if value == "half" else value
    refused(rewrite(tmp_path / "lam.gpmap", header, {**arrays, "lam": lam}), "below the prior")


def test_cell_precision_at_the_prior_loads(tmp_path, saved):
    """A block at exactly the prior (never informed) is valid, and predicts the prior
    variance: the bound is not too tight."""
    src, prior_var = saved["cell"]
    header, arrays = members(src)
    arrays["lam"][0, :] = 1.0 / prior_var
    arrays["xi"][0, :] = 0.0
    m = GPMap.load(rewrite(tmp_path / "prior.gpmap", header, arrays))
    centres = m.grid.cell_centres(decode(arrays["codes"][:1]))[0]
    pred = m.predict(centres)
    np.testing.assert_allclose(pred.var, prior_var, rtol=1e-12)
    np.testing.assert_array_equal(pred.mean, 0.0)


@pytest.mark.parametrize("value", [0.0, -2.0, 0.5])
def test_block_information_below_the_prior_is_refused(tmp_path, saved, value):
    """Λ̃ = I + Σ U Uᵀ: a diagonal below 1 (0 makes the factorisation fail) is refused."""
    src, _ = saved["block"]
    header, arrays = members(src)
    lam_w = arrays["lam_w"]
    lam_w[2, 5, 5] = value
    refused(rewrite(tmp_path / "lamw.gpmap", header, {**arrays, "lam_w": lam_w}), "diagonal")


@pytest.mark.parametrize("codes", ["negative", "duplicate"])
def test_block_codes_out_of_range_or_repeated(tmp_path, saved, codes):
    src, _ = saved["cell"]
    header, arrays = members(src)
    c = arrays["codes"]
    if codes == "negative":
        c[1] = -5
    else:
        c[1] = c[0]
    refused(rewrite(tmp_path / "codes.gpmap", header, arrays), "out of range|duplicate")


def test_unknown_members_are_refused(tmp_path, saved):
    src, _ = saved["cell"]
    header, arrays = members(src)
    refused(
        rewrite(tmp_path / "extra.gpmap", header, {**arrays, "payload": np.zeros(3)}),
        "unknown map members",
    )
    refused(
        rewrite(tmp_path / "raw.gpmap", header, arrays, extra={"notes.txt": b"hi"}),
        "not a gpmap3d map file",
    )


def test_oversized_member_is_refused_before_it_is_read(tmp_path, saved):
    """A 3 MB ``codes`` member for K block codes (K·8 bytes) is refused by its size in the
    ZIP directory: its contents (not even a valid array here) are never parsed."""
    src, _ = saved["cell"]
    header, arrays = members(src)
    codes = arrays.pop("codes")
    p = rewrite(tmp_path / "big.gpmap", header, arrays, extra={"codes.npy": bytes(3 << 20)})
    assert len(codes) * 8 < 3 << 20
    refused(p, "more than its header allows")


def test_compressed_bomb_is_refused_without_inflating(tmp_path, saved):
    """A deflated member of 32 MB of zeros (~32 kB on disk) whose header declares 3 GB:
    refused (map files store their members uncompressed) before it is inflated, even
    though the header's block count allows that size; loading allocates next to nothing."""
    src, _ = saved["cell"]
    header, _ = members(src)
    header["n_blocks"] = (3 << 30) // 8
    bomb = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        bomb, {"descr": "<i8", "fortran_order": False, "shape": (header["n_blocks"],)}
    )
    p = tmp_path / "bomb.gpmap"
    blob = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    with zipfile.ZipFile(p, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr(zipfile.ZipInfo("header.npy"), _npy_bytes(blob), zipfile.ZIP_STORED)
        info = zipfile.ZipInfo("codes.npy")
        info.compress_type = zipfile.ZIP_DEFLATED
        with z.open(info, "w", force_zip64=True) as fh:
            fh.write(bomb.getvalue())
            chunk = bytes(1 << 20)
            for _ in range(32):
                fh.write(chunk)
    assert p.stat().st_size < 1 << 20
    tracemalloc.start()
    try:
        refused(p, "compressed")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 8 << 20


def _npy_bytes(arr) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, arr)
    return buf.getvalue()


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("n_updates", "abc", "'n_updates' must be a JSON int"),
        ("n_updates", 1.5, "'n_updates' must be a JSON int"),
        ("n_updates", True, "'n_updates' must be a JSON int"),
        ("n_updates", -1, "'n_updates' is -1"),
        ("n_updates", 0, "blocks but no update"),
        ("n_blocks", "3", "'n_blocks' must be a JSON int"),
        ("cells_per_block", None, "'cells_per_block' must be a JSON int"),
        ("rng_state", 5, "'rng_state' must be a JSON dict"),
        ("rng_state", {"bit_generator": "nope"}, "invalid map parameters"),
        ("params", [], "'params' must be a JSON dict"),
        ("surprise", 1, "unknown map header fields"),
    ],
)
def test_malformed_header_fields(tmp_path, saved, field, value, match):
    src, _ = saved["cell"]
    header, arrays = members(src)
    header[field] = value
    refused(rewrite(tmp_path / "h.gpmap", header, arrays), match)


@pytest.mark.parametrize("field", ["n_updates", "rng_state", "n_blocks", "params"])
def test_missing_header_fields(tmp_path, saved, field):
    src, _ = saved["cell"]
    header, arrays = members(src)
    del header[field]
    refused(rewrite(tmp_path / "h.gpmap", header, arrays), f"no '{field}'")


def test_params_of_another_type_are_a_file_error(tmp_path, saved):
    src, _ = saved["cell"]
    header, arrays = members(src)
    header["params"]["update"] = {"a": 1}  # unhashable: was a raw TypeError
    refused(rewrite(tmp_path / "u.gpmap", header, arrays), "unknown update mode")
    header["params"]["update"] = "cell"
    header["params"]["hyperparameters"] = {"sigma_f": "abc"}
    refused(rewrite(tmp_path / "hp.gpmap", header, arrays), "invalid map parameters")


@pytest.mark.parametrize(
    "content",
    [b"ply\nformat ascii 1.0\nelement vertex 0\nend_header\n", b"1 2 3\n4 5 6\n", b""],
)
def test_other_files_are_named_as_such_not_as_pickles(tmp_path, content):
    """A PLY or text file given to GPMap.load: the message says it is not a map file, and
    does not send the user to NumPy's allow_pickle."""
    p = tmp_path / "scan.ply"
    p.write_bytes(content)
    with pytest.raises(FileFormatError, match="not a gpmap3d map file") as e:
        GPMap.load(p)
    assert "pickle" not in str(e.value)


def test_read_map_file_returns_checked_arrays(saved):
    """read_map_file (without building a map) gives the arrays a NumPy read gives."""
    for src, _ in saved.values():
        header, arrays = mapfile.read_map_file(src)
        h2, a2 = members(src)
        assert header == h2 and arrays.keys() == a2.keys()
        for k in arrays:
            np.testing.assert_array_equal(arrays[k], a2[k])
