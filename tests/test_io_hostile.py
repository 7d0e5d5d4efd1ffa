"""Hostile files the fuzzing of issue 17 (item 7) found: each raised something other than
a FileFormatError before (a 1 TiB allocation, AttributeError, TypeError, ...); kept as
fixed cases so they cannot come back."""

import io
import struct
import zipfile

import numpy as np
import pytest

from gpmap3d.exceptions import FileFormatError
from gpmap3d.io import read_occupancy, read_points, read_sequence


def npy(header: str, data: bytes = b"") -> bytes:
    text = header.ljust(117) + "\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(text)) + text.encode() + data


POINT_FILES = {
    # A header that declares 1e11 rows: plyfile allocated 1.09 TiB (MemoryError).
    "ascii rows": (
        ".ply",
        b"ply\nformat ascii 1.0\nelement vertex 100000000000\nproperty float x\n"
        b"property float y\nproperty float z\nend_header\n0 0 0\n",
        "declares 100000000000 rows",
    ),
    "binary rows": (
        ".ply",
        b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000\nproperty double x\n"
        b"property double y\nproperty double z\nend_header\n" + bytes(24),
        "declares 1000000 rows",
    ),
    "negative count": (
        ".ply",
        b"ply\nformat ascii 1.0\nelement vertex -3\nproperty float x\nend_header\n",
        "negative count",
    ),
    "unknown type": (
        ".ply",
        b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float128 x\n"
        b"end_header\n" + bytes(16),
        "malformed PLY header",
    ),
    # NumPy allocated the declared 7.3 TiB before reading (MemoryError).
    "npy shape": (
        ".npy",
        npy("{'descr': '<f8', 'fortran_order': False, 'shape': (1000000000000,), }"),
        "more than the",
    ),
    "npy truncated": (
        ".npy",
        npy("{'descr': '<f8', 'fortran_order': False, 'shape': (2, 3), }", bytes(40)),
        "truncated",
    ),
    "npy header syntax": (
        ".npy",
        npy("\x00'descr': '<f8', 'fortran_order': False, 'shape': (0, 3), }"),
        "malformed .npy header",
    ),
    "npy empty": (".npy", b"", "not a NumPy .npy array"),
    # np.load returned an NpzFile for a ZIP, whose .dtype raised AttributeError.
    "npy that is a zip": (".npy", None, "not a NumPy .npy array"),
}


@pytest.mark.parametrize("case", sorted(POINT_FILES))
def test_hostile_point_files(tmp_path, case):
    suffix, data, match = POINT_FILES[case]
    if data is None:
        buf = io.BytesIO()
        np.savez(buf, a=np.zeros((2, 3)))
        data = buf.getvalue()
    p = tmp_path / f"cloud{suffix}"
    p.write_bytes(data)
    with pytest.raises(FileFormatError, match=match):
        read_points(p)


def test_npy_reader_still_reads_every_layout(tmp_path):
    """The header-checked reader gives NumPy's own result for C, Fortran and big-endian
    arrays, with and without origins."""
    a = np.arange(18, dtype=np.float64).reshape(6, 3)
    for arr in (a, np.asfortranarray(a), a.astype(">f4"), np.hstack([a, a + 1]).astype("<i2")):
        p = tmp_path / "a.npy"
        np.save(p, arr)
        cloud = read_points(p)
        np.testing.assert_array_equal(cloud.points, np.load(p)[:, :3])
        if arr.shape[1] == 6:
            np.testing.assert_array_equal(cloud.origins, np.load(p)[:, 3:])


SEQUENCES = {
    "not utf-8": (b"scans:\n  - points: \x80\x81.npy\n", "not UTF-8"),
    "points not a name": (b"scans:\n  - points: 123\n", "must be a file name"),
    "points a list": (b"scans:\n  - points: [a.npy]\n", "must be a file name"),
    "origin text": (b"scans:\n  - points: s.npy\n    origin: abc\n", "three finite numbers"),
    "origin ragged": (b"scans:\n  - points: s.npy\n    origin: [1, [2, 3]]\n", "three finite"),
    "origin bools": (b"scans:\n  - points: s.npy\n    origin: [true, false, true]\n", "finite"),
    "pose text": (b"scans:\n  - points: s.npy\n    origin: [0, 0, 0]\n    pose: x\n", "4x4"),
    "unhashable key": (b"scans:\n  - {points: s.npy, [1, 2]: 3}\n", "unknown keys|invalid YAML"),
}


@pytest.mark.parametrize("case", sorted(SEQUENCES))
def test_hostile_sequences(tmp_path, case):
    np.save(tmp_path / "s.npy", np.array([[1.0, 2, 3, 0, 0, 0]]))
    data, match = SEQUENCES[case]
    p = tmp_path / "seq.yaml"
    p.write_bytes(data)
    with pytest.raises(FileFormatError, match=match):
        read_sequence(p)


def test_hostile_occupancy_grids(tmp_path):
    p = tmp_path / "g.npz"
    p.write_bytes(b"ply\n")
    with pytest.raises(FileFormatError, match="not an NPZ archive"):
        read_occupancy(p)
    with zipfile.ZipFile(p, "w") as z:
        for k in ("xyz", "mean", "variance", "occupancy", "resolution", "block_size"):
            buf = io.BytesIO()
            np.save(buf, np.zeros(3) if k != "xyz" else np.zeros((2, 3)))
            z.writestr(f"{k}.npy", buf.getvalue())
    with pytest.raises(FileFormatError, match="has shape"):
        read_occupancy(p)
