"""Property-based fuzzing of every reader (issue 17, item 7).

Each test feeds a reader files built from hostile pieces — broken headers, counts far
beyond the data, wrong types, truncated or mutated valid files — and checks two
properties: the reader either returns or raises one of the library's own exceptions
(:class:`gpmap3d.exceptions.GPMapError`), and it returns within a few seconds (no hang,
no allocation driven by a header). Budgets are bounded so the whole file runs in about a
minute on a slow 2-core machine; hypothesis draws new cases on each run. Set
``GPMAP3D_FUZZ_SCALE=10`` (say) to multiply every budget for a deeper local search.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import struct
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gpmap3d import GPMap
from gpmap3d.datasets.stanford import read_conf, read_range_ply
from gpmap3d.exceptions import GPMapError
from gpmap3d.io import read_occupancy, read_points, read_sequence, write_occupancy
from gpmap3d.io.mapfile import read_map_file
from gpmap3d.io.mesh import read_mesh

from .conftest import BS, HP, RES

#: Seconds one reader call may take before it counts as a hang.
HANG = 10


#: Multiplier of every test's number of examples.
SCALE = float(os.environ.get("GPMAP3D_FUZZ_SCALE", "1"))


def budget(n: int):
    return settings(
        max_examples=max(1, round(n * SCALE)),
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )


class Hang(Exception):
    """A reader ran past :data:`HANG` seconds."""


@contextlib.contextmanager
def time_limit(seconds: float):
    if not hasattr(signal, "setitimer"):  # pragma: no cover - not POSIX
        yield
        return

    def fire(signum, frame):
        raise Hang(f"reader still running after {seconds} s")

    old = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def only_library_errors(read, path):
    """Call ``read(path)``: a result or a GPMapError is fine; anything else fails."""
    with time_limit(HANG):
        try:
            return read(path)
        except GPMapError:
            return None


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


# --------------------------------------------------------------------------- pieces
NUMBERS = st.sampled_from(
    ["0", "1", "-2.5", "1e3", "nan", "-inf", "1e400", "3", "7", "0x10", "", "abc", "1,2"]
)
INTS = st.sampled_from(["0", "1", "3", "-1", "-7", "100000000000", "1e3", "x", ""])
COUNTS = st.sampled_from([0, 1, 2, 3, 7, -1, 10**6, 10**12, 2**62, 2**64 + 3])


def joined(parts: st.SearchStrategy, sep: str = " ", max_size: int = 8):
    return st.lists(parts, max_size=max_size).map(sep.join)


def joined_rows(parts: st.SearchStrategy, max_size: int = 6):
    return st.lists(joined(parts), max_size=max_size).map("\n".join)


def mutate(data: bytes, draw) -> bytes:
    """Flip, delete, insert and truncate bytes of ``data``."""
    b = bytearray(data)
    for _ in range(draw(st.integers(0, 6))):
        if not b:
            break
        i = draw(st.integers(0, len(b) - 1))
        op = draw(st.sampled_from(["flip", "delete", "insert", "truncate"]))
        if op == "flip":
            b[i] = draw(st.integers(0, 255))
        elif op == "delete":
            del b[i]
        elif op == "insert":
            b[i:i] = draw(st.binary(max_size=8))
        else:
            del b[i:]
    return bytes(b)


# --------------------------------------------------------------------------- XYZ / CSV
@budget(60)
@given(
    body=st.one_of(
        joined_rows(NUMBERS),
        st.binary(max_size=200).map(lambda b: b.decode("latin-1")),
    ),
    suffix=st.sampled_from([".xyz", ".txt", ".csv"]),
)
def test_text_points(folder, body, suffix):
    p = folder / f"cloud{suffix}"
    p.write_bytes(body.encode("utf-8", errors="surrogateescape"))
    only_library_errors(read_points, p)


# --------------------------------------------------------------------------- NPY
DESCRS = st.sampled_from(["<f8", ">f4", "<i4", "|u1", "|b1", "<c16", "|O", "<U3", "|V8", "<f2"])


@st.composite
def npy_files(draw) -> bytes:
    if draw(st.booleans()):
        arr = np.arange(draw(st.integers(0, 4)) * 3, dtype=np.float64).reshape(-1, 3)
        buf = io.BytesIO()
        np.save(buf, arr)
        return mutate(buf.getvalue(), draw)
    shape = tuple(draw(st.lists(COUNTS.filter(lambda c: c >= 0), max_size=3)))
    header = {
        "descr": draw(DESCRS),
        "fortran_order": draw(st.booleans()),
        "shape": shape,
    }
    text = repr(header) if draw(st.booleans()) else draw(st.text(max_size=40))
    text = text.ljust(((len(text) + 11) // 64 + 1) * 64 - 11) + "\n"
    raw = text.encode("latin-1", errors="replace")
    head = b"\x93NUMPY\x01\x00" + struct.pack("<H", len(raw)) + raw
    return head + draw(st.binary(max_size=120))


@budget(60)
@given(data=npy_files())
def test_npy_points(folder, data):
    p = folder / "cloud.npy"
    p.write_bytes(data)
    only_library_errors(read_points, p)


# --------------------------------------------------------------------------- PCD
@st.composite
def pcd_files(draw) -> bytes:
    fields = draw(
        st.lists(st.sampled_from(["x", "y", "z", "rgb", "x", "_"]), min_size=0, max_size=5)
    )
    n = len(fields) + draw(st.integers(-1, 1))
    lines = [
        "VERSION 0.7",
        "FIELDS " + " ".join(fields),
        "SIZE "
        + " ".join(draw(st.sampled_from(["4", "8", "1", "3", "0", "-4"])) for _ in range(n)),
        "TYPE " + " ".join(draw(st.sampled_from(["F", "I", "U", "X"])) for _ in range(n)),
        "COUNT " + " ".join(draw(st.sampled_from(["1", "2", "0", "-1"])) for _ in range(n)),
        "WIDTH " + draw(INTS),
        "HEIGHT " + draw(INTS),
        "VIEWPOINT " + draw(joined(NUMBERS)),
        "POINTS " + draw(INTS),
        "DATA " + draw(st.sampled_from(["ascii", "binary", "binary_compressed", ""])),
    ]
    lines = draw(st.permutations(lines)) if draw(st.booleans()) else lines
    lines = [ln for ln in lines if draw(st.integers(0, 9))]  # drop some
    body = draw(st.one_of(st.binary(max_size=200), joined_rows(NUMBERS).map(str.encode)))
    return ("\n".join(lines) + "\n").encode() + body


@budget(60)
@given(data=pcd_files())
def test_pcd_points(folder, data):
    p = folder / "cloud.pcd"
    p.write_bytes(data)
    only_library_errors(read_points, p)


# --------------------------------------------------------------------------- PLY
PLY_TYPES = st.sampled_from(
    ["float", "double", "uchar", "int", "short", "float32", "int8", "junk", "list uchar int"]
)


@st.composite
def ply_files(draw) -> bytes:
    fmt = draw(
        st.sampled_from(
            ["ascii 1.0", "binary_little_endian 1.0", "binary_big_endian 1.0", "ascii 2.0", ""]
        )
    )
    lines = ["ply", f"format {fmt}"]
    for _ in range(draw(st.integers(0, 2))):
        name = draw(st.sampled_from(["vertex", "face", "range_grid", "vertex"]))
        lines.append(f"element {name} {draw(COUNTS)}")
        for prop in draw(
            st.lists(st.sampled_from(["x", "y", "z", "ox", "nx", "vertex_indices"]), max_size=5)
        ):
            lines.append(f"property {draw(PLY_TYPES)} {prop}")
    if draw(st.integers(0, 9)):
        lines.append("end_header")
    body = draw(st.one_of(st.binary(max_size=200), joined_rows(NUMBERS).map(str.encode)))
    return ("\n".join(lines) + "\n").encode() + body


def valid_ply(text: bool) -> bytes:
    import plyfile

    v = np.zeros(4, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    v["x"] = [0, 1, 0, 0]
    v["y"] = [0, 0, 1, 0]
    v["z"] = [0, 0, 0, 1]
    f = np.zeros(2, dtype=[("vertex_indices", "i4", (3,))])
    f["vertex_indices"] = [[0, 1, 2], [0, 2, 3]]
    buf = io.BytesIO()
    plyfile.PlyData(
        [plyfile.PlyElement.describe(v, "vertex"), plyfile.PlyElement.describe(f, "face")],
        text=text,
    ).write(buf)
    return buf.getvalue()


@budget(80)
@given(data=st.one_of(ply_files(), st.booleans().map(valid_ply)), data2=st.data())
def test_ply_points(folder, data, data2):
    p = folder / "cloud.ply"
    p.write_bytes(mutate(data, data2.draw) if data2.draw(st.booleans()) else data)
    only_library_errors(read_points, p)


# --------------------------------------------------------------------------- OBJ / OFF
@st.composite
def mesh_files(draw) -> tuple[str, bytes]:
    if draw(st.booleans()):
        head = f"OFF\n{draw(INTS)} {draw(INTS)} 0\n"
        rows = draw(joined_rows(NUMBERS, 8))
        return ".off", (head + rows + "\n").encode()
    rows = draw(
        st.lists(
            st.tuples(
                st.sampled_from(["v", "f", "vn", "vt", "o", "#", "usemtl", "x"]), joined(INTS)
            ),
            max_size=10,
        )
    )
    return ".obj", "\n".join(f"{k} {v}" for k, v in rows).encode()


@budget(30)
@given(case=mesh_files())
def test_obj_off_meshes(folder, case):
    suffix, data = case
    p = folder / f"mesh{suffix}"
    p.write_bytes(data)
    only_library_errors(read_mesh, p)


# --------------------------------------------------------------------------- bun.conf
@budget(40)
@given(
    lines=st.lists(
        st.one_of(
            st.tuples(
                st.sampled_from(["bmesh", "camera", "bmesh x"]), joined(NUMBERS, max_size=9)
            ).map(" ".join),
            st.text(max_size=30),
        ),
        max_size=6,
    )
)
def test_bun_conf(folder, lines):
    p = folder / "bun.conf"
    p.write_text("\n".join(lines), encoding="utf-8", errors="surrogateescape")
    only_library_errors(read_conf, p)


@budget(40)
@given(data=ply_files(), rows=st.integers(-2, 4), cols=st.integers(-2, 4))
def test_stanford_range_scans(folder, data, rows, cols):
    head, sep, body = data.partition(b"end_header\n")
    info = f"obj_info num_rows {rows}\nobj_info num_cols {cols}\n".encode()
    p = folder / "scan.ply"
    p.write_bytes(head.replace(b"\nelement", b"\n" + info + b"element", 1) + sep + body)
    only_library_errors(read_range_ply, p)


# --------------------------------------------------------------------------- sequences
JSONISH = st.recursive(
    st.none() | st.booleans() | st.integers(-3, 3) | st.floats() | st.text(max_size=8),
    lambda kids: (
        st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=6), kids, max_size=4)
    ),
    max_leaves=12,
)


@st.composite
def sequence_docs(draw, good: str):
    scan = {}
    if draw(st.integers(0, 5)):
        scan["points"] = draw(st.sampled_from([good, "missing.npy", "../x.ply"]) | JSONISH)
    for key in ("origin", "pose", "extra"):
        if draw(st.booleans()):
            scan[key] = draw(
                st.sampled_from([[0, 0, 0], [[1, 0, 0, 0]] * 4, "abc", [1, [2]], [1e400, 0, 0]])
                | JSONISH
            )
    doc = draw(st.sampled_from(["scans", "list", "junk"]))
    if doc == "scans":
        return {"scans": draw(st.lists(st.just(scan) | JSONISH, max_size=3))}
    if doc == "list":
        return [scan]
    return draw(JSONISH)


@budget(60)
@given(data=st.data(), kind=st.sampled_from([".json", ".yaml", ".yml"]), raw=st.booleans())
def test_sequences(folder, data, kind, raw):
    good = folder / "good.npy"
    if not good.exists():
        np.save(good, np.array([[1.0, 2.0, 3.0, 0.0, 0.0, 0.0]]))
    p = folder / f"seq{kind}"
    if raw:
        p.write_bytes(data.draw(st.binary(max_size=120)))
    else:
        doc = data.draw(sequence_docs(good.name))
        text = json.dumps(doc) if kind == ".json" else _yaml(doc)
        p.write_text(text, encoding="utf-8", errors="surrogateescape")
    only_library_errors(read_sequence, p)


def _yaml(doc) -> str:
    import yaml

    try:
        return yaml.safe_dump(doc, allow_unicode=True)
    except Exception:  # a float('nan') key and the like: write JSON, which YAML reads
        return json.dumps(doc)


# --------------------------------------------------------------------------- map files
@pytest.fixture(scope="module")
def map_bytes(tmp_path_factory, small_scans):
    """A small saved map of each update mode, as bytes."""
    d = tmp_path_factory.mktemp("maps")
    out = {}
    for mode in ("cell", "block"):
        m = GPMap(RES, BS, hyperparameters=HP, update=mode, max_points_per_gp=60, seed=3)
        m.update(small_scans[0][0][:6], small_scans[0][1])  # a few blocks: fast loads
        out[mode] = m.save(d / f"{mode}.gpmap").read_bytes()
    return out


def load_map(path):
    return GPMap.load(path)


@budget(60)
@given(data=st.data(), mode=st.sampled_from(["cell", "block"]))
def test_map_files_mutated_bytes(folder, map_bytes, data, mode):
    p = folder / "bytes.gpmap"
    p.write_bytes(mutate(map_bytes[mode], data.draw))
    only_library_errors(load_map, p)


def _members(raw: bytes) -> dict[str, np.ndarray]:
    with zipfile.ZipFile(io.BytesIO(raw)) as z:
        return {n.removesuffix(".npy"): np.load(z.open(n)) for n in z.namelist()}


# The map's resolution and block size stay within a few values: a file whose blocks
# hold billions of cells is refused by the constructor's memory guard (issue 17,
# item 2), not by the reader.
HEADER_VALUES = (
    JSONISH
    | st.sampled_from([0, -1, 1, 2**70, 1.5, "abc", True, None, "cell", "block", 125, 3])
    | st.builds(list)
    | st.builds(dict)  # fresh ones: the test fills them in
)
PARAMS = {"resolution": [0.004, 0.008, 0, -1, "x"], "block_size": [0.02, 0.04, 0.03, None]}


@budget(50)
@given(data=st.data(), mode=st.sampled_from(["cell", "block"]))
def test_map_files_with_hostile_headers_and_members(folder, map_bytes, data, mode):
    members = _members(map_bytes[mode])
    header = json.loads(members.pop("header").tobytes())
    for key in data.draw(st.lists(st.sampled_from([*sorted(header), "extra"]), max_size=3)):
        if data.draw(st.booleans()):
            header.pop(key, None)
        else:
            header[key] = data.draw(HEADER_VALUES)
    params = header.get("params")
    if isinstance(params, dict) and params:
        for key in data.draw(st.lists(st.sampled_from(sorted(params)), max_size=3)):
            values = PARAMS.get(key)
            params[key] = data.draw(st.sampled_from(values) if values else HEADER_VALUES)
    for key in data.draw(st.lists(st.sampled_from([*members, "extra"]), max_size=2)):
        shape = tuple(data.draw(st.lists(st.integers(0, 4), max_size=3)))
        dtype = data.draw(st.sampled_from(["<f8", "<f4", "<i8", "|u1", "<c8"]))
        fill = data.draw(st.sampled_from([0.0, -1.0, 1.0, 1e308, np.nan]))
        with np.errstate(invalid="ignore", over="ignore"):
            members[key] = np.full(shape, fill).astype(dtype)
    blob = json.dumps(header).encode()
    buf = io.BytesIO()
    compression = data.draw(st.sampled_from([zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED]))
    with zipfile.ZipFile(buf, "w", compression=compression) as z:
        for name, arr in {"header": np.frombuffer(blob, np.uint8), **members}.items():
            with z.open(f"{name}.npy", "w") as fh:
                np.lib.format.write_array(fh, np.asarray(arr), allow_pickle=False)
    p = folder / "hostile.gpmap"
    p.write_bytes(buf.getvalue())
    only_library_errors(load_map, p)
    only_library_errors(read_map_file, p)


# --------------------------------------------------------------------------- grids
@budget(40)
@given(data=st.data())
def test_occupancy_grids(folder, data):
    p = folder / "grid.npz"
    if not (folder / "good_grid.npz").exists():
        z = np.zeros((2, 3))
        write_occupancy(
            folder / "good_grid.npz", z, z[:, 0], z[:, 0], z[:, 0], resolution=0.1, block_size=1
        )
    p.write_bytes(mutate((folder / "good_grid.npz").read_bytes(), data.draw))
    only_library_errors(read_occupancy, p)


# --------------------------------------------------------------------------- depth frames
@pytest.fixture(scope="module")
def threedmatch():
    return pytest.importorskip("gpmap3d.datasets.threedmatch")


def _png16() -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.arange(48, dtype=np.uint16).reshape(6, 8) * 100).save(buf, format="PNG")
    return buf.getvalue()


@budget(40)
@given(data=st.data())
def test_depth_images(folder, threedmatch, data):
    p = folder / "frame-000000.depth.png"
    raw = data.draw(st.sampled_from(["png", "junk"]))
    p.write_bytes(mutate(_png16(), data.draw) if raw == "png" else data.draw(st.binary()))
    only_library_errors(threedmatch.read_depth_png, p)


@budget(40)
@given(rows=joined_rows(NUMBERS, 5), which=st.sampled_from(["pose", "intrinsics"]))
def test_pose_and_intrinsics_text(folder, threedmatch, rows, which):
    p = folder / f"{which}.txt"
    p.write_text(rows, encoding="utf-8")
    only_library_errors(getattr(threedmatch, f"read_{which}"), p)
