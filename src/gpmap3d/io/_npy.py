"""Reading NumPy ``.npy`` arrays without trusting their headers.

:func:`read_npy` checks an array's header (dtype, shape, size) before it allocates
anything, then reads exactly the bytes the header declares: a hostile or corrupted file
can neither unpickle, nor make the reader allocate more than the caller allows.
"""

from __future__ import annotations

import math
import struct
import zipfile
import zlib
from typing import BinaryIO

import numpy as np

from ..exceptions import FileFormatError

__all__ = ["NPY_HEADER_MAX", "ZIP_ERRORS", "read_npy"]

#: What :mod:`zipfile` raises for a damaged archive (some headers also give ValueError).
ZIP_ERRORS = (
    zipfile.BadZipFile,
    EOFError,
    OSError,
    zlib.error,
    NotImplementedError,
    struct.error,
    UnicodeDecodeError,  # a member name flagged UTF-8 that is not
)

#: Largest ``.npy`` header read, bytes (NumPy's own default limit).
NPY_HEADER_MAX = 10_000

_HEADER_READERS = {
    (1, 0): np.lib.format.read_array_header_1_0,
    (2, 0): np.lib.format.read_array_header_2_0,
}


def read_npy(
    fh: BinaryIO,
    where: str,
    *,
    max_bytes: int,
    kinds: str = "iuf",
    shape: tuple[int, ...] | None = None,
) -> np.ndarray:
    """Read one ``.npy`` array from the binary stream ``fh``.

    Parameters
    ----------
    fh : binary file
        Positioned at the array's magic string.
    where : str
        What is read (the file, and the member), for error messages.
    max_bytes : int
        Largest array data accepted, bytes.
    kinds : str
        Accepted ``dtype.kind`` letters (plain numbers only; structured and object
        dtypes are always refused).
    shape : tuple of int, optional
        The required shape.

    Raises
    ------
    FileFormatError
        Not a ``.npy`` array, a malformed header, another dtype or shape, more data than
        ``max_bytes``, truncated data or bytes after the data.
    """
    try:
        version = np.lib.format.read_magic(fh)
    except ValueError:
        raise FileFormatError(f"{where}: not a NumPy .npy array") from None
    if version not in _HEADER_READERS:
        raise FileFormatError(f"{where}: unsupported .npy format version {version}")
    try:
        shp, fortran, dtype = _HEADER_READERS[version](fh, max_header_size=NPY_HEADER_MAX)
    except Exception as exc:  # NumPy's header parser raises ValueError, TokenError, ...
        raise FileFormatError(f"{where}: malformed .npy header: {exc}") from None
    if dtype.hasobject or dtype.fields is not None or dtype.kind not in kinds:
        raise FileFormatError(f"{where}: unexpected dtype {dtype} (need kind {kinds!r})")
    if shape is not None and tuple(shp) != tuple(shape):
        raise FileFormatError(f"{where}: shape {shp}, expected {tuple(shape)}")
    nbytes = math.prod(shp) * dtype.itemsize
    if nbytes > max_bytes:
        raise FileFormatError(
            f"{where}: the header declares {nbytes} bytes of data, more than the "
            f"{max_bytes} allowed"
        )
    arr = np.empty(shp[::-1] if fortran else shp, dtype=dtype)
    view = memoryview(arr.reshape(-1)).cast("B")
    pos = 0
    while pos < nbytes:
        n = fh.readinto(view[pos:])
        if not n:
            raise FileFormatError(
                f"{where}: truncated array data ({pos} of {nbytes} bytes present)"
            )
        pos += n
    if fh.read(1):
        raise FileFormatError(f"{where}: unexpected bytes after the array data")
    return arr.T if fortran else arr
