"""The on-disk format of a :class:`~gpmap3d.GPMap` (``.gpmap``), version 1.

A map file is an uncompressed ZIP archive of NumPy ``.npy`` members (NumPy's ``.npz``
layout, written by ``np.savez``). Loading never runs code and never trusts a size: the
members are read by :func:`gpmap3d.io._npy.read_npy` (no object dtypes, no pickle), each
bounded by what the header allows, and the values are checked (:func:`read_map_file`,
:func:`load_map`) before a map is built:

``header``
    uint8 array holding UTF-8 JSON: ``{"format": "gpmap3d-map", "version": 1,
    "params": {...}, "n_updates": int, "rng_state": {...}, "n_blocks": K,
    "cells_per_block": Q}``. ``params`` are the :class:`GPMap` constructor arguments
    (kernel as its spec string); ``rng_state`` is the state of the chunking random
    generator, so that a resumed map splits the next scans exactly as an unbroken run.
``codes``
    (K,) int64 block codes (:func:`gpmap3d.blocks.encode`), in storage order.
``xi``, ``lam``
    (K, Q) float64, cell updates: the information vector and precision of every cell.
``xi_w``, ``lam_w``
    (K, Q) and (K, Q, Q), block updates: the whitened information of every block (only
    the lower triangle of ``lam_w`` is meaningful).
``calib_xyz``, ``calib_occupied``
    (n, 3) and (n,) float64: the occupancy self-calibration reservoir (header field
    ``calibration`` gives n and the fit); absent in files written before it.
``calib_own``
    (n, 2) float64: each calibration cell's ray evidence from its own scan; present when
    the header's ``calibration`` has ``"own": true``.
``evidence_codes``, ``evidence_counts``
    (E,) int64 sorted lattice codes and (E, 2) float64 miss and hit counts of the rays
    (:class:`~gpmap3d.rayevidence.RayEvidence`; header field ``evidence`` gives E, the
    lattice and its generator state); absent when ``ray_evidence`` is off and in files
    written before it (loaded with ``ray_evidence=False``).
``scan_origins``
    (S, 3) float64: the sensor origin of each scan fused (header field
    ``n_scan_origins`` gives S); absent in files written before it.

The state arrays are :meth:`~gpmap3d.bcm.InformationState.to_arrays` of the map's BCM
state, and their shapes its ``array_shapes``. :func:`save_map` and :func:`load_map`
(behind :meth:`GPMap.save <gpmap3d.GPMap.save>` and :meth:`GPMap.load
<gpmap3d.GPMap.load>`) build and rebuild a map; :func:`write_map_file` and
:func:`read_map_file` only write and check the archive.

Only predicted blocks are stored. Writes go to a temporary file that is renamed over
the target, so an interrupted save leaves the previous file intact. Version policy: a
file of a newer version is refused; older versions are migrated by :data:`MIGRATIONS`
(none exist yet).
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .._validation import check_device
from ..bcm import STATES
from ..distributed import connect
from ..exceptions import FileFormatError, InputError
from ..kernels import make_kernel
from ._atomic import atomic_write
from ._npy import NPY_HEADER_MAX, ZIP_ERRORS, read_npy

__all__ = [
    "FORMAT",
    "MIGRATIONS",
    "VERSION",
    "load_map",
    "map_params",
    "read_map_file",
    "save_map",
    "write_map_file",
]

FORMAT = "gpmap3d-map"
VERSION = 1
#: ``{old_version: function(header, arrays) -> (header, arrays)}`` upgrading by one version.
MIGRATIONS: dict[int, Callable[[dict, dict], tuple[dict, dict]]] = {}


# The map is passed in (``m``, ``cls``) rather than imported: gpmap.py delegates here, and
# this module must not import it back.


def map_params(m) -> dict:
    """The constructor arguments that rebuild :class:`~gpmap3d.GPMap` ``m`` (without its
    data): the header's ``params``.

    Raises
    ------
    InputError
        If the kernel cannot be written as a spec string.
    """
    spec = m.kernel.spec
    if repr(make_kernel(spec)) != repr(m.kernel):
        raise InputError(
            f"cannot save a map with kernel {m.kernel!r}: its spec {spec!r} does not "
            "rebuild it (use a kernel given by a spec string)"
        )
    return {
        "resolution": m.resolution,
        "block_size": m.block_size,
        "kernel": spec,
        "hyperparameters": m.hyperparameters,
        "gap": m.gap,
        "max_points_per_gp": m.max_points_per_gp,
        "update": m.update_mode,
        "seed": m.seed,
        "fusion": m.fusion,
        "chunking": m.chunking,
        "ray_evidence": m.ray_evidence,
        "forgetting": m.forgetting,
        # None: self-calibrated (the samples and fit are the header's "calibration").
        "occupancy_alpha": None if m._auto_plsc else m.occupancy_alpha,
        "occupancy_beta": None if m._auto_plsc else m.occupancy_beta,
        "dtype": str(m.dtype).removeprefix("torch."),
    }


def save_map(m, path: str | os.PathLike, *, rows: np.ndarray | None = None) -> Path:
    """Write :class:`~gpmap3d.GPMap` ``m`` to ``path`` atomically (:meth:`GPMap.save
    <gpmap3d.GPMap.save>`).

    ``rows`` keeps only those blocks (in that order), as :meth:`GPMap.crop
    <gpmap3d.GPMap.crop>` spills them; the parameters and counters are the map's.
    """
    params = map_params(m)
    blocks = m._blocks if rows is None else m._blocks.take(rows)
    header = {
        "params": params,
        "n_updates": m.n_updates,
        "rng_state": m._rng.bit_generator.state,
        "n_blocks": len(blocks),
        "n_scan_origins": len(m._scan_origins),
        "cells_per_block": m.grid.cells_per_block,
        "calibration": {
            **m.calibration.header(),
            "plsc": list(m._plsc),
            "stale": bool(m._plsc_stale),
            "own": True,
        },
    }
    arrays = {
        **blocks.to_arrays(),
        "calib_xyz": m.calibration.xyz,
        "calib_occupied": m.calibration.occupied.astype(np.float64),
        "calib_own": m.calibration.own,
        "scan_origins": m._scan_origins,
    }
    if m.evidence is not None:
        header["evidence"] = m.evidence.header()
        arrays["evidence_codes"] = m.evidence.table.codes
        arrays["evidence_counts"] = m.evidence.table.counts
    return write_map_file(path, header, arrays)


def load_map(path: str | os.PathLike, cls: type, *, device: str = "cpu", executor=None):
    """Rebuild the map saved in ``path`` as a ``cls`` (:class:`~gpmap3d.GPMap` or a
    subclass; :meth:`GPMap.load <gpmap3d.GPMap.load>`); ``device`` and ``executor`` as
    in its constructor.

    Raises
    ------
    FileFormatError
        If the file is missing, truncated, corrupted, foreign, of a newer format
        version, or inconsistent (see :func:`read_map_file`), or holds less information
        than the prior in a cell; no partial map is ever returned.
    InputError
        If ``device`` is not one gpmap3d runs on, or ``executor`` is not a Dask client
        or address.
    """
    device = check_device(device)  # the caller's error, not the file's
    header, arrays = read_map_file(path)
    try:
        # Files written before the ray evidence have none: their maps go on without it.
        m = cls(**{"ray_evidence": False, **header["params"]}, device=device)
        m._rng.bit_generator.state = header["rng_state"]
    except (InputError, TypeError, ValueError, KeyError) as exc:
        raise FileFormatError(f"{path}: invalid map parameters: {exc}") from None
    if header["cells_per_block"] != m.grid.cells_per_block:
        raise FileFormatError(f"{path}: cells per block do not match resolution/block size")
    if "lam" in arrays:
        _check_cell_information(path, arrays["lam"], m.prior_variance)
    calib = header.get("calibration")
    if calib is not None:  # maps written before the self-calibration have none
        try:
            own = arrays.pop("calib_own", None)
            m.calibration.restore(calib, arrays.pop("calib_xyz"), arrays.pop("calib_occupied"), own)
            if m._auto_plsc:
                values = [float(v) for v in calib["plsc"]]
                if len(values) not in (2, 4) or values[0] <= 0 or min(values[2:], default=0) < 0:
                    raise ValueError(f"PLSC parameters {values}")
                m._plsc = (*values, 0.0, 0.0)[:4]
                m._plsc_stale = bool(calib["stale"])
        except (TypeError, ValueError, KeyError, IndexError) as exc:
            raise FileFormatError(f"{path}: invalid occupancy calibration: {exc}") from None
    if (m.evidence is None) != ("evidence" not in header):
        raise FileFormatError(f"{path}: ray evidence does not match the map's ray_evidence")
    if m.evidence is not None:
        try:
            codes, counts = arrays.pop("evidence_codes"), arrays.pop("evidence_counts")
            m.evidence.restore(header["evidence"], codes, counts)
        except (TypeError, ValueError, KeyError) as exc:
            raise FileFormatError(f"{path}: invalid ray evidence: {exc}") from None
    if "scan_origins" in arrays:  # maps written before scan origins were kept have none
        m._scan_origins = arrays.pop("scan_origins")
    m._blocks.append_arrays(arrays)
    m._n_updates = header["n_updates"]
    m.executor = connect(executor)  # last: a scheduler error is not a file error
    return m


def write_map_file(path: str | os.PathLike, header: dict, arrays: dict[str, np.ndarray]) -> Path:
    """Write a map file atomically.

    Parameters
    ----------
    path : path-like
        Target file; its directory must exist and be writable.
    header : dict
        JSON-serialisable; ``format`` and ``version`` are added.
    arrays : dict of str to ndarray
        Numeric arrays only (object arrays are refused: they would need pickle).

    Returns
    -------
    Path
    """
    path = Path(path)
    head = {"format": FORMAT, "version": VERSION, **header}
    members = {"header": np.frombuffer(json.dumps(head).encode("utf-8"), dtype=np.uint8)}
    for k, a in arrays.items():
        a = np.ascontiguousarray(a)
        if a.dtype.hasobject:
            raise InputError(f"map array {k!r} has dtype object, which the format refuses")
        members[k] = a
    with atomic_write(path, suffix=".tmp") as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **members)
            fh.flush()
            os.fsync(fh.fileno())
    return path


#: Largest ``header`` member, bytes (a header is about 1 kB).
HEADER_MAX = 1 << 20
#: The header's fields and their JSON types (``int`` excludes ``bool``).
HEADER_FIELDS = {
    "format": str,
    "version": int,
    "params": dict,
    "n_updates": int,
    "rng_state": dict,
    "n_blocks": int,
    "cells_per_block": int,
}
#: Fields that older files of the same version lack.
OPTIONAL_FIELDS = {"calibration": dict, "n_scan_origins": int, "evidence": dict}


def read_map_file(path: str | os.PathLike) -> tuple[dict, dict[str, np.ndarray]]:
    """Read and check a map file.

    The archive is checked before anything is inflated: its members must be exactly
    ``header`` and the arrays of the header's update mode, stored uncompressed (so no
    member can expand beyond the file), none larger than the header allows. Then the
    values: every header field present and of its type, float arrays finite, block
    codes valid and unique, and each block's whitened information ``lam_w`` at least
    the prior's (the identity: a diagonal ≥ 1).

    Returns
    -------
    header : dict
    arrays : dict of str to ndarray

    Raises
    ------
    FileFormatError
        If the file is missing, not a ZIP archive, truncated, corrupted, not a gpmap3d
        map, of a newer version, or inconsistent (missing, unknown or oversized members,
        malformed header fields, array shapes that do not match the header, values no
        map can hold).
    """
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"{path}: no such map file")
    if not zipfile.is_zipfile(path):
        raise FileFormatError(
            f"{path}: not a gpmap3d map file (not a ZIP archive; maps are written by "
            "GPMap.save, or `gpmap3d map` as OUT/map.gpmap)"
        )
    try:
        with zipfile.ZipFile(path) as z:
            header, arrays = _read_members(path, z)
    except FileFormatError:
        raise
    except (*ZIP_ERRORS, zipfile.LargeZipFile, ValueError) as exc:
        raise FileFormatError(
            f"{path}: not a readable gpmap3d map file (truncated or corrupted?): {exc}"
        ) from None
    _check_arrays(path, header, arrays)
    return header, arrays


def _read_members(path: Path, z: zipfile.ZipFile) -> tuple[dict, dict[str, np.ndarray]]:
    infos = {}
    for info in z.infolist():
        name = info.filename.removesuffix(".npy")
        if name in infos or name == info.filename:
            raise FileFormatError(f"{path}: not a gpmap3d map file (member {info.filename!r})")
        if info.compress_type != zipfile.ZIP_STORED:
            raise FileFormatError(
                f"{path}: member {info.filename!r} is compressed; a map file stores its "
                "members uncompressed (as GPMap.save writes them)"
            )
        infos[name] = info
    if "header" not in infos:
        raise FileFormatError(f"{path}: not a gpmap3d map file (no header)")
    header = _read_header(path, z, infos["header"])
    version = header["version"]
    if version > VERSION:
        raise FileFormatError(
            f"{path}: map format version {version} is newer than this gpmap3d reads "
            f"({VERSION}); upgrade gpmap3d"
        )
    if version < VERSION:  # an older layout: read what is there, then migrate
        arrays = {k: _read_member(path, z, info, info.file_size) for k, info in infos.items()}
        del arrays["header"]
        while version < VERSION:
            if version not in MIGRATIONS:
                raise FileFormatError(f"{path}: no migration from map format version {version}")
            header, arrays = MIGRATIONS[version](header, arrays)
            version += 1
            header["version"] = version
        _check_header(path, header)
        return header, arrays
    want = _array_shapes(path, header)
    unknown = sorted(set(infos) - set(want) - {"header"})
    if unknown:
        raise FileFormatError(f"{path}: unknown map members {unknown}")
    missing = sorted(set(want) - set(infos))
    if missing:
        raise FileFormatError(f"{path}: map array {missing[0]!r} is missing")
    # Shapes and dtypes are checked after reading (_check_arrays): the size bound alone
    # keeps what is read within what the header allows.
    arrays = {k: _read_member(path, z, infos[k], 8 * math.prod(shape)) for k, shape in want.items()}
    return header, arrays


def _read_member(path, z, info, max_bytes, *, kinds: str = "iuf") -> np.ndarray:
    where = f"{path}: map array {info.filename.removesuffix('.npy')!r}"
    if info.file_size > max_bytes + NPY_HEADER_MAX + 16:
        raise FileFormatError(
            f"{where} holds {info.file_size} bytes, more than its header allows ({max_bytes})"
        )
    with z.open(info) as fh:
        return read_npy(fh, where, max_bytes=max_bytes, kinds=kinds)


def _read_header(path: Path, z: zipfile.ZipFile, info: zipfile.ZipInfo) -> dict:
    raw = _read_member(path, z, info, HEADER_MAX, kinds="u")
    try:
        if raw.ndim != 1 or raw.dtype.itemsize != 1:
            raise ValueError("not a byte string")
        header = json.loads(raw.tobytes().decode("utf-8"))
    except (ValueError, UnicodeDecodeError, RecursionError) as exc:
        raise FileFormatError(
            f"{path}: not a gpmap3d map file (unreadable header: {exc})"
        ) from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise FileFormatError(f"{path}: not a gpmap3d map file (format {header!r:.60})")
    version = header.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise FileFormatError(f"{path}: invalid format version {version!r}")
    return header


def _check_header(path: Path, header: dict) -> None:
    """Every field of :data:`HEADER_FIELDS`, of its type, and no other."""
    unknown = sorted(set(header) - set(HEADER_FIELDS) - set(OPTIONAL_FIELDS))
    if unknown:
        raise FileFormatError(f"{path}: unknown map header fields {unknown}")
    for key, kind in {**HEADER_FIELDS, **OPTIONAL_FIELDS}.items():
        if key not in header:
            if key in OPTIONAL_FIELDS:
                continue
            raise FileFormatError(f"{path}: incomplete map header (no {key!r})")
        value = header[key]
        if not isinstance(value, kind) or isinstance(value, bool):
            raise FileFormatError(
                f"{path}: map header field {key!r} must be a JSON {kind.__name__}, "
                f"got {value!r:.60}"
            )
        if kind is int and value < (1 if key == "cells_per_block" else 0):
            raise FileFormatError(f"{path}: map header field {key!r} is {value}")
    if header["n_blocks"] and not header["n_updates"]:
        raise FileFormatError(f"{path}: {header['n_blocks']} blocks but no update")


def _array_shapes(path: Path, header: dict) -> dict[str, tuple[int, ...]]:
    _check_header(path, header)
    mode = header["params"].get("update", "cell")
    if not isinstance(mode, str) or mode not in STATES:
        raise FileFormatError(f"{path}: unknown update mode {mode!r:.60}")
    K, Q = header["n_blocks"], header["cells_per_block"]
    shapes = {"codes": (K,), **STATES[mode].array_shapes(K, Q)}
    if "calibration" in header:
        n = header["calibration"].get("n_samples")
        if not isinstance(n, int) or isinstance(n, bool) or not 0 <= n <= 10**8:
            raise FileFormatError(f"{path}: invalid calibration sample count {n!r:.60}")
        shapes |= {"calib_xyz": (n, 3), "calib_occupied": (n,)}
        if header["calibration"].get("own") is True:
            shapes["calib_own"] = (n, 2)
    if "evidence" in header:
        e = header["evidence"].get("n_cells")
        if not isinstance(e, int) or isinstance(e, bool) or not 0 <= e <= 10**9:
            raise FileFormatError(f"{path}: invalid ray evidence size {e!r:.60}")
        shapes |= {"evidence_codes": (e,), "evidence_counts": (e, 2)}
    if "n_scan_origins" in header:
        shapes["scan_origins"] = (header["n_scan_origins"], 3)
    return shapes


def _check_arrays(path: Path, header: dict, arrays: dict[str, np.ndarray]) -> None:
    want = _array_shapes(path, header)
    for k, shape in want.items():
        if k not in arrays:
            raise FileFormatError(f"{path}: map array {k!r} is missing")
        arr = arrays[k]
        kind = "i" if k in ("codes", "evidence_codes") else "f"
        if arr.shape != shape or arr.dtype.kind != kind:
            raise FileFormatError(
                f"{path}: map array {k!r} has shape {arr.shape} and dtype {arr.dtype}, "
                f"expected {shape} ({'integer' if kind == 'i' else 'float'})"
            )
        if kind == "f" and not np.isfinite(arr).all():
            raise FileFormatError(f"{path}: map array {k!r} holds NaN or infinite values")
    codes = arrays["codes"]
    if len(codes) and codes.min() < 0:  # codes are 63-bit: every other one decodes
        raise FileFormatError(f"{path}: block codes out of range (negative)")
    if len(np.unique(codes)) != len(codes):
        raise FileFormatError(f"{path}: duplicate block codes")
    if "lam_w" in arrays:
        _check_block_information(path, arrays["lam_w"])


def _rtol(arr: np.ndarray) -> float:
    """Relative round-off allowed in a stored information value."""
    return 1e3 * float(np.finfo(arr.dtype).eps) ** 0.5 if arr.dtype.itemsize < 8 else 1e-6


def _check_cell_information(path: Path, lam: np.ndarray, prior_var: float) -> None:
    """Cell updates only add information: λ ≥ λ0 = 1 / prior variance (up to round-off)."""
    lam0 = 1.0 / prior_var
    if lam.size and lam.min() < lam0 * (1.0 - _rtol(lam)):
        row, col = np.unravel_index(int(np.argmin(lam)), lam.shape)
        raise FileFormatError(
            f"{path}: cell {col} of block {row} has precision {lam[row, col]:.6g}, below the "
            f"prior's {lam0:.6g} (1 / prior variance); no update lowers it"
        )


def _check_block_information(path: Path, lam_w: np.ndarray) -> None:
    """Block updates only add information: Λ̃ = I + Σ U Uᵀ, so diag(Λ̃) ≥ 1 (up to
    round-off). O(K Q); that Λ̃ − I is positive semi-definite is left to the factorisation
    of each block's posterior on first use, which raises :class:`NumericalError` if not."""
    d = np.diagonal(lam_w, axis1=1, axis2=2)
    if d.size and d.min() < 1.0 - _rtol(lam_w):
        row = int(np.argmin(d.min(axis=1)))
        raise FileFormatError(
            f"{path}: block {row} has whitened information with a diagonal "
            f"{float(d.min()):.6g} < 1, less than the prior's (the identity)"
        )
