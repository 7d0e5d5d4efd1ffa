"""The on-disk format of a :class:`~gpmap3d.GPMap` (``.gpmap``), version 1.

A map file is an uncompressed ZIP archive of NumPy ``.npy`` members (NumPy's ``.npz``
layout), read with ``allow_pickle=False``, so loading never runs code:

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
import os
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..bcm import STATES
from ..distributed import connect
from ..exceptions import FileFormatError, InputError
from ..kernels import make_kernel
from ._atomic import atomic_write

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
        "occupancy_alpha": m.occupancy_alpha,
        "occupancy_beta": m.occupancy_beta,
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
        "cells_per_block": m.grid.cells_per_block,
    }
    return write_map_file(path, header, blocks.to_arrays())


def load_map(path: str | os.PathLike, cls: type, *, device: str = "cpu", executor=None):
    """Rebuild the map saved in ``path`` as a ``cls`` (:class:`~gpmap3d.GPMap` or a
    subclass; :meth:`GPMap.load <gpmap3d.GPMap.load>`); ``device`` and ``executor`` as
    in its constructor.

    Raises
    ------
    FileFormatError
        If the file is missing, truncated, corrupted, foreign, of a newer format
        version, or inconsistent; no partial map is ever returned.
    """
    header, arrays = read_map_file(path)
    try:
        m = cls(**header["params"], device=device)
        m._rng.bit_generator.state = header["rng_state"]
        n_updates = int(header["n_updates"])
    except (InputError, TypeError, ValueError, KeyError) as exc:
        raise FileFormatError(f"{path}: invalid map parameters: {exc}") from None
    m.executor = connect(executor)  # outside: a scheduler error is not a file error
    if header["cells_per_block"] != m.grid.cells_per_block:
        raise FileFormatError(f"{path}: cells per block do not match resolution/block size")
    if len(np.unique(arrays["codes"])) != len(arrays["codes"]):
        raise FileFormatError(f"{path}: duplicate block codes")
    m._blocks.append_arrays(arrays)
    m._n_updates = n_updates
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


def read_map_file(path: str | os.PathLike) -> tuple[dict, dict[str, np.ndarray]]:
    """Read and check a map file.

    Returns
    -------
    header : dict
    arrays : dict of str to ndarray

    Raises
    ------
    FileFormatError
        If the file is missing, truncated, corrupted, not a gpmap3d map, of a newer
        version, or inconsistent (array shapes that do not match the header).
    """
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"{path}: no such map file")
    try:
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            names = set(z.files)
            if "header" not in names:
                raise FileFormatError(f"{path}: not a gpmap3d map file (no header)")
            header = json.loads(bytes(z["header"]).decode("utf-8"))
            arrays = {k: z[k] for k in names - {"header"}}
    except FileFormatError:
        raise
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, UnicodeDecodeError) as exc:
        raise FileFormatError(
            f"{path}: not a readable gpmap3d map file (truncated or corrupted?): {exc}"
        ) from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise FileFormatError(f"{path}: not a gpmap3d map file (format {header!r:.60})")
    version = header.get("version")
    if not isinstance(version, int) or version < 1:
        raise FileFormatError(f"{path}: invalid format version {version!r}")
    if version > VERSION:
        raise FileFormatError(
            f"{path}: map format version {version} is newer than this gpmap3d reads "
            f"({VERSION}); upgrade gpmap3d"
        )
    while version < VERSION:
        if version not in MIGRATIONS:
            raise FileFormatError(f"{path}: no migration from map format version {version}")
        header, arrays = MIGRATIONS[version](header, arrays)
        version += 1
        header["version"] = version
    _check(path, header, arrays)
    return header, arrays


def _check(path: Path, header: dict, arrays: dict[str, np.ndarray]) -> None:
    try:
        mode = header["params"]["update"]
        K, Q = int(header["n_blocks"]), int(header["cells_per_block"])
    except (KeyError, TypeError, ValueError) as exc:
        raise FileFormatError(f"{path}: incomplete map header ({exc})") from None
    if mode not in STATES:
        raise FileFormatError(f"{path}: unknown update mode {mode!r}")
    want = {"codes": (K,), **STATES[mode].array_shapes(K, Q)}
    for k, shape in want.items():
        if k not in arrays:
            raise FileFormatError(f"{path}: map array {k!r} is missing")
        arr = arrays[k]
        kind = "i" if k == "codes" else "f"
        if arr.shape != shape or arr.dtype.kind != kind:
            raise FileFormatError(
                f"{path}: map array {k!r} has shape {arr.shape} and dtype {arr.dtype}, "
                f"expected {shape} ({'integer' if kind == 'i' else 'float'})"
            )
        if kind == "f" and not np.isfinite(arr).all():
            raise FileFormatError(f"{path}: map array {k!r} holds NaN or infinite values")
